#pragma once
// One chunk of the paper's schedule — observe, infer, execute — and the steps it is made of, which the overlapped
// schedule (overlap.hpp) shares: each failure ends the episode with its reason, a cancellation stops it at the next
// await, and a reply that arrives after the cancellation is never executed.
#include <fmt/format.h>

#include <cstdint>
#include <utility>

#include "episode_state.hpp"

namespace spotter::runtime {

inline unexpected cancelled_episode() { return fail(errc::cancelled, "the episode was cancelled"); }

/// observe(); a failure ends the episode.
inline task<result<Observation>> observe_now(EpisodeState& s, EpisodePart& part, int index) {
  // Each call named before its co_await (g++ 12 mishandles some lambdas written inside one).
  auto observe = [&] { return s.parts.env.observe(); };
  auto observation = co_await env_call(s, part, "environment observe()", observe);
  if (s.cancel_requested()) co_return cancelled_episode();
  if (!observation) {
    s.end_with(EndReason::env_failure, "observe() failed: " + observation.error().describe());
    s.instant(EventKind::env_failure, s.end_detail, index, index);
  }
  co_return observation;
}

/// A policy's reply, checked: a failed call or an invalid chunk ends the episode (its span says it gave none).
inline bool accept_reply(EpisodeState& s, result<ActionChunk>& chunk, Trace::event_id inference, int index) {
  if (chunk && chunk->server_time) s.trace[inference].server_s = to_seconds(*chunk->server_time);
  if (chunk && (chunk->execute_steps < 1 || chunk->execute_steps > chunk->horizon()))
    chunk = fail(errc::invalid_reply, fmt::format("the policy returned execute_steps = {} for a horizon of {}",
                                                  chunk->execute_steps, chunk->horizon()));
  if (chunk) return true;
  s.trace[inference].failed = true;  // a deadline or a refused reply gave no chunk
  s.end_with(EndReason::policy_failure, "infer() failed: " + chunk.error().describe());
  s.instant(EventKind::policy_failure, s.end_detail, index, index);
  return false;
}

/// env.execute(piece), its record checked. A failure ends the episode (the execution span is closed, marked when
/// a cancellation cut it).
inline task<result<ChunkRecord>> execute_piece(EpisodeState& s, EpisodePart& part, const ActionChunk& piece,
                                               Trace::event_id execution, int index) {
  auto execute = [&] { return s.parts.env.execute(piece); };
  auto record = co_await env_call(s, part, "environment execute()", execute);
  if (record && (record->steps() < 0 || record->steps() > piece.execute_steps))
    record = fail(errc::invalid_reply,
                  fmt::format("execute() reported {} steps for a chunk of {}", record->steps(), piece.execute_steps));
  if (record) co_return record;
  if (s.cancel_requested()) {  // cut mid-chunk: the steps it ran are the environment's to know
    s.mark_cancelled(s.end(execution), "mid-chunk");
    co_return cancelled_episode();
  }
  s.end(execution);
  s.end_with(EndReason::env_failure, "execute() failed: " + record.error().describe());
  s.instant(EventKind::env_failure, s.end_detail, index, index);
  co_return record;
}

/// Numbers a completed chunk's record and counts its steps; a policy chunk's executed rows (`actions` from row
/// `first_row`) go to the seam figures. A record that came back despite a cancellation (a partial one, or an
/// environment that finished the chunk) counts: those steps ran. It is never sent to the supervisor, so the result
/// lists it as unchecked.
inline ChunkPtr finish_chunk(EpisodeState& s, ChunkRecord&& record, int index, Trace::event_id execution,
                             const Eigen::MatrixXd& actions, int first_row) {
  const std::int64_t steps = record.steps();
  if (!s.in_repair) s.seams.executed(actions.middleRows(first_row, steps));
  record.index = index;
  record.first_step = s.steps_used;
  record.end_step = s.steps_used + steps;
  record.source = s.in_repair ? ChunkSource::repair_act : ChunkSource::policy;
  s.steps_used += steps;
  s.chunk_ended = s.now();
  s.end_at(s.chunk_ended, execution).steps = steps;
  s.note_policy_chunk(record);
  return s.records_pool.make(std::move(record));
}

/// A chunk asked for at a chunk boundary, the robot standing: the observation it was asked from, the checked reply,
/// and when it came.
struct AskedChunk {
  Observation observation;
  ActionChunk chunk;
  duration at{};
};

/// observe -> infer, as an inference span with `lead`; a failure ends the episode with its reason, a cancellation
/// stops it, and a reply that arrives after the cancellation is never executed.
inline task<result<AskedChunk>> ask_at_boundary(EpisodeState& s, EpisodePart& part, int index, int lead) {
  auto observation = co_await observe_now(s, part, index);
  if (!observation) co_return unexpected{observation.error()};
  const auto inference = s.begin(EventKind::inference, index, index);
  s.trace[inference].lead = lead;
  auto infer = [&] { return s.parts.policy.infer(*observation, s.config.instruction); };
  auto chunk = co_await as_value("policy infer()", infer);
  const duration inferred = s.now();
  s.end_at(inferred, inference);
  if (s.cancel_requested()) {  // abandoned: whatever it returned is never executed
    s.mark_cancelled(s.trace[inference], "its reply is never executed");
    co_return cancelled_episode();
  }
  if (!accept_reply(s, chunk, inference, index)) co_return unexpected{chunk.error()};
  co_return AskedChunk{std::move(*observation), std::move(*chunk), inferred};
}

/// observe -> infer -> execute one chunk, and number its record. Every policy chunk of the paper's schedule runs
/// through here (on the policy loop, `part`), and so does each chunk of an act step in a repair (on the
/// supervisor).
inline task<result<ChunkPtr>> run_chunk(EpisodeState& s, int lead, EpisodePart& part) {
  const int index = s.next_chunk_index++;
  auto asked = co_await ask_at_boundary(s, part, index, lead);
  if (!asked) co_return unexpected{asked.error()};
  ActionChunk& chunk = asked->chunk;
  chunk.execute_steps = chunk.steps_within(s.remaining_steps());
  const auto execution = s.begin_at(asked->at, EventKind::execution, index, index);  // gap-free by construction
  auto record = co_await execute_piece(s, part, chunk, execution, index);
  if (!record) co_return unexpected{record.error()};
  co_return finish_chunk(s, std::move(*record), index, execution, chunk.actions, 0);
}

}  // namespace spotter::runtime
