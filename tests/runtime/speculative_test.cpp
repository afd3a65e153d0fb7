// The speculative judge (SupervisionSchedule::speculative_judge), on the virtual clock: the call made on a first
// flag is used when the next check flags too, cancelled when it clears (no further attempt, nothing left running),
// and cancelled by the episode's end.
#include <set>

#include "spotter/runtime/run_episode.hpp"
#include "support.hpp"

using namespace spotter;
using spotter::test::Rig;
using std::chrono::milliseconds;

namespace {

// One check per chunk (0.8 s each), a 0.5 s screener; the listed chunks flag.
void speculating(Rig& rig, std::set<int> flagged, bool speculative = true) {
  rig.config.screening_period_chunks = 1;
  rig.config.step_budget = 16 * 10;
  rig.config.schedule.speculative_judge = speculative;
  rig.screener.latency = [](int) { return milliseconds(500); };
  rig.screener.risk = [flagged](const Window& w) { return flagged.count(w.first_index()) ? 7 : 0; };
}

const TraceEvent* first_of(const Rig& rig, EventKind kind, const std::string& detail_prefix = {}) {
  for (const auto& e : rig.trace.events())
    if (e.kind == kind && e.detail.rfind(detail_prefix, 0) == 0) return &e;
  return nullptr;
}

}  // namespace

TEST_CASE("speculative judge: called on the first flag, its verdict used when the next check flags too",
          "[run_episode][speculative]") {
  duration verdict_at[2];
  for (bool speculative : {false, true}) {
    Rig rig;
    speculating(rig, {2, 3}, speculative);
    rig.judge.latency = [](int) { return milliseconds(2000); };
    rig.judge.decide_fn = spotter::test::lift_then_held;
    const auto result = rig.run();
    REQUIRE(result.interventions == 1);
    const TraceEvent* verdict = first_of(rig, EventKind::verdict, "intervene");
    REQUIRE(verdict != nullptr);
    verdict_at[speculative] = verdict->start;
    const TraceEvent* call = first_of(rig, EventKind::judge_call);
    REQUIRE(call != nullptr);
    if (!speculative) {
      CHECK(call->start == milliseconds(2900));  // after chunk 3's screening: the second flag
      CHECK(!call->speculative);
      CHECK(result.summary.speculative_calls == 0);
      continue;
    }
    // Chunk 2 ends at 1.6 s, its screening at 2.1 s: the call starts then, beside chunk 3's screening (2.4-2.9 s).
    CHECK(call->speculative);
    CHECK(call->start == milliseconds(2100));
    CHECK(call->end == milliseconds(4100));
    CHECK(call->chunk_first == 2);
    CHECK(call->chunk_last == 2);  // what it saw: the first flagged window
    CHECK(first_of(rig, EventKind::speculation)->detail == "used: the next check flagged too");
    CHECK(result.summary.speculative_calls == 1);
    CHECK(result.summary.speculative_used == 1);
    CHECK(result.summary.speculative_wasted_s == 0.0);
    CHECK(rig.judge.inputs[0].window.last_index() == 2);
    CHECK(rig.trace.count(EventKind::judge_call) == 2);  // and the verification after the repair
  }
  CHECK(verdict_at[1] == milliseconds(4100));
  CHECK(verdict_at[0] == milliseconds(4900));  // 0.8 s later on the paper's schedule
}

TEST_CASE("speculative judge: the next check clears, the call is cancelled and nothing is asked after it",
          "[run_episode][speculative]") {
  Rig rig;
  speculating(rig, {2});
  rig.judge.latency = [](int) { return milliseconds(3000); };
  const auto result = rig.run();
  REQUIRE(result.end_reason == EndReason::budget_spent);
  CHECK(result.interventions == 0);
  REQUIRE(rig.trace.count(EventKind::judge_call) == 1);
  const TraceEvent* call = first_of(rig, EventKind::judge_call);
  CHECK(call->speculative);
  CHECK(call->cancelled);
  CHECK(call->start == milliseconds(2100));
  CHECK(call->end == milliseconds(2900));  // cut when chunk 3's screening cleared
  CHECK(call->detail == "cancelled: the next check did not call the judge");
  CHECK(first_of(rig, EventKind::speculation)->detail == "cancelled: the next check did not call the judge");
  CHECK(rig.judge.calls() == 1);
  CHECK(rig.trace.count(EventKind::judge_failure) == 0);
  CHECK(result.summary.speculative_calls == 1);
  CHECK(result.summary.speculative_used == 0);
  CHECK(result.summary.speculative_wasted_s == Approx(0.8));
  for (const auto& e : rig.trace.events()) CHECK(!e.open);
}

TEST_CASE("speculative judge: cancelled in its retry backoff, no further attempt starts",
          "[run_episode][speculative]") {
  Rig rig;
  speculating(rig, {2});
  rig.judge.latency = [](int) { return milliseconds(100); };
  rig.judge.fail_call = [](int) { return true; };
  rig.config.judge_retry.initial_backoff = milliseconds(500);
  const auto result = rig.run();
  // 2.1-2.2 fails, backoff 0.5 s, 2.7-2.8 fails, backoff 1 s from 2.8 s: cut at 2.9 s when chunk 3 clears.
  REQUIRE(rig.trace.count(EventKind::judge_call) == 2);
  CHECK(rig.judge.calls() == 2);
  CHECK(rig.trace.count(EventKind::judge_failure) == 0);
  CHECK(first_of(rig, EventKind::speculation)->detail == "cancelled: the next check did not call the judge");
  CHECK(result.summary.speculative_calls == 1);
}

TEST_CASE("speculative judge: the episode's end cancels it and waits for it", "[run_episode][speculative]") {
  Rig rig;
  speculating(rig, {3});  // its call starts at 2.9 s
  rig.judge.latency = [](int) { return milliseconds(20000); };
  rig.done = [&] { return rig.env.execute_calls() >= 4; };
  const auto result = rig.run();
  REQUIRE(result.end_reason == EndReason::terminated);
  const TraceEvent* call = first_of(rig, EventKind::judge_call);
  REQUIRE(call != nullptr);
  CHECK(call->cancelled);
  const TraceEvent& end = rig.trace.events().back();
  CHECK(end.kind == EventKind::episode_end);
  CHECK(call->end <= end.end);
  CHECK(end.end == milliseconds(3200));  // the call was cut when the policy loop stopped
  const TraceEvent* fate = first_of(rig, EventKind::speculation);
  REQUIRE(fate != nullptr);
  CHECK(fate->detail == "cancelled: the episode ended");
}

TEST_CASE("screening while the judge deliberates: the gate stays open, the lane's flags go into the next call",
          "[run_episode][lane]") {
  struct Run {
    EpisodeResult result;
    std::vector<JudgeInput> inputs;
    double lead_pause_s = 0;
    int lane_windows = 0;
  };
  auto run = [](bool lane) {
    Rig rig;
    speculating(rig, {2, 3, 8, 9}, false);
    rig.config.lead_limit_chunks = 2;
    rig.config.schedule.screen_while_judging = lane;
    rig.judge.latency = [](int) { return milliseconds(4000); };
    Run out;
    out.result = rig.run();
    out.inputs = rig.judge.inputs;
    out.lead_pause_s = out.result.summary.lead_pause_s;
    for (const auto* e : rig.events(EventKind::window_checked))
      out.lane_windows += e->detail == "screened while the judge deliberated" ? 1 : 0;
    int last = 0;
    for (const auto* e : rig.events(EventKind::window_checked)) {  // in order, each chunk once
      CHECK(e->chunk_first == last + 1);
      last = e->chunk_last;
    }
    return out;
  };
  const Run paper = run(false), lane = run(true);
  // The paper's schedule: the call on chunks 2-3 (2.9-6.9 s) holds the policy at the gate from 3.2 s to 6.9 s.
  REQUIRE(!paper.inputs.empty());
  CHECK(paper.inputs[0].window.first_index() == 2);
  CHECK(paper.lead_pause_s >= 3.7);
  // The lane screens chunks 4-8 meanwhile: no pause; chunk 8's flag and chunk 9's make the next call.
  CHECK(lane.lane_windows == 5);
  CHECK(lane.lead_pause_s < paper.lead_pause_s - 3.0);
  REQUIRE(lane.inputs.size() >= 2);
  CHECK(lane.inputs[0].window.first_index() == 2);
  CHECK(lane.inputs[0].window.last_index() == 3);
  CHECK(lane.inputs[1].window.first_index() == 8);
  CHECK(lane.inputs[1].window.last_index() == 9);
  CHECK(lane.result.summary.wall_s < paper.result.summary.wall_s);
}

TEST_CASE("a lane check that would have called the judge makes the next check call it, on the lane's flags",
          "[run_episode][lane]") {
  Rig rig;
  speculating(rig, {2, 5}, false);
  rig.config.trigger = rules::TriggerMode::one_flag;
  rig.config.lead_limit_chunks = 2;
  rig.config.schedule.screen_while_judging = true;
  rig.judge.latency = [](int) { return milliseconds(4000); };
  rig.run();
  REQUIRE(rig.judge.inputs.size() >= 2);
  CHECK(rig.judge.inputs[0].window.first_index() == 2);
  CHECK(rig.judge.inputs[1].window.first_index() == 5);  // the lane's flag, though the check that called was clean
  CHECK(rig.judge.inputs[1].window.last_index() == 5);
  bool reason = false;
  for (const auto* e : rig.events(EventKind::judge_trigger))
    reason = reason || e->detail == "flags the screening lane raised while the judge deliberated";
  CHECK(reason);
}
