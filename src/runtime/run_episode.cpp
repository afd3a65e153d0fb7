// The scheduler, compiled once for every combination of adapters: the policy loop and the supervisor, each a
// coroutine with its own cancellation signal, over one EpisodeState (the headers under runtime/ hold each part).
// The cancellation of the coroutine that awaits run_episode() reaches the episode through its cancellation slot
// and becomes EpisodeState::cancel(): the episode decides what to cancel, and returns only when everything it
// started has returned.
#include "spotter/runtime/run_episode.hpp"

#include <asio/any_io_executor.hpp>
#include <asio/associated_cancellation_slot.hpp>
#include <asio/async_result.hpp>
#include <asio/bind_cancellation_slot.hpp>
#include <asio/co_spawn.hpp>
#include <asio/this_coro.hpp>

#include "episode_state.hpp"
#include "policy_loop.hpp"
#include "spotter/core/trace_summary.hpp"
#include "supervisor.hpp"

// g++ 12's false -Wmismatched-new-delete on coroutine frames (see src/transport/websocket.cpp), here since the
// policy loop spawns the overlapped inference's coroutine.
#if defined(__GNUC__) && !defined(__clang__) && __GNUC__ < 13
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
#endif

namespace spotter {

task<result<void>> AnyEnvironment::hold() { co_return fail(errc::invalid_input, "this environment has no hold()"); }

namespace runtime {
namespace {

/// Runs the policy loop (and the supervisor) to their end, then the hold a late cancellation still owes, then
/// closes the trace with episode_end. Its own coroutine, never cancelled: the episode's cancellation is
/// EpisodeState::cancel(), which emits each part's signal.
task<void> episode_body(EpisodeState& s) {
  auto executor = co_await asio::this_coro::executor;
  EpisodeState::Signal joined(executor, 1);
  int running = 0;
  std::exception_ptr failure;  // a bug, not an adapter's failure (those are values): rethrown at the end
  auto spawn = [&](EpisodePart& part, task<void> work) {
    part.running = true;
    ++running;
    asio::co_spawn(executor, std::move(work),
                   asio::bind_cancellation_slot(part.signal.slot(), [&, p = &part](std::exception_ptr e) {
                     p->running = false;
                     if (e && !failure) {  // the other part must not wait for this one
                       failure = e;
                       s.supervision_over = true;
                       s.policy_part.interrupt();
                       s.supervisor_part.interrupt();
                     }
                     if (--running == 0) joined.try_send(asio::error_code{}, 0);
                   }));
  };
  // In the order of the former `policy_loop && supervisor`: the same interleaving, so the same traces.
  spawn(s.policy_part, policy_loop(s));
  if (s.parts.supervised()) spawn(s.supervisor_part, supervisor(s));
  if (running > 0) co_await joined.async_receive(no_throw);
  // (Only after a bug in one of the parts: they await their own calls.)
  while (s.next.running) {
    s.next.interrupt();
    co_await s.next_ready.async_receive(no_throw);
  }
  for (JudgeInFlight* call : {&s.speculative, &s.deliberation})
    while (call->running) {
      call->interrupt();
      co_await s.judge_returned.async_receive(no_throw);
    }
  co_await hold_environment(s);  // a cancellation that came after the policy loop had stopped
  if (failure) std::rethrow_exception(failure);
  TraceEvent& end =
      s.trace.instant(EventKind::episode_end, s.ended_at.value_or(s.now()),
                      std::string(to_string(s.end_reason.value_or(EndReason::budget_spent))) + ": " + s.end_detail);
  end.steps = s.steps_used;
  end.end = s.now();  // when everything the episode started has returned
  s.finished = true;
}

/// Completes when episode_body() has; meanwhile the awaiting coroutine's cancellation slot feeds
/// EpisodeState::cancel(). `already`: a cancellation the awaiting coroutine had received before it got here.
template <class Token>
auto async_run_episode(EpisodeState& s, asio::any_io_executor executor, asio::cancellation_type already,
                       Token&& token) {
  return asio::async_initiate<Token, void(std::exception_ptr)>(
      [&s, executor, already](auto handler) {
        auto slot = asio::get_associated_cancellation_slot(handler);
        if (slot.is_connected()) slot.assign([&s](asio::cancellation_type type) { s.cancel(type); });
        if (already != asio::cancellation_type::none) s.cancel(already);
        asio::co_spawn(executor, episode_body(s), [slot, handler = std::move(handler)](std::exception_ptr e) mutable {
          if (slot.is_connected()) slot.clear();
          std::move(handler)(e);
        });
      },
      token);
}

}  // namespace

task<EpisodeResult> run_erased(std::unique_ptr<AdapterBundle> bundle, EpisodeConfig config, Trace& trace) {
  if (auto valid = validate(config); !valid) {
    EpisodeResult rejected;
    rejected.end_reason = EndReason::invalid_config;
    rejected.end_detail = valid.error().message;
    co_return rejected;
  }
  const Adapters adapters = bundle->adapters();
  EpisodeState state(adapters, config, trace);
  // The awaiting coroutine's own settings: a cancellation is this episode's to handle (it must not throw at the
  // await below), and the setting is given back before returning.
  const bool throws_if_cancelled = co_await asio::this_coro::throw_if_cancelled();
  co_await asio::this_coro::throw_if_cancelled(false);
  const asio::cancellation_type already = (co_await asio::this_coro::cancellation_state).cancelled();
  std::exception_ptr failure;
  try {
    co_await async_run_episode(state, co_await asio::this_coro::executor, already, asio::use_awaitable);
  } catch (...) {
    failure = std::current_exception();
  }
  co_await asio::this_coro::throw_if_cancelled(throws_if_cancelled);
  if (failure) std::rethrow_exception(failure);
  state.list_unchecked();
  EpisodeResult result;
  result.end_reason = state.end_reason.value_or(EndReason::budget_spent);
  result.end_detail = std::move(state.end_detail);
  result.steps_used = state.steps_used;
  result.interventions = state.interventions;
  result.unchecked_chunks = std::move(state.unchecked);
  result.summary = summarize(trace);
  result.seams = state.seams.stats();
  co_return result;
}

}  // namespace runtime
}  // namespace spotter
