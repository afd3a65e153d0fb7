#pragma once
// The policy loop: the policy leads, chunk after chunk — observe, infer, execute (or, with OverlapOptions, the
// next chunk asked for while this one executes, real-time chunking at the seams) — and pauses ONLY at a chunk
// boundary, either at the lead limit (chunk i may start only if i - j <= K) or when parked for a confirmed error.
// The lead limit is backpressure: a permit goes into a channel of capacity K before each policy chunk starts, and
// with K permits outstanding the send blocks (a lead_pause span) until the supervisor takes one back.
//
// When it stops (any end) it cancels the supervisor's calls in flight; when the episode was cancelled it also
// waits for the environment calls in flight (a repair's motion) and tells the environment to hold.
#include <asio/this_coro.hpp>
#include <asio/use_awaitable.hpp>

#include "chunk_steps.hpp"
#include "overlap.hpp"

namespace spotter::runtime {

/// Waits at a chunk boundary while the supervisor runs a repair (a repair_pause span). Returns when it ended. The
/// next chunk's call in flight is cancelled first: the repair moves the arm away from what it was asked from.
inline task<duration> park(EpisodeState& s) {
  co_await drop_next(s, "a repair takes over at this boundary");
  s.seams.broken();
  const auto pause = s.begin(EventKind::repair_pause);
  s.parked.try_send(asio::error_code{}, 1);
  auto [cancelled, resumed_by] = co_await s.resume.async_receive(no_throw);
  (void)resumed_by;
  const duration resumed = s.now();
  TraceEvent& e = s.end_at(resumed, pause);
  if (cancelled) s.mark_cancelled(e, "the repair goes on until its motion stops");
  co_return resumed;
}

/// Tells the environment to hold, once, after the episode was cancelled: when every other environment call has
/// returned. An environment without hold() is named in the trace instead; a hold() that fails (or throws) is
/// recorded, and the episode still ends cancelled.
inline task<void> hold_environment(EpisodeState& s) {
  if (!s.cancel_requested() || s.hold_done) co_return;
  s.hold_done = true;
  while (s.policy_part.env_calls + s.supervisor_part.env_calls > 0) {
    s.hold_waiting = true;
    co_await s.env_released.async_receive(no_throw);
  }
  s.hold_waiting = false;
  if (!s.parts.env.can_hold()) {
    s.instant(EventKind::hold, "environment has no hold(): its own safety layer must stop the robot");
    co_return;
  }
  const auto id = s.begin(EventKind::hold);
  auto hold = [&] { return s.parts.env.hold(); };
  const auto held = co_await as_value("environment hold()", hold);
  TraceEvent& e = s.end(id);
  e.failed = !held;
  e.detail = held ? "the environment holds" : "failed: " + held.error().describe();
}

inline task<void> policy_loop(EpisodeState& s) {
  // Cancellation is handled at each await below (its error code, then the state); the hold must still run after.
  co_await asio::this_coro::throw_if_cancelled(false);
  const bool supervised = s.parts.supervised();
  duration boundary = s.now();  // when the policy loop reached its current chunk boundary
  for (;;) {
    if (s.should_end()) break;
    if (s.repair_requested) boundary = co_await park(s);
    if (s.should_end()) break;
    if (supervised && !s.permits.try_send(asio::error_code{}, 0)) {
      // At the lead limit: i - j would exceed K. Wait for the supervisor to take a permit back. Nothing has
      // suspended since the boundary was reached, so the pause starts then (the timeline has no gap).
      s.gate_pause = s.begin_at(boundary, EventKind::lead_pause, s.next_chunk_index, s.next_chunk_index);
      auto [cancelled] = co_await s.permits.async_send(asio::error_code{}, 0, no_throw);
      if (s.gate_pause) {  // (a repair that took over at the gate closed it already)
        TraceEvent& e = s.end(*s.gate_pause);
        if (cancelled) s.mark_cancelled(e);
      }
      s.gate_pause.reset();
      if (cancelled || s.should_end()) break;
      if (s.repair_requested) co_await park(s);
      if (s.should_end()) break;
    }
    const int lead = s.next_chunk_index - s.checked_through;
    result<ChunkPtr> chunk = cancelled_episode();
    if (s.config.overlap.enabled)
      chunk = co_await run_overlapped_chunk(s, lead, s.policy_part);
    else
      chunk = co_await run_chunk(s, lead, s.policy_part);
    if (!chunk || s.should_end()) break;  // (a cancellation during the chunk: its record is not sent)
    boundary = s.chunk_ended;
    // The channel holds K + 2 records and at most K chunks are unchecked, so try_send always has room; it hands
    // the record to a waiting supervisor without suspending the policy loop.
    if (supervised && !s.records.try_send(asio::error_code{}, *chunk)) {
      auto [cancelled] = co_await s.records.async_send(asio::error_code{}, *chunk, no_throw);
      if (cancelled) break;
      boundary = s.now();
    }
  }
  s.policy_part.interruptible = false;  // from here on nothing in the policy loop is cancelled: the hold must run
  co_await drop_next(s, s.cancel_requested() ? "the episode was cancelled" : "the episode ended");
  if (supervised) s.stop_supervision();
  co_await hold_environment(s);
  s.ended_at = s.now();
}

}  // namespace spotter::runtime
