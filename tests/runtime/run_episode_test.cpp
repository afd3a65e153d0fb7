#include "spotter/runtime/run_episode.hpp"

#include <set>
#include <stdexcept>

#include "support.hpp"

using namespace spotter;
using spotter::test::intervene_with;
using spotter::test::Rig;
using std::chrono::milliseconds;

namespace {
// A risk script: the listed chunks look risky to the screener.
std::function<int(const Window&)> risky(std::set<int> chunks) {
  return [chunks](const Window& w) {
    for (const auto& c : w.chunks)
      if (chunks.count(c->index)) return 6;
    return 0;
  };
}
GripperEvent closed_on_nothing() {
  GripperEvent e;
  e.kind = GripperEventKind::closed;
  e.aperture_mm = 0.0;
  return e;
}
}  // namespace

TEST_CASE("the policy alone runs its chunks back to back in robot time", "[run_episode]") {
  Rig rig;
  rig.supervise = false;
  const auto result = rig.run();
  CHECK(result.end_reason == EndReason::budget_spent);
  CHECK(result.steps_used == 400);
  CHECK(result.summary.policy_chunks == 25);
  CHECK(result.summary.wall_s == 20.0);  // 400 steps at 20 Hz
  CHECK(rig.screener.calls() == 0);
}

TEST_CASE("a zero-latency supervisor costs exactly nothing in virtual time", "[run_episode]") {
  for (int lead_limit = 1; lead_limit <= 6; ++lead_limit) {
    Rig alone;
    alone.supervise = false;
    const auto a = alone.run();
    Rig supervised;
    supervised.config.lead_limit_chunks = lead_limit;
    const auto s = supervised.run();
    CHECK(s.summary.wall_s == a.summary.wall_s);
    CHECK(s.summary.sync_equivalent_s == a.summary.wall_s);
    CHECK(s.summary.lead_pause_s == 0.0);
  }
}

TEST_CASE("the step budget cuts the last chunk", "[run_episode]") {
  Rig rig;
  rig.config.step_budget = 100;  // 6 chunks of 16 and one of 4
  const auto result = rig.run();
  CHECK(result.steps_used == 100);
  CHECK(result.summary.policy_chunks == 7);
  CHECK(rig.env.steps() == 100);
}

TEST_CASE("the termination predicate ends the episode at a chunk boundary", "[run_episode]") {
  Rig rig;
  rig.done = [&] { return rig.env.execute_calls() >= 5; };
  const auto result = rig.run();
  CHECK(result.end_reason == EndReason::terminated);
  CHECK(result.steps_used == 80);
  CHECK(result.summary.wall_s == 4.0);
}

TEST_CASE("Figure 3(c): C2 and C3 flagged, the judge deliberates during C5, the repair interrupts at C6",
          "[run_episode][figure3]") {
  Rig rig;
  rig.config.screening_period_chunks = 1;  // each drawn check covers one chunk
  rig.config.step_budget = 8 * 16 + 10;    // eight chunks and one 10-step repair motion
  rig.screener.latency = [](int) { return milliseconds(750); };
  rig.screener.risk = risky({2, 3});
  rig.judge.latency = [](int) { return milliseconds(600); };
  rig.judge.decide_fn = spotter::test::lift_then_held;
  const auto result = rig.run();

  auto chunk_span = [&](int index) {
    for (const auto* e : rig.events(EventKind::execution))
      if (e->chunk_first == index) return std::pair{e->start, e->end};
    FAIL("no execution span for chunk " << index);
    return std::pair{duration{}, duration{}};
  };
  CHECK(chunk_span(1) == std::pair{duration(milliseconds(0)), duration(milliseconds(800))});
  CHECK(chunk_span(5) == std::pair{duration(milliseconds(3200)), duration(milliseconds(4000))});
  CHECK(chunk_span(6) == std::pair{duration(milliseconds(4500)), duration(milliseconds(5300))});  // after the repair
  CHECK(chunk_span(8).second == milliseconds(6900));

  const auto screens = rig.events(EventKind::screening);
  REQUIRE(screens.size() >= 4);
  CHECK(screens[0]->chunk_first == 1);
  CHECK(screens[0]->start == milliseconds(800));
  CHECK(screens[1]->chunk_first == 2);
  CHECK(screens[2]->chunk_first == 3);
  CHECK(screens[2]->end == milliseconds(3150));
  // C4 and C5 ran before the repair: taken in at the takeover, they are screened with the verification window C6.
  CHECK(screens[3]->chunk_first == 4);
  CHECK(screens[3]->chunk_last == 6);

  const auto judges = rig.events(EventKind::judge_call);
  REQUIRE(judges.size() == 2);
  CHECK(judges[0]->chunk_first == 2);  // the two flagged windows, combined
  CHECK(judges[0]->chunk_last == 3);
  CHECK(judges[0]->start == milliseconds(3150));
  CHECK(judges[0]->end == milliseconds(3750));  // while C5 executes
  CHECK(judges[1]->chunk_first == 6);           // the forced verification of the window after the repair
  CHECK(rig.judge.inputs[1].mode == JudgeMode::verification);
  CHECK(rig.judge.inputs[1].expectation == "the gripper is open wider than 20 mm");

  const auto pauses = rig.events(EventKind::repair_pause);
  REQUIRE(pauses.size() == 1);
  CHECK(pauses[0]->start == milliseconds(4000));
  CHECK(pauses[0]->end == milliseconds(4500));
  CHECK(rig.events(EventKind::lead_pause).empty());

  const auto verdicts = rig.events(EventKind::verdict);
  REQUIRE(!verdicts.empty());
  CHECK(verdicts[0]->steps == 16);  // C4 had run beyond the judged window when the verdict came
  CHECK(result.interventions == 1);
  CHECK(result.steps_used == 138);
  CHECK(result.summary.wall_s == 6.9);
  CHECK(result.summary.repairs == 1);
  // Supervision outside the repair: C1, C2, C3, C6 screened, two judge calls, C7's screening cut at the end.
  CHECK(result.summary.sync_equivalent_s > result.summary.wall_s);
}

TEST_CASE("a slow screener receives every chunk exactly once, in order", "[run_episode]") {
  Rig rig;
  rig.screener.latency = [](int) { return milliseconds(2900); };  // over 3.5 chunks per check
  const auto result = rig.run();
  std::vector<int> seen;
  for (const auto& w : rig.screener.windows)
    for (const auto& c : w.chunks) seen.push_back(c->index);
  REQUIRE(!seen.empty());
  for (std::size_t i = 0; i < seen.size(); ++i) CHECK(seen[i] == static_cast<int>(i) + 1);
  CHECK(rig.screener.windows.size() < seen.size());  // windows accumulated
  CHECK(result.summary.max_lead == 4);
  CHECK(result.summary.lead_pause_s > 0);
}

TEST_CASE("the lead limit holds exactly: a chunk never starts more than K ahead of the check", "[run_episode]") {
  for (int k = 1; k <= 6; ++k) {
    Rig rig;
    rig.config.lead_limit_chunks = k;
    rig.screener.latency = [](int) { return seconds(5); };
    const auto result = rig.run();
    CHECK(result.summary.max_lead == k);
  }
}

TEST_CASE("a screener failure is a flag (fail closed), and two in a row call the judge", "[run_episode][failure]") {
  Rig rig;
  rig.screener.fail_call = [](int call) { return call == 2 || call == 3; };
  const auto result = rig.run();
  CHECK(result.summary.screener_failures == 2);
  CHECK(result.summary.flags == 2);
  CHECK(result.summary.judge_calls == 1);
  CHECK(rig.judge.inputs.at(0).trigger == "two consecutive flagged checks");
}

TEST_CASE("an invalid risk score is a flag", "[run_episode][failure]") {
  Rig rig;
  rig.config.trigger = rules::TriggerMode::one_flag;
  rig.screener.risk = [](const Window& w) { return w.first_index() == 1 ? 11 : 0; };
  const auto result = rig.run();
  CHECK(result.summary.screener_failures == 1);
  CHECK(result.summary.judge_calls == 1);
}

TEST_CASE("a failing judge is retried with backoff, then recorded and treated as no intervention",
          "[run_episode][failure]") {
  Rig rig;
  rig.config.trigger = rules::TriggerMode::one_flag;
  rig.screener.risk = risky({3});
  rig.judge.fail_call = [](int) { return true; };
  rig.judge.decide_fn = [](const JudgeInput&) { return intervene_with(testing::lift_and_hand_back()); };
  const auto result = rig.run();
  CHECK(result.summary.judge_calls == 1);
  CHECK(result.summary.judge_attempts == 3);
  CHECK(result.summary.judge_failures == 1);
  CHECK(result.interventions == 0);
  const auto calls = rig.events(EventKind::judge_call);
  REQUIRE(calls.size() == 3);
  CHECK(calls[1]->start - calls[0]->end == milliseconds(500));   // backoff 0.5 s
  CHECK(calls[2]->start - calls[1]->end == milliseconds(1000));  // then 1 s
  CHECK(result.end_reason == EndReason::budget_spent);           // the episode goes on
}

TEST_CASE("a policy failure ends the episode with its reason", "[run_episode][failure]") {
  Rig rig;
  rig.policy.fail_infer = [](int call) { return call == 4; };
  const auto result = rig.run();
  CHECK(result.end_reason == EndReason::policy_failure);
  CHECK(result.end_detail.find("scripted policy failure") != std::string::npos);
  CHECK(result.steps_used == 48);
  CHECK(rig.trace.count(EventKind::policy_failure) == 1);
}

TEST_CASE("an environment failure ends the episode with its reason", "[run_episode][failure]") {
  Rig rig;
  rig.env.fail_execute = [](int call) { return call == 2; };
  const auto result = rig.run();
  CHECK(result.end_reason == EndReason::env_failure);
  CHECK(result.steps_used == 16);
  CHECK(rig.trace.count(EventKind::env_failure) == 1);
}

namespace {
struct ThrowingScreener {
  task<result<Screening>> screen(const Window&, const EpisodeView&) {
    throw std::runtime_error("boom");
    co_return Screening{};
  }
};
/// Throws when called, before any task exists: not a coroutine.
struct EagerlyThrowingPolicy {
  task<result<ActionChunk>> infer(const Observation&, std::string_view) { throw std::runtime_error("no model loaded"); }
};
}  // namespace

TEST_CASE("an adapter that throws is caught at the boundary and becomes a recorded failure", "[run_episode][failure]") {
  Rig rig;
  ThrowingScreener screener;
  auto outcome = run_to_completion(
      rig.clock, run_episode(
                     rig.clock, Robot{rig.env, rig.policy}, Supervision{screener, rig.judge, rig.repairer},
                     [] { return false; }, rig.config, rig.trace));
  REQUIRE(outcome);
  CHECK(outcome->summary.screener_failures == 12);
  bool named = false;
  for (const auto* e : rig.events(EventKind::screener_failure))
    named = named || e->detail.find("screener screen() threw: boom") != std::string::npos;
  CHECK(named);
}

TEST_CASE("an adapter that throws when called, not while it runs, is caught the same way", "[run_episode][failure]") {
  Rig rig;
  EagerlyThrowingPolicy policy;
  auto outcome =
      run_to_completion(rig.clock, run_episode(
                                       rig.clock, Robot{rig.env, policy}, [] { return false; }, rig.config, rig.trace));
  REQUIRE(outcome);
  CHECK(outcome->end_reason == EndReason::policy_failure);
  CHECK(outcome->end_detail == "infer() failed: adapter_threw: policy infer() threw: no model loaded");
  CHECK(rig.trace.count(EventKind::policy_failure) == 1);
}

TEST_CASE("a policy chunk with an invalid length ends the episode", "[run_episode][failure]") {
  Rig rig;
  testing::ScriptedPolicy bad(rig.clock, 32, 40);
  auto outcome = run_to_completion(
      rig.clock, run_episode(
                     rig.clock, Robot{rig.env, bad}, Supervision{rig.screener, rig.judge, rig.repairer},
                     [] { return false; }, rig.config, rig.trace));
  REQUIRE(outcome);
  CHECK(outcome->end_reason == EndReason::policy_failure);
  CHECK(outcome->end_detail.find("execute_steps = 40 for a horizon of 32") != std::string::npos);
}

TEST_CASE("an invalid config is refused before anything runs", "[run_episode]") {
  Rig rig;
  rig.config.lead_limit_chunks = 0;
  const auto result = rig.run();
  CHECK(result.end_reason == EndReason::invalid_config);
  CHECK(result.end_detail == "episode config: lead_limit_chunks must be in 1..1024 (got 0)");
  CHECK(rig.env.execute_calls() == 0);
}

TEST_CASE("empty-gripper evidence calls the judge at once, and the repair is verified", "[run_episode][repair]") {
  Rig rig;
  rig.env.gripper_events = [](int call) {
    return call == 3 ? std::vector<GripperEvent>{closed_on_nothing()} : std::vector<GripperEvent>{};
  };
  rig.judge.decide_fn = [](const JudgeInput& in) {
    if (in.mode == JudgeMode::verification) {
      Decision d;
      d.verdict = Verdict::intervene;  // must be ignored: a verification only observes
      d.expectation_check = ExpectationOutcome::held;
      return d;
    }
    return intervene_with(testing::lift_and_hand_back());
  };
  const auto result = rig.run();
  REQUIRE(rig.judge.inputs.size() == 2);
  CHECK(rig.judge.inputs[0].trigger == "new empty-gripper evidence");
  CHECK(rig.judge.inputs[0].window.first_index() == 3);
  CHECK(rig.judge.inputs[1].mode == JudgeMode::verification);  // forced though the screener saw nothing
  CHECK(result.interventions == 1);
  CHECK(rig.trace.count(EventKind::repair_suppressed) == 1);
  CHECK(rig.repairer.segments == 1);
  CHECK(result.steps_used == 400);  // the 10 repair steps counted against T
  CHECK(rig.env.steps() + 10 == 400);
}

TEST_CASE("the policy pauses only at the lead limit or for a confirmed error", "[run_episode][repair]") {
  Rig rig;
  rig.screener.latency = [](int) { return milliseconds(1700); };
  rig.screener.risk = risky({4, 5, 6, 7});
  rig.judge.latency = [](int) { return milliseconds(2500); };
  rig.judge.decide_fn = [](const JudgeInput& in) {
    Decision d;
    if (in.mode == JudgeMode::verification) {
      d.expectation_check = ExpectationOutcome::held;
      return d;
    }
    return intervene_with(testing::lift_and_hand_back());
  };
  const auto result = rig.run();
  // The policy loop's own spans tile its timeline without gaps: it is busy, at the lead limit, or parked.
  duration cursor{};
  for (const auto& e : rig.trace.events()) {
    const bool policy_loop = e.kind == EventKind::inference || e.kind == EventKind::execution ||
                             e.kind == EventKind::lead_pause || e.kind == EventKind::repair_pause;
    if (!policy_loop || e.in_repair) continue;
    CHECK(e.start == cursor);
    cursor = e.end;
  }
  CHECK(rig.trace.count(EventKind::repair_pause) == static_cast<std::size_t>(result.interventions));
  CHECK(result.interventions >= 1);
  for (const auto* e : rig.events(EventKind::lead_pause)) CHECK(e->start < e->end);
}

TEST_CASE("a success reached during a repair ends the episode and is not undone", "[run_episode][repair]") {
  Rig rig;
  rig.config.trigger = rules::TriggerMode::one_flag;
  rig.screener.risk = risky({2});
  rig.judge.decide_fn = [](const JudgeInput&) {
    Segment plan;
    for (int i = 0; i < 4; ++i) plan.steps.push_back(Step{Lift{0.01}});
    return intervene_with(plan);
  };
  // The zero-latency verdict on C1-C2 comes while C3 runs (the policy loop does not wait at the C2 boundary), so
  // the repair starts at the C3 boundary (2.4 s); the task is done 15 of its 40 steps later.
  rig.done = [&] { return rig.trace.count(EventKind::repair_segment) == 1 && rig.clock.now() >= milliseconds(3150); };
  const auto result = rig.run();
  CHECK(result.end_reason == EndReason::terminated);
  CHECK(result.interventions == 1);
  CHECK(rig.judge.reviews == 0);  // no review after the episode ended
  const auto segments = rig.events(EventKind::repair_segment);
  REQUIRE(segments.size() == 1);
  CHECK(segments[0]->detail == "episode_done");
  CHECK(segments[0]->start == milliseconds(2400));
  CHECK(segments[0]->steps == 15);
  CHECK(result.steps_used == 3 * 16 + 15);
  CHECK(result.summary.wall_s == 3.15);
}

TEST_CASE("segments are reviewed, capped at 3, and act chunks are screened before the review",
          "[run_episode][repair]") {
  Rig rig;
  rig.config.trigger = rules::TriggerMode::one_flag;
  rig.screener.risk = risky({2});
  rig.judge.decide_fn = [](const JudgeInput& in) {
    if (in.mode == JudgeMode::verification) {
      Decision d;
      d.expectation_check = ExpectationOutcome::failed;
      return d;
    }
    Segment plan;
    plan.steps.push_back(Step{Lift{0.02}});
    plan.steps.push_back(Step{Act{1}});
    return intervene_with(plan);
  };
  int reviews = 0;
  rig.judge.review_fn = [&](const ReviewInput& in) {
    ++reviews;
    CHECK(in.segment_index == reviews - 1);
    Review r;
    r.verdict = ReviewVerdict::continue_repair;
    r.next.steps.push_back(Step{Act{1}});
    if (in.segment_index == 0) {
      REQUIRE(in.act_screening.has_value());
      CHECK(in.report->act_chunks.size() == 1);
    }
    return r;
  };
  const auto result = rig.run();
  CHECK(reviews == 2);  // after segments 1 and 2; the third ends the repair (budget)
  CHECK(rig.repairer.segments == 3);
  CHECK(result.interventions >= 1);
  CHECK(result.summary.act_chunks >= 3);
  CHECK(result.steps_used == 400);
}

TEST_CASE("a plan over the primitive budget is refused, not executed", "[run_episode][repair]") {
  Rig rig;
  rig.config.trigger = rules::TriggerMode::one_flag;
  rig.screener.risk = risky({2});
  rig.judge.decide_fn = [](const JudgeInput&) {
    Segment plan;
    for (int i = 0; i < 9; ++i) plan.steps.push_back(Step{Lift{0.01}});
    return intervene_with(plan);
  };
  const auto result = rig.run();
  CHECK(result.interventions == 0);
  CHECK(rig.repairer.segments == 0);
  const auto rejected = rig.events(EventKind::plan_rejected);
  REQUIRE(rejected.size() == 1);
  CHECK(rejected[0]->detail == "the segment has 9 primitives but only 8 of 8 are left");
}

TEST_CASE("the intervention budget caps repairs per episode", "[run_episode][repair]") {
  Rig rig;
  rig.config = make_config({.task_id = "PickLime",
                            .instruction = "pick the lime",
                            .step_budget = 2000,
                            .context = ContextPreset::short_context});
  rig.screener.risk = [](const Window&) { return 9; };
  rig.judge.decide_fn = [](const JudgeInput& in) {
    Decision d = intervene_with(testing::lift_and_hand_back(0.01 * static_cast<double>(in.window.first_index())));
    if (in.mode == JudgeMode::verification) d.expectation_check = ExpectationOutcome::held;
    return d;
  };
  const auto result = rig.run();
  CHECK(result.interventions == 3);
  CHECK(rig.trace.count(EventKind::plan_rejected) > 0);
}

TEST_CASE("after a failed expectation a repair of the same kind is refused", "[run_episode][repair]") {
  Rig rig;
  rig.config.trigger = rules::TriggerMode::one_flag;
  rig.screener.risk = [](const Window&) { return 9; };
  int decisions = 0;
  rig.judge.decide_fn = [&](const JudgeInput& in) {
    if (in.mode == JudgeMode::verification) {
      Decision d;
      d.expectation_check = ExpectationOutcome::failed;
      return d;
    }
    ++decisions;
    if (decisions == 2) {
      CHECK(in.previous_outcome == ExpectationOutcome::failed);
      CHECK(!in.failed_repair_kind.empty());
    }
    return intervene_with(testing::lift_and_hand_back(0.01 * decisions));  // same kind, new offset
  };
  const auto result = rig.run();
  CHECK(result.interventions == 1);
  const auto rejected = rig.events(EventKind::plan_rejected);
  REQUIRE(!rejected.empty());
  CHECK(rejected[0]->detail.find("try a different kind of repair") != std::string::npos);
}

TEST_CASE("no-screener mode sends every window to the judge", "[run_episode]") {
  Rig rig;
  rig.config.trigger = rules::TriggerMode::every_window;
  const auto result = rig.run();
  CHECK(rig.screener.calls() == 0);
  CHECK(result.summary.judge_calls == 12);
}

TEST_CASE("a judge call in flight when the episode ends is cancelled, and no verdict moves the arm",
          "[run_episode][repair]") {
  Rig rig;
  rig.config.trigger = rules::TriggerMode::one_flag;
  rig.config.step_budget = 96;  // ends at 4.8 s, while the judge deliberates on C3-C4 (3.2 s to 33.2 s)
  rig.screener.risk = risky({3});
  rig.judge.latency = [](int) { return seconds(30); };
  rig.judge.decide_fn = [](const JudgeInput&) { return intervene_with(testing::lift_and_hand_back()); };
  const auto result = rig.run();
  CHECK(result.end_reason == EndReason::budget_spent);
  CHECK(result.interventions == 0);
  CHECK(rig.repairer.segments == 0);
  CHECK(rig.trace.count(EventKind::verdict) == 0);
  const auto calls = rig.events(EventKind::judge_call);
  REQUIRE(calls.size() == 1);
  CHECK(calls[0]->cancelled);
  CHECK(calls[0]->end == milliseconds(4800));  // its cost so far: 1.6 s, not 30
  CHECK(calls[0]->detail == "cancelled: the episode ended");
  CHECK(result.summary.cancelled_calls == 1);
  CHECK(result.summary.wall_s == 4.8);
  CHECK(rig.clock.now() == milliseconds(4800));  // nothing waited for the 30 s reply
  CHECK(rig.trace.events().back().kind == EventKind::episode_end);
  CHECK(rig.env.hold_calls() == 0);  // not cancelled: no hold
}

TEST_CASE("a verdict that arrives as the episode ends does not move the arm", "[run_episode][repair]") {
  Rig rig;
  rig.config.trigger = rules::TriggerMode::one_flag;
  rig.config.step_budget = 96;  // ends at 4.8 s; the verdict on C3-C4 comes at 4.8 s too, after the last chunk
  rig.screener.risk = risky({3});
  rig.judge.latency = [](int) { return milliseconds(1600); };
  rig.judge.decide_fn = [](const JudgeInput&) { return intervene_with(testing::lift_and_hand_back()); };
  const auto result = rig.run();
  CHECK(result.interventions == 0);
  CHECK(rig.repairer.segments == 0);
  CHECK(rig.trace.count(EventKind::verdict) == 1);           // it came (its wake-up was due first) ...
  CHECK(rig.trace.count(EventKind::repair_abandoned) == 1);  // ... and the episode ended at the next boundary
  CHECK(rig.trace.count(EventKind::repair_pause) == 0);
  CHECK(result.summary.wall_s == 4.8);
}

TEST_CASE("tokens of every call are in the trace and its summary", "[run_episode]") {
  Rig rig;
  rig.config.trigger = rules::TriggerMode::every_window;
  const auto result = rig.run();
  CHECK(result.summary.tokens.input_tokens == 12 * 1000);
  CHECK(result.summary.tokens.output_tokens == 12 * 100);
}

TEST_CASE("the primitive budget counts the primitives that ran, not the steps after a stop", "[run_episode][repair]") {
  Rig rig;
  rig.config.trigger = rules::TriggerMode::one_flag;
  rig.screener.risk = risky({2});
  rig.judge.decide_fn = [](const JudgeInput& in) {
    Decision d;
    if (in.mode == JudgeMode::verification) {
      d.expectation_check = ExpectationOutcome::held;
      return d;
    }
    Segment plan;
    for (int i = 0; i < 7; ++i) plan.steps.push_back(Step{Lift{0.01}});
    plan.steps[1].checkpoint = true;  // the segment stops after 2 of its 7 steps
    return intervene_with(plan);
  };
  std::vector<int> left;
  rig.judge.review_fn = [&](const ReviewInput& in) {
    left.push_back(in.primitives_left);
    Review r;
    if (in.segment_index == 0) {
      r.verdict = ReviewVerdict::continue_repair;
      r.next.steps.assign(6, Step{Lift{0.01}});  // 2 + 6 = 8: within the budget
    }
    return r;
  };
  const auto result = rig.run();
  CHECK(left == std::vector<int>{6, 0});
  CHECK(rig.repairer.segments == 2);
  CHECK(rig.trace.count(EventKind::plan_rejected) == 0);
  CHECK(result.interventions == 1);
}

TEST_CASE("after a failed 3-segment repair the identical plan is refused and a different kind runs",
          "[run_episode][repair][kind]") {
  // The kind is the first segment's on both sides (core/plan.hpp): before, the failed side took every executed
  // segment and the rule never fired after a multi-segment repair.
  Rig rig;
  rig.config.trigger = rules::TriggerMode::one_flag;
  rig.config.step_budget = 1200;
  rig.screener.risk = [](const Window&) { return 9; };
  Segment approach;  // the plan of every decision but the third: lift, stop for a look
  approach.steps.push_back(Step{Lift{0.02}});
  approach.steps.back().checkpoint = true;
  Segment other;  // a different kind: retreat to the takeover pose and hand back
  other.steps.push_back(Step{Retreat{RetreatTarget::takeover_pose}});
  other.steps.push_back(Step{HandBack{}});
  int decisions = 0;
  rig.judge.decide_fn = [&](const JudgeInput& in) {
    if (in.mode == JudgeMode::verification) {
      Decision d;
      d.expectation_check = ExpectationOutcome::failed;
      return d;
    }
    ++decisions;
    return intervene_with(decisions == 3 ? other : approach);
  };
  rig.judge.review_fn = [](const ReviewInput& in) {
    Review r;
    if (in.segment_index < 2) {  // two more segments: three in all
      r.verdict = ReviewVerdict::continue_repair;
      r.next.steps.push_back(Step{MoveBy{Eigen::Vector3d(0.01, 0, 0)}});
      r.next.steps.back().checkpoint = true;
    }
    return r;
  };
  const auto result = rig.run();
  const auto segments = rig.events(EventKind::repair_segment);
  REQUIRE(segments.size() >= 4);
  CHECK(rig.judge.inputs.at(2).failed_repair_kind == repair_kind(approach));
  const auto rejected = rig.events(EventKind::plan_rejected);
  REQUIRE(!rejected.empty());
  CHECK(rejected[0]->detail ==
        "the previous repair of this kind (lift) did not meet its expectation; try a different kind of repair, not "
        "a new offset");
  // The refused plan moved nothing: the first repair's three segments, then the different kind's one.
  CHECK(segments[0]->start < rejected[0]->start);
  CHECK(segments[2]->end <= rejected[0]->start);
  CHECK(segments[3]->start > rejected[0]->start);
  CHECK(rig.repairer.segments == static_cast<int>(segments.size()));
  CHECK(result.interventions >= 2);
}

TEST_CASE("chunks the episode ended before checking are listed in the result", "[run_episode]") {
  Rig rig;
  rig.screener.latency = [](int) { return seconds(4); };  // slower than the episode's last chunks
  const auto result = rig.run();
  REQUIRE(!result.unchecked_chunks.empty());
  CHECK(result.unchecked_chunks.back() == 25);  // the last of the 25 chunks
  CHECK(result.summary.cancelled_calls == 1);   // the screening in flight at the end: its chunks are unchecked
  for (const auto& w : rig.screener.windows)    // (the windows whose call returned)
    for (const auto& c : w.chunks)
      CHECK(std::find(result.unchecked_chunks.begin(), result.unchecked_chunks.end(), c->index) ==
            result.unchecked_chunks.end());
}
