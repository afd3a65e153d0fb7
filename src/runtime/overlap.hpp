#pragma once
// Inference overlapped with execution (OverlapOptions, real-time chunking at the seams): while a chunk's last s steps
// execute, the next chunk is asked for from the observation before them, in a coroutine of its own; at the seam its
// first d rows are skipped, d being the steps of the prefix that actually ran. A reply taken too late after its
// prefix is discarded and asked again; a repair or the episode's end cancels the call in flight and awaits it.
#include <fmt/format.h>

#include <algorithm>
#include <asio/bind_cancellation_slot.hpp>
#include <asio/co_spawn.hpp>
#include <asio/post.hpp>
#include <asio/use_awaitable.hpp>
#include <optional>
#include <string>
#include <string_view>
#include <utility>

#include "chunk_steps.hpp"

namespace spotter::runtime {

/// Rows [first, first + count) of a chunk's actions, as a chunk that executes all of them.
inline ActionChunk rows_of(const ActionChunk& chunk, int first, int count) {
  ActionChunk piece;
  piece.actions = chunk.actions.middleRows(first, count);
  piece.execute_steps = count;
  return piece;
}

/// One chunk executed in two calls: the tail's steps follow the head's (telemetry summed, the ends the tail's).
inline void append_record(ChunkRecord& head, ChunkRecord&& tail) {
  head.end_step = head.first_step + head.steps() + tail.steps();
  for (auto& frame : tail.frames) head.frames.push_back(std::move(frame));
  for (auto& event : tail.gripper_events) head.gripper_events.push_back(event);
  for (std::size_t a = 0; a < head.arms.size() && a < tail.arms.size(); ++a) {
    ArmTelemetry& h = head.arms[a];
    const ArmTelemetry& t = tail.arms[a];
    h.commanded_translation_m += t.commanded_translation_m;
    h.commanded_rotation_rad += t.commanded_rotation_rad;
    h.gripper_command = t.gripper_command;
    h.achieved_travel_m += t.achieved_travel_m;
    h.aperture_mm = t.aperture_mm;
    h.max_contact_force_n = std::max(h.max_contact_force_n, t.max_contact_force_n);
    h.ee_pose_end = t.ee_pose_end;
  }
  if (!tail.end_pose.empty()) head.end_pose = std::move(tail.end_pose);
}

/// The next chunk's call, in its own coroutine; its span ends when it returns.
inline task<void> infer_next(EpisodeState& s) {
  NextChunk& n = s.next;
  auto infer = [&] {
    return n.conditioned ? s.parts.policy.infer(n.observation, s.config.instruction, n.prefix)
                         : s.parts.policy.infer(n.observation, s.config.instruction);
  };
  n.reply = co_await as_value("policy infer()", infer);
  n.arrived = s.now();
  s.end_at(n.arrived, n.span);
}

/// Asks for the next chunk from `observation` while rows [first, first + frozen) of `chunk` are about to execute.
inline void start_next(EpisodeState& s, Observation observation, const ActionChunk& chunk, int first, int frozen,
                       int index) {
  NextChunk& n = s.next;
  n.active = n.running = true;
  n.reply.reset();
  n.observation = std::move(observation);
  n.conditioned = s.parts.policy.conditions_on_prefix();
  n.prefix.actions = chunk.actions.middleRows(first, frozen);
  n.prefix.continuation = chunk.actions.bottomRows(chunk.horizon() - first - frozen);
  n.frozen_executed = 0;
  n.prefix_started = n.prefix_ended = s.now();
  n.span = s.begin(EventKind::inference, index + 1, index + 1);
  TraceEvent& e = s.trace[n.span];
  e.overlapped = true;
  e.detail = fmt::format("asked for {} steps before chunk {} ends{}", frozen, index,
                         n.conditioned ? ", conditioned on them" : "");
  asio::co_spawn(s.parts.clock.context(), infer_next(s),
                 asio::bind_cancellation_slot(n.signal.slot(), [&s](std::exception_ptr e) {
                   s.next.running = false;
                   if (e && !s.next.reply) s.next.reply = fail(errc::adapter_threw, "policy infer() escaped");
                   // Two: a repair at the gate and the policy loop stopping may both wait (waits loop on running).
                   s.next_ready.try_send(asio::error_code{}, 0);
                   s.next_ready.try_send(asio::error_code{}, 0);
                 }));
}

/// Waits for the next chunk's call to return; false: the policy loop was cancelled first.
inline task<bool> await_next(EpisodeState& s) {
  while (s.next.running) {
    auto [cancelled, unused] = co_await s.next_ready.async_receive(no_throw);
    (void)unused;
    if (cancelled && s.next.running) co_return false;
  }
  s.next_ready.try_receive([](asio::error_code, int) {});  // (its signal, when it returned before the wait)
  co_return true;
}

/// Cancels the next chunk's call (a repair takes over, the episode ends) and waits until it has returned: nothing
/// outlives what started it. Its reply, if it came, is never executed.
inline task<void> drop_next(EpisodeState& s, std::string_view why) {
  NextChunk& n = s.next;
  if (!n.active) co_return;
  const bool in_flight = n.running;
  n.interrupt();
  while (n.running) co_await s.next_ready.async_receive(no_throw);
  s.next_ready.try_receive([](asio::error_code, int) {});
  TraceEvent& e = s.trace[n.span];
  e.cancelled = true;
  e.detail += fmt::format("; {}: {}", in_flight ? "cancelled" : "never executed", why);
  n.active = false;
  n.reply.reset();
}

/// The seam rule for a chunk that was not conditioned on what ran before it: blend fades its rows from row d in from
/// the old chunk's continuation (past its end, or without one: the last executed action). Grippers are not blended
/// (a half-closed command is no command).
inline void blend_seam(ActionChunk& chunk, int d, const Eigen::MatrixXd& continuation, const Eigen::RowVectorXd& last,
                       int window) {
  if (last.size() == 0) return;
  const int rows = std::min(window, chunk.horizon() - d);
  for (int k = 0; k < rows; ++k) {
    const double alpha = static_cast<double>(k + 1) / (window + 1);
    const Eigen::RowVectorXd old = k < continuation.rows() ? Eigen::RowVectorXd(continuation.row(k)) : last;
    for (Eigen::Index c = 0; c < chunk.actions.cols() && c < old.size(); ++c)
      if (c % 7 != 6) chunk.actions(d + k, c) = (1 - alpha) * old[c] + alpha * chunk.actions(d + k, c);
  }
}

/// The next chunk's reply, once it is taken at the boundary: nullopt when it is discarded (too late for its frozen
/// prefix, or all of it frozen) and must be asked again; an error ends the episode.
inline task<result<std::optional<ActionChunk>>> take_next(EpisodeState& s, int lead, int index, int& skip) {
  const OverlapOptions& o = s.config.overlap;
  NextChunk& n = s.next;
  TraceEvent& span = s.trace[n.span];
  span.chunk_first = span.chunk_last = index;
  span.lead = lead;
  if (n.running) {  // the robot stands at the end of the frozen prefix (a hold, as the trace shows)
    const auto wait = s.begin(EventKind::seam_wait, index, index);
    const bool returned = co_await await_next(s);
    TraceEvent& e = s.end(wait);
    if (!returned) {
      s.mark_cancelled(e);
      co_return cancelled_episode();
    }
  }
  s.next_ready.try_receive([](asio::error_code, int) {});
  if (s.cancel_requested()) co_return cancelled_episode();  // (the policy loop drops the call)
  n.active = false;
  result<ActionChunk> reply = std::move(*n.reply);
  n.reply.reset();
  if (!accept_reply(s, reply, n.span, index)) co_return unexpected{reply.error()};
  // d: the frozen actions the robot actually executed; the wait is measured at their own rate.
  const int d = n.frozen_executed;
  s.trace[n.span].steps = d;
  const duration late = s.now() - n.prefix_ended;
  const duration per_step = d > 0 ? (n.prefix_ended - n.prefix_started) / d : duration::zero();
  const std::int64_t late_steps =
      per_step > duration::zero() ? (late.count() + per_step.count() - 1) / per_step.count() : 0;
  std::string discard;
  if (late_steps > o.max_wait_steps)
    discard = fmt::format("it was taken {} steps after its frozen prefix of {} ended (overlap.max_wait_steps = {})",
                          late_steps, d, o.max_wait_steps);
  else if (d >= reply->horizon())
    discard = fmt::format("all {} of its actions were frozen ({} executed while it ran)", reply->horizon(), d);
  if (discard.empty()) {
    s.discards_in_a_row = 0;
    skip = d;
    if (!n.conditioned && o.seam == SeamRule::blend)
      blend_seam(*reply, d, n.prefix.continuation, s.seams.last_action(), o.blend_steps);
    co_return std::optional<ActionChunk>(std::move(*reply));
  }
  s.instant(EventKind::chunk_discarded, discard + "; asked again", index, index);
  if (++s.discards_in_a_row >= o.max_discards) {
    s.end_with(EndReason::stale_chunks,
               fmt::format("{} overlapped replies in a row could not be used (the last: {}); raise "
                           "overlap.max_wait_steps or observe_before_end_steps, or turn overlap off",
                           s.discards_in_a_row, discard));
    co_return fail(errc::timeout, s.end_detail);
  }
  co_return std::optional<ActionChunk>{};
}

/// One policy chunk with inference overlapped: its chunk is the reply asked for during the previous chunk (from row
/// d on), or asked for now; while its last s steps execute, the next chunk is asked for from the observation before
/// them. Same failures, cancellations and numbering as run_chunk().
inline task<result<ChunkPtr>> run_overlapped_chunk(EpisodeState& s, int lead, EpisodePart& part) {
  const OverlapOptions& o = s.config.overlap;
  const int index = s.next_chunk_index++;
  std::optional<ActionChunk> chunk;
  std::optional<Observation> seen;  // what a chunk asked for now was asked from (the robot has not moved since)
  int skip = 0;
  if (s.next.active) {
    auto taken = co_await take_next(s, lead, index, skip);
    if (!taken) co_return unexpected{taken.error()};
    chunk = std::move(*taken);
  }
  duration started = s.now();
  if (!chunk) {  // asked for at the boundary, the robot standing
    // (j may have moved while a discarded reply was awaited: the lead is i - j now)
    auto asked = co_await ask_at_boundary(s, part, index, index - s.checked_through);
    if (!asked) co_return unexpected{asked.error()};
    if (o.seam == SeamRule::blend) blend_seam(asked->chunk, 0, {}, s.seams.last_action(), o.blend_steps);
    chunk = std::move(asked->chunk);
    seen = std::move(asked->observation);
    started = asked->at;
  }
  const int steps =
      static_cast<int>(std::min<std::int64_t>({chunk->execute_steps, chunk->horizon() - skip, s.remaining_steps()}));
  const int frozen =
      o.observe_before_end_steps == 0 || o.observe_before_end_steps > steps ? steps : o.observe_before_end_steps;
  // The next chunk is asked for only if it could start now: at the lead limit its reply would wait for the gate.
  const bool could_start = !s.parts.supervised() || index + 1 - s.checked_through <= s.config.lead_limit_chunks;
  const bool ask_next = s.remaining_steps() > steps && !s.repair_requested && could_start;
  const int head = ask_next ? steps - frozen : steps;
  if (ask_next && head == 0 && !seen) {
    auto observation = co_await observe_now(s, part, index);
    if (!observation) co_return unexpected{observation.error()};
    seen = std::move(*observation);
    started = s.now();
  }
  const auto execution = s.begin_at(started, EventKind::execution, index, index);
  std::optional<ChunkRecord> record;
  if (head > 0) {
    auto first = co_await execute_piece(s, part, rows_of(*chunk, skip, head), execution, index);
    if (!first) co_return unexpected{first.error()};
    record = std::move(*first);
  }
  if (ask_next && !s.cancel_requested()) {
    // (A repair decided while the head ran would cancel the call at the boundary: the tail runs, nothing is asked.)
    const bool asks = !s.repair_requested;
    if (asks && head > 0) {
      auto observation = co_await observe_now(s, part, index);  // (failed: the head ran, its steps count)
      if (!observation) co_return finish_chunk(s, std::move(*record), index, execution, chunk->actions, skip);
      seen = std::move(*observation);
    }
    if (asks) {
      start_next(s, std::move(*seen), *chunk, skip + head, frozen, index);
      co_await asio::post(s.parts.clock.context(), asio::use_awaitable);  // the call is made before the tail moves
      s.next.prefix_started = s.now();
    }
    auto tail = co_await execute_piece(s, part, rows_of(*chunk, skip + head, frozen), execution, index);
    if (asks) s.next.prefix_ended = s.now();
    if (!tail) {
      if (!record) co_return unexpected{tail.error()};
      co_return finish_chunk(s, std::move(*record), index, execution, chunk->actions, skip);
    }
    if (asks) s.next.frozen_executed = static_cast<int>(tail->steps());
    if (record)
      append_record(*record, std::move(*tail));
    else
      record = std::move(*tail);
  }
  if (!record) {  // (cancelled before anything moved)
    s.mark_cancelled(s.end(execution));
    co_return cancelled_episode();
  }
  co_return finish_chunk(s, std::move(*record), index, execution, chunk->actions, skip);
}

}  // namespace spotter::runtime
