// The decision rules, one by one, including the cases the reference code gets wrong (METHOD.md, last section).
#include <catch2/catch.hpp>
#include <memory>

#include "spotter/rules/judge_trigger.hpp"
#include "spotter/rules/repair_rules.hpp"
#include "spotter/rules/screening_rules.hpp"
#include "spotter/runtime/episode_config.hpp"

using namespace spotter;
using namespace spotter::rules;

namespace {
ChunkPtr chunk_with(std::vector<GripperEvent> events, int index = 1) {
  auto c = std::make_shared<ChunkRecord>();
  c->index = index;
  c->gripper_events = std::move(events);
  return c;
}
GripperEvent closed_at(double mm) { return GripperEvent{10, GripperEventKind::closed, mm, 0}; }
result<Screening> risk(int r) { return Screening{r, "why", {}}; }
}  // namespace

TEST_CASE("flag: risk at or above tau", "[rules][flag]") {
  const ScreeningRules rules;
  CHECK_FALSE(flag_check(risk(2), {}, nullptr, rules, "PickLime").flagged);
  const Flag f = flag_check(risk(3), {}, nullptr, rules, "PickLime");
  CHECK(f.flagged);
  CHECK(f.risk_at_threshold);
  CHECK(f.reason == "risk 3 >= 3");
}

TEST_CASE("flag: a failed call or an invalid score fails closed", "[rules][flag]") {
  const ScreeningRules rules;
  const result<Screening> failed = fail(errc::timeout, "screener did not answer in 10 s");
  const Flag f = flag_check(failed, {}, nullptr, rules, "PickLime");
  CHECK(f.flagged);
  CHECK(f.screening_failed);
  CHECK(f.reason == "screening failed (timeout: screener did not answer in 10 s)");
  for (int bad : {-1, 11, 1000}) {
    const Flag g = flag_check(risk(bad), {}, nullptr, rules, "PickLime");
    CHECK(g.flagged);
    CHECK(g.screening_failed);
  }
}

TEST_CASE("flag: empty-gripper evidence from structured events in the NEW chunks", "[rules][flag]") {
  const ScreeningRules rules;
  // Reference defect 1: it parsed the wrong column and scanned history rows; here only new chunks count.
  const std::vector<ChunkPtr> fresh{chunk_with({closed_at(0.0)})};  // a fully closed 0 mm grasp counts
  CHECK(flag_check(risk(0), fresh, nullptr, rules, "PickLime").empty_grasp);
  CHECK(flag_check(risk(0), fresh, nullptr, rules, "PickLime").reason == "empty-gripper evidence");
  const std::vector<ChunkPtr> holding{chunk_with({closed_at(35.0)})};
  CHECK_FALSE(flag_check(risk(0), holding, nullptr, rules, "PickLime").flagged);
  const std::vector<ChunkPtr> opened{chunk_with({GripperEvent{3, GripperEventKind::opened, 5.0, 0}})};
  CHECK_FALSE(flag_check(risk(0), opened, nullptr, rules, "PickLime").flagged);
  CHECK_FALSE(flag_check(risk(0), {}, nullptr, rules, "PickLime").flagged);
  CHECK(flag_check(risk(5), fresh, nullptr, rules, "PickLime").reason == "risk 5 >= 3; empty-gripper evidence");
}

TEST_CASE("flag: the empty-grasp threshold is keyed on the task id (mug tasks 4 mm)", "[rules][flag]") {
  const ScreeningRules rules;
  CHECK(empty_grasp_threshold_mm(rules, "PickLime") == 12.0);
  CHECK(empty_grasp_threshold_mm(rules, "PnPMugToPlate") == 4.0);
  CHECK(empty_grasp_threshold_mm(rules, "pick_MUG") == 4.0);
  const std::vector<ChunkPtr> handle_grasp{chunk_with({closed_at(8.0)})};
  CHECK(flag_check(risk(0), handle_grasp, nullptr, rules, "PickLime").empty_grasp);
  CHECK_FALSE(flag_check(risk(0), handle_grasp, nullptr, rules, "PnPMugToPlate").empty_grasp);
  const std::vector<ChunkPtr> empty{chunk_with({closed_at(2.0)})};
  CHECK(flag_check(risk(0), empty, nullptr, rules, "PnPMugToPlate").empty_grasp);
}

TEST_CASE("trigger: two consecutive flagged checks call the judge, and the call consumes them", "[rules][trigger]") {
  const auto mode = TriggerMode::two_consecutive_flags;
  const CheckRecord flagged{true, false, false, false};
  const CheckRecord clear{};
  CHECK_FALSE(judge_trigger({}, flagged, mode, false).call_judge);
  std::vector<CheckRecord> history{flagged};
  CHECK(judge_trigger(history, flagged, mode, false).call_judge);
  CHECK(judge_trigger(history, flagged, mode, false).reason == "two consecutive flagged checks");
  history = {flagged, clear};
  CHECK_FALSE(judge_trigger(history, flagged, mode, false).call_judge);
  history = {CheckRecord{true, false, true, false}};  // flagged, but its flag already led to a judge call
  CHECK_FALSE(judge_trigger(history, flagged, mode, false).call_judge);
}

TEST_CASE("trigger: new empty-gripper evidence calls at once unless the judge intervened in the previous two checks",
          "[rules][trigger]") {
  const auto mode = TriggerMode::two_consecutive_flags;
  const CheckRecord empty{true, true, false, false};
  CHECK(judge_trigger({}, empty, mode, false).call_judge);
  CHECK(judge_trigger({}, empty, mode, false).reason == "new empty-gripper evidence");
  const CheckRecord intervened{true, false, true, true};
  const CheckRecord clear{};
  std::vector<CheckRecord> history{intervened};
  CHECK_FALSE(judge_trigger(history, empty, mode, false).call_judge);
  history = {intervened, clear};
  CHECK_FALSE(judge_trigger(history, empty, mode, false).call_judge);
  history = {intervened, clear, clear};
  CHECK(judge_trigger(history, empty, mode, false).call_judge);
}

TEST_CASE("trigger: short context needs one flag, no-screener mode judges every window", "[rules][trigger]") {
  const CheckRecord flagged{true, false, false, false};
  CHECK(judge_trigger({}, flagged, TriggerMode::one_flag, false).call_judge);
  CHECK_FALSE(judge_trigger({}, CheckRecord{}, TriggerMode::one_flag, false).call_judge);
  CHECK(judge_trigger({}, CheckRecord{}, TriggerMode::every_window, false).call_judge);
}

TEST_CASE("trigger: the window after a repair is always judged, for verification", "[rules][trigger]") {
  // Reference defect 3: verification happened whenever the judge was next called.
  for (auto mode : {TriggerMode::two_consecutive_flags, TriggerMode::one_flag, TriggerMode::every_window}) {
    const Trigger t = judge_trigger({}, CheckRecord{}, mode, true);
    CHECK(t.call_judge);
    CHECK(t.verification);
  }
}

TEST_CASE("budgets: segments and primitives per intervention, interventions per episode", "[rules][budget]") {
  const RepairBudgets budgets;  // 8 interventions, 3 segments, 8 primitives
  Segment three;
  three.steps.assign(3, Step{Lift{0.01}});
  CHECK(check_segment(three, 0, 0, budgets));
  CHECK(check_segment(three, 2, 5, budgets));
  auto over = check_segment(three, 2, 6, budgets);
  REQUIRE(!over);
  CHECK(over.error().message == "the segment has 3 primitives but only 2 of 8 are left");
  auto spent = check_segment(three, 3, 0, budgets);
  REQUIRE(!spent);
  CHECK(spent.error().message == "segment budget spent: 3 of 3 segments used");
  CHECK_FALSE(check_segment(Segment{}, 0, 0, budgets));
  CHECK(may_intervene(7, budgets));
  CHECK_FALSE(may_intervene(8, budgets));
}

TEST_CASE("verification: after a failed expectation only a different KIND of repair is allowed", "[rules][verify]") {
  Segment lift_a;
  lift_a.steps = {Step{Lift{0.05}}, Step{HandBack{}}};
  Segment lift_b;
  lift_b.steps = {Step{Lift{0.09}}, Step{HandBack{}}};  // a new offset, same kind
  Segment other;
  other.steps = {Step{Retreat{RetreatTarget::pregrasp_anchor}}, Step{HandBack{}}};
  const RepairKind failed = repair_kind(lift_a);
  CHECK_FALSE(check_repair_kind(repair_kind(lift_b), failed));
  CHECK(check_repair_kind(repair_kind(other), failed));
  CHECK(check_repair_kind(repair_kind(lift_b), {}));  // nothing failed: anything goes
  // Aiming at the same pixel from the other camera is a new offset of the same move, not a new kind.
  Segment left_cam, right_cam;
  left_cam.steps = {Step{MoveTo{PixelTarget{"left", 10, 10, 0.0}}}};
  right_cam.steps = {Step{MoveTo{PixelTarget{"right", 40, 80, 0.02}}}};
  CHECK_FALSE(check_repair_kind(repair_kind(right_cam), repair_kind(left_cam)));
  // Runs of one operation are one move: three hops or two are the same kind.
  Segment two_hops, three_hops;
  two_hops.steps = {Step{MoveBy{{0.04, 0, 0}}}, Step{MoveBy{{0.04, 0, 0}}}};
  three_hops.steps = {Step{MoveBy{{0.03, 0, 0}}}, Step{MoveBy{{0.03, 0, 0}}}, Step{MoveBy{{0.03, 0, 0}}}};
  CHECK(repair_kind(two_hops) == repair_kind(three_hops));
  // What the motion does is part of the kind: open or close, the retreat target, the rotation's sense.
  Segment open, close, plus, minus;
  open.steps = {Step{SetGripper{GripperCommand::open}}};
  close.steps = {Step{SetGripper{GripperCommand::close}}};
  plus.steps = {Step{RotateWrist{0.3}}};
  minus.steps = {Step{RotateWrist{-0.3}}};
  CHECK_FALSE(repair_kind(open) == repair_kind(close));
  CHECK_FALSE(repair_kind(plus) == repair_kind(minus));
  CHECK(repair_kind(other).text() == "retreat:pregrasp_anchor, hand_back");
  const auto refused = check_repair_kind(repair_kind(lift_b), failed);
  REQUIRE_FALSE(refused);
  CHECK(refused.error().message ==
        "the previous repair of this kind (lift, hand_back) did not meet its expectation; try a different kind of "
        "repair, not a new offset");
}

TEST_CASE("presets: the paper's configurations, and the chunk length is the policy's", "[rules][config]") {
  // Reference defect 9: prompts hard-coded 16 steps even for pi0.5.
  const auto pi = make_config({.task_id = "t", .instruction = "i", .step_budget = 900, .policy = pi05_policy});
  CHECK(pi.chunk_steps == 25);
  CHECK(pi.lead_limit_chunks == 2);
  CHECK(pi.screening_period_chunks == 1);
  CHECK(pi.context.telemetry_rows == 10);
  const auto cosmos =
      make_config({.task_id = "t", .instruction = "i", .step_budget = 900, .context = ContextPreset::one_shot});
  CHECK(cosmos.chunk_steps == 16);
  CHECK(cosmos.lead_limit_chunks == 4);
  CHECK(cosmos.screening_period_chunks == 2);
  CHECK(cosmos.context.telemetry_rows == 40);
  CHECK(cosmos.context.one_shot_example);
  CHECK(cosmos.repair.max_interventions == 8);
  const auto short_context =
      make_config({.task_id = "t", .instruction = "i", .step_budget = 900, .context = ContextPreset::short_context});
  CHECK(short_context.trigger == TriggerMode::one_flag);
  CHECK(short_context.repair.max_interventions == 3);
  CHECK(short_context.context.restart_tokens == 22'000);
  CHECK(validate(pi));
}

TEST_CASE("config validation names the field", "[rules][config]") {
  auto c = make_config({.task_id = "t", .instruction = "i", .step_budget = 900});
  c.screening.risk_threshold = 12;
  auto v = validate(c);
  REQUIRE(!v);
  CHECK(v.error().message == "episode config: screening.risk_threshold must be in 0..10 (got 12)");
  c = make_config({.task_id = "t", .instruction = "i", .step_budget = 0});
  CHECK(validate(c).error().message == "episode config: step_budget must be > 0 (got 0)");
}

TEST_CASE("retry backoff doubles up to its cap", "[rules][config]") {
  RetryPolicy p;
  CHECK(p.backoff(1) == std::chrono::milliseconds(500));
  CHECK(p.backoff(2) == std::chrono::milliseconds(1000));
  CHECK(p.backoff(5) == std::chrono::milliseconds(8000));
  CHECK(p.backoff(50) == std::chrono::milliseconds(8000));
}
