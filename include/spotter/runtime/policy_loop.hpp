#pragma once
// The policy loop: the policy leads, chunk after chunk — observe, infer, execute — and pauses ONLY at a chunk
// boundary, either at the lead limit (chunk i may start only if i - j <= K) or when parked for a confirmed error.
// The lead limit is backpressure: a permit goes into a channel of capacity K before each policy chunk starts, and
// with K permits outstanding the send blocks (a lead_pause span) until the supervisor takes one back.
#include <fmt/format.h>

#include <asio/use_awaitable.hpp>
#include <memory>
#include <utility>

#include "spotter/runtime/episode_state.hpp"

namespace spotter::runtime {

/// observe -> infer -> execute one chunk, and number its record. Every policy chunk runs through here, and so
/// does each chunk of an act step in a repair. A failure ends the episode with its reason.
inline task<result<ChunkPtr>> run_chunk(EpisodeState& s, int lead) {
  const int index = s.next_chunk_index++;
  result<Observation> observation;  // assigned below, or the adapter's exception
  try {
    observation = co_await s.parts.env.observe();
  } catch (...) {
    observation = caught("environment observe()");
  }
  if (!observation) {
    s.end_with(EndReason::env_failure, "observe() failed: " + observation.error_value().describe());
    s.instant(EventKind::env_failure, s.end_detail, index, index);
    co_return unexpected{observation.error_value()};
  }
  const auto inference = s.begin(EventKind::inference, index, index);
  s.trace[inference].lead = lead;
  result<ActionChunk> chunk;  // assigned below, or the adapter's exception
  try {
    chunk = co_await s.parts.policy.infer(*observation, s.config.instruction);
  } catch (...) {
    chunk = caught("policy infer()");
  }
  const duration inferred = s.now();
  s.end_at(inferred, inference);
  if (chunk && chunk->server_time) s.trace[inference].server_s = to_seconds(*chunk->server_time);
  if (chunk && (chunk->execute_steps < 1 || chunk->execute_steps > chunk->horizon()))
    chunk = fail(errc::invalid_reply, fmt::format("the policy returned execute_steps = {} for a horizon of {}",
                                                  chunk->execute_steps, chunk->horizon()));
  if (!chunk) {
    s.end_with(EndReason::policy_failure, "infer() failed: " + chunk.error_value().describe());
    s.instant(EventKind::policy_failure, s.end_detail, index, index);
    co_return unexpected{chunk.error_value()};
  }
  chunk->execute_steps = chunk->steps_within(s.remaining_steps());
  const auto execution = s.begin_at(inferred, EventKind::execution, index, index);  // gap-free by construction
  result<ChunkRecord> record;  // assigned below, or the adapter's exception
  try {
    record = co_await s.parts.env.execute(*chunk);
  } catch (...) {
    record = caught("environment execute()");
  }
  if (record && (record->steps() < 0 || record->steps() > chunk->execute_steps))
    record = fail(errc::invalid_reply,
                  fmt::format("execute() reported {} steps for a chunk of {}", record->steps(), chunk->execute_steps));
  if (!record) {
    s.end(execution);
    s.end_with(EndReason::env_failure, "execute() failed: " + record.error_value().describe());
    s.instant(EventKind::env_failure, s.end_detail, index, index);
    co_return unexpected{record.error_value()};
  }
  const std::int64_t steps = record->steps();
  record->index = index;
  record->first_step = s.steps_used;
  record->end_step = s.steps_used + steps;
  record->source = s.in_repair ? ChunkSource::repair_act : ChunkSource::policy;
  s.steps_used += steps;
  s.chunk_ended = s.now();
  s.end_at(s.chunk_ended, execution).steps = steps;
  co_return s.records_pool.make(std::move(*record));
}

/// Waits at a chunk boundary while the supervisor runs a repair (a repair_pause span). Returns when it ended.
inline task<duration> park(EpisodeState& s) {
  const auto pause = s.begin(EventKind::repair_pause);
  s.parked.try_send(asio::error_code{}, 1);
  co_await s.resume.async_receive(asio::use_awaitable);
  const duration resumed = s.now();
  s.end_at(resumed, pause);
  co_return resumed;
}

inline task<void> policy_loop(EpisodeState& s) {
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
      co_await s.permits.async_send(asio::error_code{}, 0, asio::use_awaitable);
      if (s.gate_pause) s.end(*s.gate_pause);  // (a repair that took over at the gate closed it already)
      s.gate_pause.reset();
      if (s.repair_requested) co_await park(s);
      if (s.should_end()) break;
    }
    auto chunk = co_await run_chunk(s, s.next_chunk_index - s.checked_through);
    if (!chunk) break;
    boundary = s.chunk_ended;
    // The channel holds K + 2 records and at most K chunks are unchecked, so try_send always has room; it hands
    // the record to a waiting supervisor without suspending the policy loop.
    if (supervised && !s.records.try_send(asio::error_code{}, *chunk)) {
      co_await s.records.async_send(asio::error_code{}, *chunk, asio::use_awaitable);
      boundary = s.now();
    }
  }
  s.instant(EventKind::episode_end, std::string(to_string(*s.end_reason)) + ": " + s.end_detail).steps = s.steps_used;
  if (supervised) {
    co_await s.records.async_send(asio::error_code{}, ChunkPtr{}, asio::use_awaitable);
    s.parked.try_send(asio::error_code{}, 0);  // a repair still waiting for a boundary will not get one
  }
}

}  // namespace spotter::runtime
