#pragma once
// A repair: once the policy loop is parked at its chunk boundary, the plan runs segment by segment through the
// repair executor (at most 3 segments and 8 primitives), the judge reviewing a fresh observation after each one
// (continue, fixed, give up); then the policy resumes from the repaired state and the next window is a forced
// verification of the judge's expectation.
//
// No chunk is discarded: the policy chunks that completed between the verdict and the takeover (the verdict's
// stale steps, recorded with it) are taken in at the takeover — j advances, so the lead limit cannot hold the
// policy after the repair — and screened with the verification window, which shows them to the judge apart from
// the chunks that ran after the repair. Nothing waits for them: the repair starts at the boundary.
//
// A cancellation stops the repair at its next await: a terminal one mid-segment (the executor's motion is
// cancelled), a partial one at the executor's next control step (episode_should_end() turns true); no review or
// further segment follows, and the policy loop, which waits for the motion to stop, tells the environment to hold.
#include <asio/use_awaitable.hpp>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include "judge_calls.hpp"
#include "policy_loop.hpp"
#include "screening.hpp"
#include "spotter/rules/repair_rules.hpp"

namespace spotter::runtime {

/// What the repair executor may use while the policy is parked.
class RepairSession final : public RepairContext {
 public:
  explicit RepairSession(EpisodeState& state) : s_(state) {}

  std::int64_t remaining_steps() const override { return s_.remaining_steps(); }
  void count_steps(std::int64_t steps) override {
    s_.steps_used += std::max<std::int64_t>(steps, 0);
    segment_steps += std::max<std::int64_t>(steps, 0);
  }
  bool episode_should_end() override { return s_.should_end(); }
  std::span<const Eigen::Isometry3d> takeover_pose() const override { return s_.takeover_pose; }
  int intervention_index() const override { return s_.interventions; }
  std::span<const ChunkPtr> history() const override { return s_.history; }
  task<result<ChunkPtr>> act_chunk() override {
    if (s_.should_end()) co_return fail(errc::budget_exhausted, "the episode has ended; no act chunk was run");
    auto chunk = co_await run_chunk(s_, 0, s_.supervisor_part);
    if (!chunk) co_return unexpected{chunk.error()};
    s_.history.push_back(*chunk);
    segment_steps += (*chunk)->steps();
    co_return *chunk;
  }

  std::int64_t segment_steps = 0;  // control steps of the segment running (a cancelled one's span shows them)

 private:
  EpisodeState& s_;
};

/// What a segment's span says: its control steps and why it stopped (or how it failed).
inline void describe_segment(TraceEvent& e, const result<SegmentReport>& report) {
  if (!report) {
    e.detail = "failed: " + report.error().describe();
  } else {
    e.steps = report->control_steps;
    e.detail = std::string(to_string(report->stop));
    if (!report->stop_detail.empty()) e.detail += ": " + report->stop_detail;
  }
}

/// `at_gate`: the policy loop waits at the lead limit (at a chunk boundary), so the repair takes over at once,
/// without the hand-off through park(): the loop's lead pause becomes its repair pause, and the permits of what is
/// checked meanwhile are held back until the repair ends (a permit would wake the loop).
inline task<void> repair_session(EpisodeState& s, Decision decision, bool at_gate) {
  std::optional<Trace::event_id> gate_repair_pause;
  if (at_gate) {
    const duration takeover = s.now();
    s.end_at(takeover, *s.gate_pause);
    s.gate_pause.reset();
    gate_repair_pause = s.begin_at(takeover, EventKind::repair_pause);  // a span of the policy loop's timeline
    co_await drop_next(s, "a repair takes over at this boundary");      // (what park() does on the other path)
    s.seams.broken();
  } else if (auto [cancelled, parked] = co_await s.parked.async_receive(no_throw); cancelled || s.supervision_over) {
    s.repair_requested = false;
    s.instant(EventKind::repair_abandoned, "the episode ended before the policy reached a chunk boundary");
    co_return;
  }
  s.in_repair = true;
  ++s.interventions;
  // The policy chunks that completed between the verdict and this boundary (the lane's last ones first).
  s.before_repair.chunks = std::move(s.lane_leftover);
  s.lane_leftover.clear();
  s.drain(s.before_repair.chunks);
  s.mark_checked(s.before_repair.chunks, "taken in at the takeover; screened with the verification window", at_gate);
  s.takeover_pose = s.history.empty() ? std::span<const Eigen::Isometry3d>{} : s.history.back()->end_pose;
  s.last_repair_kind = repair_kind(decision.plan);

  RepairSession session(s);
  Segment segment = std::move(decision.plan);
  int primitives_used = 0;
  for (int index = 0; !s.supervision_over; ++index) {
    if (auto ok = rules::check_segment(segment, index, primitives_used, s.config.repair); !ok) {
      s.instant(EventKind::plan_rejected, ok.error().message);
      break;
    }
    // The segment through the repair executor, as a span.
    const auto segment_span = s.begin(EventKind::repair_segment);
    session.segment_steps = 0;
    auto move = [&] { return s.parts.repairer->execute(segment, session); };
    auto report = co_await env_call(s, s.supervisor_part, "repair executor execute()", move);
    TraceEvent& segment_event = s.end(segment_span);
    describe_segment(segment_event, report);
    if (!report && s.cancel_requested()) {  // stopped mid-segment
      s.mark_cancelled(segment_event, "mid-segment");
      segment_event.steps = session.segment_steps;
    }
    // The budget counts the primitives that ran; steps after a stop never moved the arm.
    primitives_used += report ? std::min(report->primitives_executed, static_cast<int>(segment.steps.size()))
                              : static_cast<int>(segment.steps.size());
    if (!report || s.should_end()) break;
    // Act chunks are screened like any other chunk, before anything else is decided.
    std::optional<Screening> act_screening;
    if (!report->act_chunks.empty()) {
      Window acted{report->act_chunks};
      if (s.uses_screener()) act_screening = (co_await screen(s, acted)).screening;
      s.mark_checked(acted.chunks, "act chunks of the repair");
    }
    if (report->stop == StopReason::hand_back) break;
    if (index + 1 >= s.config.repair.max_segments) break;  // the segment budget is spent: hand back
    if (s.supervision_over) break;
    auto look = [&] { return s.parts.env.observe(); };
    auto checkpoint = co_await env_call(s, s.supervisor_part, "environment observe()", look);
    if (s.supervision_over) break;
    if (!checkpoint) {
      s.end_with(EndReason::env_failure, "observe() failed: " + checkpoint.error().describe());
      s.instant(EventKind::env_failure, s.end_detail);
      break;
    }
    ReviewInput input;
    input.segment_index = index;
    input.report = &*report;
    input.checkpoint = std::move(*checkpoint);
    input.act_screening = std::move(act_screening);
    input.diagnosis = decision.diagnosis;
    input.segments_left = s.config.repair.max_segments - index - 1;
    input.primitives_left = s.config.repair.max_primitives - primitives_used;
    input.episode = s.view();
    auto verdict = co_await review(s, input);
    if (!verdict || verdict->verdict != ReviewVerdict::continue_repair) break;
    segment = std::move(verdict->next);
  }
  s.expectation = std::move(decision.expectation);
  s.verification_pending = true;
  s.in_repair = false;
  s.repair_requested = false;
  if (gate_repair_pause) {
    TraceEvent& e = s.end(*gate_repair_pause);
    if (s.cancel_requested()) s.mark_cancelled(e, "the repair stopped");
    s.release_permits();  // the policy loop resumes from its gate (a cancelled one has left it already)
  } else {
    s.resume.try_send(asio::error_code{}, 1);
  }
}

}  // namespace spotter::runtime
