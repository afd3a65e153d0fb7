// The primitive executor against a kinematic test double: every stop condition, in its order; the caps and
// the workspace box; exact step accounting; the end of the episode reached during a repair.
#include "spotter/primitives/executor.hpp"

#include <asio/io_context.hpp>
#include <catch2/catch.hpp>

#include "spotter/runtime/clock.hpp"
#include "spotter/runtime/run.hpp"
#include "spotter/testing/kinematic_arm.hpp"

using namespace spotter;
using testing::KinematicArm;

namespace {

/// RepairContext test double: a step budget, a scripted end of the episode, a history, act chunks on the arm.
class RecordingRepairContext final : public RepairContext {
 public:
  explicit RecordingRepairContext(KinematicArm& arm) : arm_(arm) {}
  std::int64_t budget = 1000;
  std::int64_t counted = 0;
  std::function<bool(std::int64_t counted)> ends = [](std::int64_t) { return false; };
  std::vector<ChunkPtr> chunks;
  std::vector<Eigen::Isometry3d> takeover;
  int intervention = 1;
  int acts = 0;

  std::int64_t remaining_steps() const override { return budget - counted; }
  void count_steps(std::int64_t steps) override { counted += steps; }
  bool episode_should_end() override { return ends(counted) || counted >= budget; }
  task<result<ChunkPtr>> act_chunk() override {
    ++acts;
    ActionChunk chunk{Eigen::MatrixXd::Zero(32, 7), 16};
    auto record = co_await arm_.execute(chunk);
    record->index = 100 + acts;
    counted += 16;
    co_return std::make_shared<const ChunkRecord>(*record);
  }
  int intervention_index() const override { return intervention; }
  std::span<const Eigen::Isometry3d> takeover_pose() const override { return takeover; }
  std::span<const ChunkPtr> history() const override { return chunks; }

 private:
  KinematicArm& arm_;
};

Eigen::Isometry3d at(double x, double y, double z) {
  Eigen::Isometry3d p = Eigen::Isometry3d::Identity();
  p.translation() = Eigen::Vector3d(x, y, z);
  return p;
}

struct Bench {
  asio::io_context context;
  VirtualClock clock{context};
  KinematicArm arm;
  RecordingRepairContext repair{arm};
  ExecutorLimits limits;
  std::optional<PrimitiveExecutor<KinematicArm>> executor;  // one for all segments, as in an episode

  SegmentReport run(std::vector<Step> steps) {
    if (!executor) executor.emplace(arm, limits);
    Segment segment{std::move(steps)};
    auto outcome = run_to_completion(clock, executor->execute(segment, repair));
    REQUIRE(outcome.has_value());
    REQUIRE(outcome->has_value());
    return std::move(**outcome);
  }
};

}  // namespace

TEST_CASE("executor: a lift servos to its target and every control step is counted", "[executor]") {
  Bench b;
  const auto report = b.run({Step{Lift{0.05}}});
  CHECK(report.stop == StopReason::plan_complete);
  CHECK(report.primitives_executed == 1);
  CHECK(report.control_steps == 4);  // 1 cm per step until within the 1.2 cm tolerance
  CHECK(b.repair.counted == 4);
  CHECK(b.arm.servo_steps() == 4);
  CHECK(std::abs(b.arm.pose(0).translation().z() - 0.34) < 1e-9);
  REQUIRE(report.log.size() == 1);
  CHECK(report.log[0].rfind("1 lift arm 0: (0.400, 0.000, 0.300) -> (0.400, 0.000, 0.340) m", 0) == 0);
}

TEST_CASE("executor: translations over 5 cm are clipped, unless near a recorded waypoint", "[executor]") {
  Bench far;
  const auto clipped = far.run({Step{MoveBy{Eigen::Vector3d(0.2, 0, 0)}}, Step{Lift{0.02}}});
  CHECK(clipped.stop == StopReason::target_clipped);
  CHECK(clipped.primitives_executed == 1);  // the segment stopped after the clipped step
  CHECK((clipped.steps[0].target_m - Eigen::Vector3d(0.45, 0, 0.3)).norm() < 1e-12);
  CHECK(clipped.steps[0].flags == std::vector<std::string>{"clipped"});

  Bench near;
  auto chunk = std::make_shared<ChunkRecord>();
  chunk->index = 1;
  chunk->start_pose = {at(0.62, 0.0, 0.3)};  // a recorded waypoint 2 cm from the target
  chunk->end_pose = {at(0.4, 0.0, 0.3)};
  near.repair.chunks.push_back(chunk);
  const auto relaxed = near.run({Step{MoveTo{Eigen::Vector3d(0.6, 0.0, 0.3)}}});
  CHECK(relaxed.stop == StopReason::plan_complete);
  CHECK((near.arm.pose(0).translation() - Eigen::Vector3d(0.6, 0, 0.3)).norm() <= near.limits.servo_tolerance_m);
}

TEST_CASE("executor: targets outside the workspace are refused before any motion", "[executor]") {
  Bench b;
  b.limits.workspace = Eigen::AlignedBox3d(Eigen::Vector3d(0, -0.5, 0.05), Eigen::Vector3d(0.8, 0.5, 1.0));
  const auto report = b.run({Step{MoveBy{Eigen::Vector3d(0, 0, -0.28)}}});
  CHECK(report.stop == StopReason::refused);
  CHECK(report.stop_detail == "step 1 (move_by): target (0.400, 0.000, 0.020) m is outside the workspace");
  CHECK(b.arm.servo_steps() == 0);
  CHECK(b.repair.counted == 0);
}

TEST_CASE("executor: an arm that does not move is reported as servo missed", "[executor]") {
  Bench b;
  b.arm.dynamics = [](int, const Eigen::Vector3d& from, const Eigen::Vector3d&) { return from; };
  const auto report = b.run({Step{Lift{0.05}}});
  CHECK(report.stop == StopReason::servo_missed);
  CHECK(report.control_steps == 5 + 10);  // distance / step + slack
}

TEST_CASE("executor: moving far more than asked is an overshoot", "[executor]") {
  Bench b;
  b.arm.dynamics = [](int, const Eigen::Vector3d& from, const Eigen::Vector3d& delta) {
    return Eigen::Vector3d(from + 12.0 * delta);
  };
  const auto report = b.run({Step{Lift{0.05}}, Step{Lift{0.05}}});
  CHECK(report.stop == StopReason::overshoot);
  CHECK(report.primitives_executed == 1);
  CHECK(report.steps[0].moved_m > 0.15);
}

TEST_CASE("executor: contact force above 40 N stops the segment", "[executor]") {
  Bench b;
  b.arm.contact_force = [](int, const Eigen::Vector3d& p) { return p.z() < 0.27 ? 55.0 : 0.0; };
  const auto report = b.run({Step{MoveBy{Eigen::Vector3d(0, 0, -0.05)}}, Step{Lift{0.1}}});
  CHECK(report.stop == StopReason::contact_force);
  CHECK(report.steps[0].max_force_n == 55.0);
  CHECK(b.arm.pose(0).translation().z() > 0.255);  // stopped at the first step in contact
}

TEST_CASE("executor: closing on nothing stops the segment, closing on an object does not", "[executor]") {
  Bench empty;
  empty.arm.closed_aperture_mm = 0.0;
  const auto missed = empty.run({Step{SetGripper{GripperCommand::close}}, Step{Lift{0.05}}});
  CHECK(missed.stop == StopReason::closed_on_nothing);
  CHECK(missed.control_steps == 10);  // a gripper action takes 10 control steps
  Bench holding;
  holding.arm.closed_aperture_mm = 35.0;
  const auto held = holding.run({Step{SetGripper{GripperCommand::close}}, Step{Lift{0.05}}});
  CHECK(held.stop == StopReason::plan_complete);
  CHECK(held.steps[0].aperture_mm == 35.0);
}

TEST_CASE("executor: stop conditions are reported in their order", "[executor]") {
  // Clipped and servo missed at once: clipped comes first.
  Bench b;
  b.arm.dynamics = [](int, const Eigen::Vector3d& from, const Eigen::Vector3d&) { return from; };
  const auto report = b.run({Step{MoveBy{Eigen::Vector3d(0.3, 0, 0)}}});
  CHECK(report.stop == StopReason::target_clipped);
  CHECK(report.steps[0].flags == std::vector<std::string>{"clipped", "servo_missed"});
  // Closed on nothing while pushing hard: closed on nothing comes first.
  Bench c;
  c.arm.contact_force = [](int, const Eigen::Vector3d&) { return 80.0; };
  const auto both = c.run({Step{SetGripper{GripperCommand::close}}});
  CHECK(both.stop == StopReason::closed_on_nothing);
  CHECK(both.steps[0].flags == std::vector<std::string>{"closed_on_nothing", "contact_force"});
}

TEST_CASE("executor: the step budget stops it exactly", "[executor]") {
  Bench b;
  b.repair.budget = 3;
  const auto report = b.run({Step{Lift{0.05}}});
  CHECK(report.control_steps == 3);
  CHECK(b.repair.counted == 3);
  CHECK(report.stop == StopReason::episode_done);  // the budget is spent, so the episode ends
}

TEST_CASE("executor: an episode that ends during a repair stops it at once", "[executor]") {
  Bench b;
  b.repair.ends = [](std::int64_t counted) { return counted >= 2; };
  const auto report = b.run({Step{Lift{0.05}}, Step{Lift{0.05}}});
  CHECK(report.stop == StopReason::episode_done);
  CHECK(report.control_steps == 2);
  CHECK(b.arm.servo_steps() == 2);
}

TEST_CASE("executor: a checkpoint step ends the segment for a review", "[executor]") {
  Bench b;
  Step lift{Lift{0.02}};
  lift.checkpoint = true;
  const auto report = b.run({lift, Step{Lift{0.02}}});
  CHECK(report.stop == StopReason::checkpoint);
  CHECK(report.primitives_executed == 1);
}

TEST_CASE("executor: a pixel target is lifted to 3-D with that pixel's depth", "[executor]") {
  Bench b;
  b.arm.place(0, Eigen::Vector3d(0.52, -0.02, 0.12));
  // Camera over (0.5, 0, 1) looking down, f = 100 px: pixel (66, 69) sees the table at (0.55, -0.02, 0).
  const auto report = b.run({Step{MoveTo{PixelTarget{"top", 66, 69, 0.10}}}});
  CHECK(report.stop == StopReason::plan_complete);
  CHECK((report.steps[0].target_m - Eigen::Vector3d(0.55, -0.02, 0.10)).norm() < 1e-6);
  CHECK(report.steps[0].note.find("pixel (66, 69) of top") == 0);
}

TEST_CASE("executor: a pixel without a depth reading is never a target", "[executor]") {
  Bench b;
  b.arm.depth_fails = [](std::string_view) { return true; };
  const auto report = b.run({Step{MoveTo{PixelTarget{"top", 10, 10, 0.0}}}});
  CHECK(report.stop == StopReason::refused);
  CHECK(report.stop_detail == "step 1 (move_to): top camera pixel (10, 10): no depth reading at that pixel (0 m)");
  CHECK(b.arm.servo_steps() == 0);
  Bench unknown;
  const auto bad = unknown.run({Step{MoveTo{PixelTarget{"side", 10, 10, 0.0}}}});
  CHECK(bad.stop_detail == "step 1 (move_to): unknown camera \"side\"");
}

TEST_CASE("executor: retreat returns the arm to the takeover pose, opening first if it held something", "[executor]") {
  Bench b;
  b.arm.closed_aperture_mm = 30.0;
  b.arm.grip(0, 1.0);
  b.repair.takeover = {at(0.4, 0.0, 0.45)};  // 15 cm away: allowed, the takeover pose is a recorded waypoint
  auto chunk = std::make_shared<ChunkRecord>();
  ArmTelemetry t;
  t.gripper_command = 1.0;
  t.aperture_mm = 30.0;
  chunk->arms = {t};
  b.repair.chunks.push_back(chunk);
  const auto report = b.run({Step{Retreat{RetreatTarget::takeover_pose}}});
  CHECK(report.stop == StopReason::plan_complete);
  CHECK(report.steps[0].note == "opened the fingers first (they held something at takeover)");
  CHECK(report.steps[0].aperture_mm == 80.0);
  CHECK(report.control_steps >= 10 + 14);
  CHECK((b.arm.pose(0).translation() - Eigen::Vector3d(0.4, 0.0, 0.45)).norm() <= 0.012);
}

TEST_CASE("executor: the pre-grasp anchor is the last open pose at least 16 steps before the empty closure",
          "[executor]") {
  std::vector<ChunkPtr> history;
  for (int i = 0; i < 5; ++i) {
    auto c = std::make_shared<ChunkRecord>();
    c->index = i + 1;
    c->first_step = 16 * i;
    c->end_step = 16 * (i + 1);
    ArmTelemetry t;
    t.aperture_start_mm = i < 3 ? 80.0 : 10.0;
    c->arms = {t};
    c->start_pose = {at(0.1 * i, 0, 0.3)};
    if (i == 3) c->gripper_events = {GripperEvent{60, GripperEventKind::closed, 0.0, 0, Eigen::Vector3d::Zero()}};
    history.push_back(c);
  }
  // Closure at step 60: chunks starting at or before step 44 qualify; chunk 3 (start 32, open) is the last.
  const auto anchor = pregrasp_anchor(history, 0, 12.0, 30.0, 16);
  REQUIRE(anchor);
  CHECK(anchor->translation().x() == Approx(0.2));
  CHECK_FALSE(pregrasp_anchor(std::vector<ChunkPtr>(history.begin(), history.begin() + 3), 0, 12.0, 30.0, 16));

  Bench b;
  const auto report = b.run({Step{Retreat{RetreatTarget::pregrasp_anchor}}});
  CHECK(report.stop == StopReason::refused);
  CHECK(report.stop_detail == "step 1 (retreat): no pre-grasp anchor is recorded (no empty grasp yet)");
}

TEST_CASE("executor: act runs policy chunks, at most 4 per intervention", "[executor]") {
  Bench b;
  const auto first = b.run({Step{Lift{0.01}}, Step{Act{2}}, Step{Act{2}}});
  CHECK(first.act_chunks.size() == 4);
  CHECK(b.repair.acts == 4);
  const auto second = b.run({Step{Act{1}}});  // same intervention: spent
  CHECK(second.stop == StopReason::refused);
  CHECK(second.stop_detail == "step 1 (act): the act budget of this intervention is spent (4 chunks)");
  b.repair.intervention = 2;
  const auto third = b.run({Step{Act{1}}});
  CHECK(third.act_chunks.size() == 1);
}

TEST_CASE("executor: rotations over 0.35 rad are clipped", "[executor]") {
  Bench b;
  const auto report = b.run({Step{RotateWrist{1.0}}});
  CHECK(report.stop == StopReason::target_clipped);
  const Eigen::AngleAxisd turned(b.arm.pose(0).linear());
  CHECK(turned.angle() == Approx(0.35));
}

TEST_CASE("executor: hand_back ends the segment", "[executor]") {
  Bench b;
  const auto report = b.run({Step{Lift{0.02}}, Step{HandBack{}}, Step{Lift{0.02}}});
  CHECK(report.stop == StopReason::hand_back);
  CHECK(report.primitives_executed == 1);
}

TEST_CASE("executor: move_both_arms moves two arms in the same control steps", "[executor]") {
  asio::io_context context;
  VirtualClock clock(context);
  KinematicArm arms(2);
  arms.place(1, Eigen::Vector3d(0.4, 0.3, 0.3));
  RecordingRepairContext repair(arms);
  PrimitiveExecutor<KinematicArm> executor(arms);
  Segment segment;
  segment.steps.push_back(Step{
      MoveBothArms{ArmMotion{MoveBy{Eigen::Vector3d(0, 0, 0.04)}}, ArmMotion{MoveBy{Eigen::Vector3d(0, 0, 0.03)}}}});
  auto outcome = run_to_completion(clock, executor.execute(segment, repair));
  REQUIRE(outcome);
  REQUIRE(*outcome);
  CHECK((*outcome)->stop == StopReason::plan_complete);
  CHECK(arms.servo_steps() == 3);
  CHECK(std::abs(arms.pose(0).translation().z() - 0.33) < 1e-9);
  CHECK(std::abs(arms.pose(1).translation().z() - 0.33) < 1e-9);  // it keeps closing in while arm 0 finishes
}

#include "spotter/runtime/run_episode.hpp"
#include "spotter/testing/doubles.hpp"

TEST_CASE("executor in an episode: a success reached during the repair ends it and stays", "[executor][run_episode]") {
  asio::io_context context;
  VirtualClock clock(context);
  KinematicArm arm;
  testing::ScriptedPolicy policy(clock, 32, 16);
  testing::ScriptedScreener screener(clock);
  testing::ScriptedJudge judge(clock);
  PrimitiveExecutor<KinematicArm> executor(arm);
  screener.risk = [](const Window& w) { return w.first_index() == 1 ? 8 : 0; };
  judge.decide_fn = [](const JudgeInput&) {
    Decision d;
    d.verdict = Verdict::intervene;
    d.diagnosis = "too low";
    d.expectation = "the arm is above 0.355 m";
    d.plan.steps = {Step{Lift{0.04}}, Step{Lift{0.04}}, Step{HandBack{}}};
    return d;
  };
  Trace trace;
  auto config = make_config(
      {.task_id = "lift", .instruction = "lift the arm", .step_budget = 400, .context = ContextPreset::short_context});
  auto done = [&] { return arm.pose(0).translation().z() >= 0.355; };
  auto outcome = run_to_completion(
      clock, run_episode(clock, Robot{arm, policy}, Supervision{screener, judge, executor}, done, config, trace));
  REQUIRE(outcome);
  CHECK(outcome->end_reason == EndReason::terminated);
  CHECK(outcome->interventions == 1);
  // The check of chunks 1-2 confirms; this arm's chunks take no time, so the executor runs to the lead limit
  // (K = 4 chunks) before the supervisor gets the thread. Then 3 servo steps to 0.33 m (within tolerance of
  // the first lift) and 3 more, the last of which reaches 0.36 m: the task is done mid-plan.
  CHECK(outcome->steps_used == 4 * 16 + 6);
  CHECK(arm.servo_steps() == 6);
  const TraceEvent* segment = nullptr;
  for (const auto& e : trace.events())
    if (e.kind == EventKind::repair_segment) segment = &e;
  REQUIRE(segment != nullptr);
  CHECK(segment->detail == "episode_done: at step 2");
  CHECK(segment->steps == 6);
}

TEST_CASE("executor: positions reached during the intervention count as visited waypoints", "[executor]") {
  Bench b;
  const auto first = b.run({Step{MoveBy{Eigen::Vector3d(0.2, 0, 0)}}});  // clipped: 5 cm of 20
  CHECK(first.stop == StopReason::target_clipped);
  // 7 cm on: beyond the 5 cm cap, but within 8 cm of where the arm has just been.
  const auto second = b.run({Step{MoveTo{Eigen::Vector3d(0.52, 0.0, 0.3)}}});
  CHECK(second.stop == StopReason::plan_complete);
  CHECK(second.steps[0].flags.empty());
  b.repair.intervention = 2;  // a new intervention forgets them
  const auto third = b.run({Step{MoveTo{Eigen::Vector3d(0.44, 0.0, 0.3)}}});
  CHECK(third.stop == StopReason::target_clipped);
}
