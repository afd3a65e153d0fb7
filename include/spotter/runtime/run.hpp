#pragma once
// Runs one coroutine to completion on a clock's io_context and hands back its value.
#include <asio/co_spawn.hpp>
#include <exception>
#include <optional>
#include <type_traits>
#include <utility>

#include "spotter/core/error.hpp"
#include "spotter/core/task.hpp"
#include "spotter/runtime/episode_result.hpp"

namespace spotter {

namespace detail {
// co_spawn hands a default-constructed value to its handler on an exception; a result<T> has none.
template <class T>
task<std::optional<T>> optional_of(task<T> work) {
  co_return co_await std::move(work);
}
}  // namespace detail

/// Drives `clock` until `work` completes. An exception escaping `work` is rethrown here. If the context
/// runs dry before `work` completes (a virtual clock with nothing runnable and no wake-up), the result is
/// errc::deadlock.
template <class Clock, class T>
result<T> run_to_completion(Clock& clock, task<T> work) {
  std::exception_ptr failure;
  if constexpr (std::is_void_v<T>) {
    bool done = false;
    asio::co_spawn(clock.context(), std::move(work), [&](std::exception_ptr e) {
      failure = e;
      done = true;
    });
    clock.run();
    if (failure) std::rethrow_exception(failure);
    if (!done) return fail(errc::deadlock, "the coroutine never completed: nothing runnable and no wake-up");
    return ok();
  } else {
    std::optional<T> value;
    asio::co_spawn(clock.context(), detail::optional_of(std::move(work)),
                   [&](std::exception_ptr e, std::optional<T> v) {
                     failure = e;
                     if (!e) value = std::move(v);
                   });
    clock.run();
    if (failure) std::rethrow_exception(failure);
    if (!value) return fail(errc::deadlock, "the coroutine never completed: nothing runnable and no wake-up");
    return std::move(*value);
  }
}

class VirtualClock;
class RealClock;
/// The same for an episode on spotter's clocks, compiled once in spotter::spotter (the template above would
/// generate Asio's spawning machinery in every translation unit that runs an episode).
result<EpisodeResult> run_to_completion(VirtualClock& clock, task<EpisodeResult> work);
result<EpisodeResult> run_to_completion(RealClock& clock, task<EpisodeResult> work);

}  // namespace spotter
