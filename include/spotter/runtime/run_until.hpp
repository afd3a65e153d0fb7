#pragma once
// Races an episode against a stop condition (a signal, a watchdog, a button) and always hands back the episode's
// result. `co_await (run_episode(...) || stop)` works too (docs/cancellation.md), but when `stop` wins, `||` keeps
// only the stop's value: the episode's result (its end reason, its unchecked chunks) is dropped. Here it is kept.
#include <asio/co_spawn.hpp>
#include <asio/experimental/deferred.hpp>
#include <asio/experimental/parallel_group.hpp>
#include <asio/this_coro.hpp>
#include <asio/use_awaitable.hpp>
#include <exception>
#include <tuple>
#include <utility>

#include "spotter/core/task.hpp"
#include "spotter/runtime/episode_result.hpp"

namespace spotter {

/// Runs `episode` until `stop` completes: whichever finishes first cancels the other (terminal), and both are
/// awaited. The episode's result comes back either way (`cancelled` when the stop came first). An exception of
/// the episode is rethrown; one of `stop` only if the stop finished first (a stop cancelled because the episode
/// ended throws operation_aborted, which is expected).
template <class T>
task<EpisodeResult> run_until(task<EpisodeResult> episode, task<T> stop) {
  namespace ex = asio::experimental;
  auto executor = co_await asio::this_coro::executor;
  auto outcome = co_await ex::make_parallel_group(asio::co_spawn(executor, std::move(episode), ex::deferred),
                                                  asio::co_spawn(executor, std::move(stop), ex::deferred))
                     .async_wait(ex::wait_for_one(), asio::use_awaitable);
  const auto& order = std::get<0>(outcome);
  if (std::exception_ptr e = std::get<1>(outcome)) std::rethrow_exception(e);
  if (order[0] == 1)
    if (std::exception_ptr e = std::get<3>(outcome)) std::rethrow_exception(e);
  co_return std::move(std::get<2>(outcome));
}

}  // namespace spotter
