#pragma once
// The policy loop: the policy leads, chunk after chunk — observe, infer, execute — and pauses ONLY at a chunk
// boundary, either at the lead limit (chunk i may start only if i - j <= K) or when parked for a confirmed error.
// The lead limit is backpressure: a permit goes into a channel of capacity K before each policy chunk starts, and
// with K permits outstanding the send blocks (a lead_pause span) until the supervisor takes one back.
//
// When it stops (any end) it cancels the supervisor's calls in flight; when the episode was cancelled it also
// waits for the environment calls in flight (a repair's motion) and tells the environment to hold.
#include <fmt/format.h>

#include <asio/this_coro.hpp>
#include <asio/use_awaitable.hpp>
#include <memory>
#include <utility>

#include "episode_state.hpp"

namespace spotter::runtime {

/// observe -> infer -> execute one chunk, and number its record. Every policy chunk runs through here (on the
/// policy loop, `part`), and so does each chunk of an act step in a repair (on the supervisor). A failure ends the
/// episode with its reason; a cancellation stops it at the next await, and an inference's reply that arrives after
/// it is never executed.
inline task<result<ChunkPtr>> run_chunk(EpisodeState& s, int lead, EpisodePart& part) {
  const auto cancelled = [] { return fail(errc::cancelled, "the episode was cancelled"); };
  const int index = s.next_chunk_index++;
  // Each call named before its co_await (g++ 12 mishandles some lambdas written inside one).
  auto observe = [&] { return s.parts.env.observe(); };
  auto observation = co_await env_call(s, part, "environment observe()", observe);
  if (s.cancel_requested()) co_return cancelled();
  if (!observation) {
    s.end_with(EndReason::env_failure, "observe() failed: " + observation.error().describe());
    s.instant(EventKind::env_failure, s.end_detail, index, index);
    co_return unexpected{observation.error()};
  }
  const auto inference = s.begin(EventKind::inference, index, index);
  s.trace[inference].lead = lead;
  auto infer = [&] { return s.parts.policy.infer(*observation, s.config.instruction); };
  auto chunk = co_await as_value("policy infer()", infer);
  const duration inferred = s.now();
  s.end_at(inferred, inference);
  if (s.cancel_requested()) {  // abandoned: whatever it returned is never executed
    s.mark_cancelled(s.trace[inference], "its reply is never executed");
    co_return cancelled();
  }
  if (chunk && chunk->server_time) s.trace[inference].server_s = to_seconds(*chunk->server_time);
  if (chunk && (chunk->execute_steps < 1 || chunk->execute_steps > chunk->horizon()))
    chunk = fail(errc::invalid_reply, fmt::format("the policy returned execute_steps = {} for a horizon of {}",
                                                  chunk->execute_steps, chunk->horizon()));
  if (!chunk) {
    s.trace[inference].failed = true;  // the span says so too: a deadline or a refused reply gave no chunk
    s.end_with(EndReason::policy_failure, "infer() failed: " + chunk.error().describe());
    s.instant(EventKind::policy_failure, s.end_detail, index, index);
    co_return unexpected{chunk.error()};
  }
  chunk->execute_steps = chunk->steps_within(s.remaining_steps());
  const auto execution = s.begin_at(inferred, EventKind::execution, index, index);  // gap-free by construction
  auto execute = [&] { return s.parts.env.execute(*chunk); };
  auto record = co_await env_call(s, part, "environment execute()", execute);
  if (record && (record->steps() < 0 || record->steps() > chunk->execute_steps))
    record = fail(errc::invalid_reply,
                  fmt::format("execute() reported {} steps for a chunk of {}", record->steps(), chunk->execute_steps));
  if (!record) {
    if (s.cancel_requested()) {  // cut mid-chunk: the steps it ran are the environment's to know
      s.mark_cancelled(s.end(execution), "mid-chunk");
      co_return cancelled();
    }
    s.end(execution);
    s.end_with(EndReason::env_failure, "execute() failed: " + record.error().describe());
    s.instant(EventKind::env_failure, s.end_detail, index, index);
    co_return unexpected{record.error()};
  }
  // A record that came back despite a cancellation (a partial one, or an environment that finished the chunk)
  // counts: those steps ran. It is never sent to the supervisor, so the result lists it as unchecked.
  const std::int64_t steps = record->steps();
  record->index = index;
  record->first_step = s.steps_used;
  record->end_step = s.steps_used + steps;
  record->source = s.in_repair ? ChunkSource::repair_act : ChunkSource::policy;
  s.steps_used += steps;
  s.chunk_ended = s.now();
  s.end_at(s.chunk_ended, execution).steps = steps;
  s.note_policy_chunk(*record);
  co_return s.records_pool.make(std::move(*record));
}

/// Waits at a chunk boundary while the supervisor runs a repair (a repair_pause span). Returns when it ended.
inline task<duration> park(EpisodeState& s) {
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
    auto chunk = co_await run_chunk(s, s.next_chunk_index - s.checked_through, s.policy_part);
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
  if (supervised) s.stop_supervision();
  co_await hold_environment(s);
  s.ended_at = s.now();
}

}  // namespace spotter::runtime
