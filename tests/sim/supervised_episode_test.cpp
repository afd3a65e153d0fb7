// Supervised episodes on the embedded world, as properties over fixed sets of seeds: a policy that always misses
// its grasp, the screener flags the empty closure, the judge confirms it from the cameras, the executor repairs
// it with primitives; and the gripper events the supervisor's rules depend on, each in the chunk where it
// happened.
#include <catch2/catch.hpp>
#include <cmath>
#include <optional>

#include "co_test.hpp"
#include "spotter/backends/heuristic/tabletop_supervisor.hpp"
#include "spotter/backends/policy/scripted_tabletop_policy.hpp"
#include "spotter/backends/sim/tabletop_env.hpp"
#include "spotter/primitives/back_projection.hpp"
#include "spotter/primitives/executor.hpp"
#include "spotter/spotter.hpp"

using namespace spotter;

namespace {
// One intervention as the test saw it, with ground truth read from the world by the test (never given to the
// judge): how far the judge's pixel was from the object's top in that camera, and where the hand was after each
// approach segment (one that stopped for a look) against where the object was then.
struct Approach {
  Eigen::Vector3d hand_m;
  Eigen::Vector3d object_m;
};
struct Intervention {
  double pixel_error_px = 1e9;              // the judge's pixel to the object's projected top
  Eigen::Vector3d seen_object_m;            // where the object was when the judge decided
  std::optional<Eigen::Vector3d> target_m;  // the approach point the executor lifted from that pixel
  std::vector<Approach> approaches;
};

struct RecordingJudge {  // the vision judge, watched
  heuristic::VisionJudge& inner;
  sim::TabletopWorld& world;
  std::vector<Intervention>& interventions;

  task<result<Decision>> decide(const JudgeInput& in) {
    auto d = co_await inner.decide(in);
    if (d && d->verdict == Verdict::intervene) {
      Intervention record;
      record.seen_object_m = world.object_position(world.task().object);
      for (const auto& step : d->plan.steps)
        if (const auto* move = std::get_if<MoveTo>(&step.op))
          if (const auto* pixel = std::get_if<PixelTarget>(&move->target)) {
            const auto& object = world.task().object;
            const Eigen::Vector3d top = world.object_position(object) + Eigen::Vector3d(0, 0, 0.02);
            if (auto camera = world.camera_model(pixel->camera))
              if (auto seen = project(*camera, top))
                record.pixel_error_px = std::hypot(seen->row - pixel->row, seen->col - pixel->col);
          }
      interventions.push_back(std::move(record));
    }
    co_return d;
  }
  task<result<Review>> review(const ReviewInput& in) {
    if (!interventions.empty() && in.report != nullptr && !interventions.back().target_m)
      for (const auto& step : in.report->steps)
        if (step.op == "move_to" && step.note.find("pixel") != std::string::npos) {
          interventions.back().target_m = step.requested_m;  // the judge's pixel lifted with the depth there
          break;
        }
    if (!interventions.empty() && in.report != nullptr && in.report->stop == StopReason::checkpoint &&
        !in.report->steps.empty() && in.report->steps.back().op == "move_to")
      interventions.back().approaches.push_back(
          {in.report->steps.back().after_m, world.object_position(world.task().object)});
    return inner.review(in);
  }
};

struct Run {
  bool success = false;
  EpisodeResult result;
  Trace trace;
  std::vector<Intervention> interventions;
  std::vector<policy::ScriptedTabletopPolicy::Failure> failures;        // what the policy drew, in order
  std::vector<policy::ScriptedTabletopPolicy::Failure> right_failures;  // ... for the right arm of a bimanual task
  std::string verdicts;                                                 // the judge's intervene verdicts, joined
  int expectations_held = 0;  // verifications that found the repair's expectation
};

policy::FailureRates always_misses() {
  policy::FailureRates rates;
  rates.missed_grasp = 1.0;
  rates.retry_by_chance = 0.0;
  return rates;
}

Run run(std::string_view task_id, std::uint64_t env_seed, bool supervise, policy::FailureRates rates = always_misses(),
        std::optional<policy::FailureRates> right_arm_rates = std::nullopt, bool overlap = false) {
  auto task = sim::find_task(task_id);
  REQUIRE(task);
  sim::WorldOptions world_options;
  world_options.render = supervise;  // the policy alone needs no images
  auto world = sim::TabletopWorld::create(*task, env_seed, world_options);
  REQUIRE(world);
  asio::io_context context;
  VirtualClock clock(context);
  asio::thread_pool pool(1);
  sim::EnvOptions env_options;
  env_options.record_frames = supervise;
  sim::TabletopEnv<VirtualClock> env(**world, clock, pool, env_options);
  policy::ScriptedTabletopPolicy policy(**world, env_seed + 7, 32, 16, rates, right_arm_rates);
  heuristic::TelemetryScreener screener;
  heuristic::VisionJudge vision;
  Run out;
  RecordingJudge judge{vision, **world, out.interventions};
  PrimitiveExecutor<sim::TabletopEnv<VirtualClock>> executor(env, sim::executor_limits(*task));
  sim::TabletopOracle oracle(**world);
  auto config = make_config({.task_id = task->id,
                             .instruction = task->instruction,
                             .step_budget = static_cast<std::int64_t>(task->official_steps * 1.8)});
  config.overlap.enabled = overlap;
  auto done = [&] { return oracle.task_succeeded(); };
  const Robot robot{.env = env, .policy = policy};
  out.result = test::co_run(
      clock, supervise ? run_episode(clock, robot, Supervision{screener, judge, executor}, done, config, out.trace)
                       : run_episode(clock, robot, done, config, out.trace));
  out.success = oracle.task_succeeded();
  out.failures = policy.failures();
  out.right_failures = policy.failures(1);
  for (const auto& e : out.trace.events())
    if (e.kind == EventKind::verdict && e.detail.starts_with("intervene"))
      out.verdicts += e.detail + "\n";
    else if (e.kind == EventKind::expectation && e.detail.starts_with("held"))
      ++out.expectations_held;
  return out;
}

}  // namespace

TEST_CASE("over 8 always-miss episodes, every repair whose target the judge saw ends above the object", "[sim]") {
  // A property over fixed seeds, not one lucky episode: when the judge's pixel lay on the object (within 4 px of
  // the object's projected top — ground truth the test reads, the judge never does) and the depth the executor
  // read at that pixel landed on the object, every approach segment that reached its target ended above the
  // object, within 3 cm horizontally. The depth is read when the move starts, from the current view: when the
  // arm itself hides the object by then, the point lifts onto the arm (seen on this set: counted and reported,
  // and the judge's to avoid). How often the heuristic perceives and rescues is reported, not asserted.
  int rescued = 0, interventions = 0, seen = 0, occluded = 0, approaches = 0, moved = 0;
  for (std::uint64_t episode = 0; episode < 8; ++episode) {
    const std::uint64_t env_seed = sim::environment_seed(500, episode);
    INFO("PickCubeToPlate:500:" << episode);
    const Run supervised = run("PickCubeToPlate", env_seed, true);
    REQUIRE(supervised.failures.front() == policy::ScriptedTabletopPolicy::Failure::missed_grasp);
    for (const auto& e : supervised.trace.events())
      if (e.kind == EventKind::judge_trigger) CHECK(!e.detail.empty());
    for (const auto& intervention : supervised.interventions) {
      ++interventions;
      if (intervention.pixel_error_px > 4.0) continue;  // the judge's perception missed: not this property's
      ++seen;
      if (!intervention.target_m || (*intervention.target_m - intervention.seen_object_m).head<2>().norm() > 0.03) {
        ++occluded;  // the depth sample did not land on the object
        continue;
      }
      for (const auto& a : intervention.approaches) {
        ++approaches;
        CHECK((a.hand_m - intervention.seen_object_m).head<2>().norm() < 0.03);
        CHECK(a.hand_m.z() > intervention.seen_object_m.z());
        moved += (a.object_m - intervention.seen_object_m).norm() > 0.01 ? 1 : 0;
      }
    }
    rescued += supervised.success ? 1 : 0;
    if (std::getenv("SPOTTER_PROBE"))
      for (const auto& i : supervised.interventions) {
        std::string line = "episode " + std::to_string(episode) + ": pixel error " + std::to_string(i.pixel_error_px);
        for (const auto& a : i.approaches)
          line += " approach " + std::to_string((a.hand_m - i.seen_object_m).head<2>().norm()) + " moved " +
                  std::to_string((a.object_m - i.seen_object_m).norm());
        std::puts(line.c_str());
      }
  }
  CHECK(approaches >= 2);  // the property was exercised
  WARN("8 always-miss episodes: " << interventions << " interventions, " << seen << " on the object's pixel, "
                                  << occluded << " of them with the depth there off the object, " << approaches
                                  << " approaches checked (the object had moved before " << moved << " of them), "
                                  << rescued << " rescued");
}

TEST_CASE("the policy alone fails an always-miss episode on its budget", "[sim]") {
  const Run alone = run("PickCubeToPlate", sim::environment_seed(500, 1), false);
  CHECK_FALSE(alone.success);
  CHECK(alone.result.end_reason == EndReason::budget_spent);
  CHECK(alone.result.summary.screen_calls == 0);
}

TEST_CASE("overlapped inference on the embedded world: the stand-in continues from the frozen prefix and succeeds",
          "[sim][overlap]") {
  policy::FailureRates never_fails;
  never_fails.missed_grasp = never_fails.premature_release = never_fails.wrong_object = never_fails.stops_early = 0;
  for (const char* task : {"PickCubeToPlate", "OpenDrawer"}) {
    INFO(task);
    const Run paper = run(task, sim::environment_seed(500, 2), false, never_fails);
    const Run overlapped = run(task, sim::environment_seed(500, 2), false, never_fails, std::nullopt, true);
    CHECK(paper.success);
    CHECK(overlapped.success);
    CHECK(overlapped.result.summary.overlapped_inferences >= 2);
    for (const auto& e : overlapped.trace.events())
      if (e.kind == EventKind::inference && e.overlapped && !e.cancelled) CHECK(e.steps == 16);  // d: a chunk
    // Its chunks ease in from the prefix: the seams are as smooth as the steps inside chunks, unlike the paper's.
    REQUIRE(overlapped.result.seams.seams >= 1);
    CHECK(overlapped.result.seams.jump_mean < 2 * overlapped.result.seams.inside_change_median);
    CHECK(overlapped.result.seams.jump_mean < paper.result.seams.jump_mean);
  }
}

TEST_CASE("each staged failure is detected from sensor data and repaired, at a rate the test counts", "[sim][repair]") {
  // Over 6 fixed seeds per failure kind, the policy staged to fail that way on its first attempt and never to
  // retry by chance: how many episodes the judge diagnosed as that failure, and how many more the supervised arm
  // won than the policy alone (paired: same scene, same draws). The bounds sit below the counts when the test was
  // written (missed grasp 6 diagnosed, +4; drop 3, +3; wrong object 3, held 2, +0; missed handle 6, +5; a pull
  // stopped half-way 3 (the other three pulls went through), +3; bimanual:
  // the left arm's missed handle 6, held 5, +5, the right arm's missed grasp 4, held 1, +3): they hold the
  // mechanism, not a run. (The right arm's misses that land on another object and lift it are not diagnosed as
  // missed grasps; a handle held for long can creep out of the fingers.)
  struct Staged {
    const char* task;
    const char* diagnosis;  // what the judge must say
    policy::FailureRates rates;
    int min_diagnosed;
    std::optional<int> min_held;  // none: its repairs mostly win before the verification, nothing to count
    int min_gain;                 // supervised minus alone, paired: 0 still says supervision lost no episode
    std::optional<policy::FailureRates> right_arm_rates = std::nullopt;  // bimanual: the right arm's, when different
  };
  const policy::FailureRates never_fails{0, 0, 0, 0, 0};
  // Half the pulls stop half-way (every pull would be a task no repair can win: the next pull stops too).
  const policy::FailureRates stops_half{0, 0, 0, 0.5, 0};
  policy::FailureRates drops;
  drops.missed_grasp = 0, drops.premature_release = 1.0, drops.retry_by_chance = 0;
  policy::FailureRates misses_handle;
  misses_handle.missed_grasp = 1.0, misses_handle.stops_early = 0, misses_handle.premature_release = 0;
  misses_handle.retry_by_chance = 0;
  policy::FailureRates wrong;
  wrong.missed_grasp = 0, wrong.wrong_object = 1.0, wrong.premature_release = 0, wrong.retry_by_chance = 0;
  // A drop over the plate is harmless (the policy alone wins those): fewer drops need a diagnosis.
  // A wrong object the policy has already set down on the plate stays there: the right one, handed back, often
  // lands on it and falls (held, not won).
  // (An episode won during the repair ends before its verification: "held" counts the ones that went on.)
  for (const Staged& staged : {Staged{"PickLimeToPlate", "missed grasp", always_misses(), 5, std::nullopt, 2},
                               Staged{"PickCubeToPlate", "premature release", drops, 2, std::nullopt, 1},
                               Staged{"PickCanToPlate", "wrong object", wrong, 2, 1, 0},
                               Staged{"OpenDrawer", "missed handle", misses_handle, 4, std::nullopt, 3},
                               Staged{"OpenDrawer", "stopped short", stops_half, 2, std::nullopt, 2},
                               // Bimanual: the left arm misses the handle, or the right arm misses the cube.
                               Staged{"PutCubeInDrawer", "missed handle: the fingers closed on nothing (arm 0",
                                      misses_handle, 4, 3, 3, never_fails},
                               Staged{"PutCubeInDrawer", "missed grasp: the fingers closed on nothing (arm 1",
                                      never_fails, 3, std::nullopt, 2, always_misses()}}) {
    int diagnosed = 0, held = 0, alone_won = 0, supervised_won = 0;
    for (std::uint64_t episode = 0; episode < 6; ++episode) {
      const std::uint64_t env_seed = sim::environment_seed(600, episode);
      INFO(staged.task << ":600:" << episode);
      const Run alone = run(staged.task, env_seed, false, staged.rates, staged.right_arm_rates);
      const Run supervised = run(staged.task, env_seed, true, staged.rates, staged.right_arm_rates);
      diagnosed += supervised.verdicts.find(staged.diagnosis) != std::string::npos ? 1 : 0;
      held += supervised.expectations_held;
      alone_won += alone.success ? 1 : 0;
      supervised_won += supervised.success ? 1 : 0;
    }
    WARN(staged.task << " staged \"" << staged.diagnosis << "\": diagnosed in " << diagnosed
                     << " of 6, expectation held " << held << " times, won " << alone_won << " alone and "
                     << supervised_won << " supervised");
    CHECK(diagnosed >= staged.min_diagnosed);
    if (staged.min_held) CHECK(held >= *staged.min_held);
    CHECK(supervised_won - alone_won >= staged.min_gain);
  }
}

TEST_CASE("the two arms of an episode make the same draws until the first repair", "[sim][pairing]") {
  // Default rates, every task: the failures the policy drew alone and supervised agree up to the first
  // intervention (when there is none, entirely): draws are keyed by (episode, phase, attempt), not by a stream.
  int compared = 0;
  for (const auto& task : sim::builtin_tasks())
    for (std::uint64_t episode = 0; episode < 1; ++episode) {
      INFO(task.id << ":610:" << episode);
      const std::uint64_t env_seed = sim::environment_seed(610, episode);
      const Run alone = run(task.id, env_seed, false, policy::FailureRates{});
      const Run supervised = run(task.id, env_seed, true, policy::FailureRates{});
      REQUIRE(!alone.failures.empty());
      CHECK(alone.failures.front() == supervised.failures.front());
      if (supervised.result.summary.repairs == 0) {
        CHECK(alone.failures == supervised.failures);
        CHECK(alone.success == supervised.success);
        ++compared;
      }
    }
  CHECK(compared >= 3);
}

TEST_CASE("a gripper event belongs to the chunk where it happened, even when a repair runs before the next",
          "[sim][events]") {
  auto task = sim::find_task("PickCubeToPlate");
  REQUIRE(task);
  sim::WorldOptions options;
  options.render = false;
  auto world = sim::TabletopWorld::create(*task, 256, options);
  REQUIRE(world);
  asio::io_context context;
  VirtualClock clock(context);
  asio::thread_pool pool(1);
  sim::EnvOptions env_options;
  env_options.record_frames = false;
  sim::TabletopEnv<VirtualClock> env(**world, clock, pool, env_options);
  // A chunk that closes the gripper in mid-air on its last step: the fingers are still moving at its end.
  ActionChunk closing{Eigen::MatrixXd::Zero(16, 7), 16};
  for (int i = 0; i < 16; ++i) closing.actions(i, 6) = i >= 15 ? 1.0 : -1.0;
  ActionChunk keep_closed{Eigen::MatrixXd::Zero(16, 7), 16};
  keep_closed.actions.col(6).setConstant(1.0);

  ChunkRecord first = *test::co_run(clock, env.execute(closing));
  first.first_step = 0;  // numbered as the runtime would
  first.end_step = 16;
  REQUIRE(first.gripper_events.size() == 1);
  CHECK(first.gripper_events[0].kind == GripperEventKind::closed);
  CHECK(first.gripper_events[0].step == 16);     // commanded at the chunk's last step ...
  CHECK_FALSE(first.gripper_events[0].settled);  // ... so not settled when it ended (8 steps to settle)

  SECTION("run right after it, the next chunk shows the closure at rest on nothing: evidence of an empty grasp") {
    ChunkRecord next = *test::co_run(clock, env.execute(keep_closed));
    next.first_step = first.end_step;  // contiguous: nothing ran between them
    next.end_step = 32;
    CHECK(next.gripper_events.empty());  // the transition is not reported again
    CHECK(rules::unsettled_closure_ended_empty(first, next, default_empty_grasp_mm));
  }
  SECTION("after a repair (servo steps that open the gripper), the next chunk has no event of the earlier one") {
    ServoCommand open_up;
    open_up.arms.push_back(ArmCommand{0, Eigen::Vector3d(0, 0, 0.01), Eigen::Vector3d::Zero(), -1.0});
    for (int k = 0; k < 12; ++k) (void)test::co_run(clock, env.servo(open_up));
    ChunkRecord next = *test::co_run(clock, env.execute(keep_closed));
    REQUIRE(next.gripper_events.size() == 1);  // its own closure, at its own first step
    CHECK(next.gripper_events[0].step == first.end_step + 12 + 1);
    next.first_step = first.end_step + 12;  // the repair's steps lie between them
    CHECK_FALSE(rules::unsettled_closure_ended_empty(first, next, default_empty_grasp_mm));
  }
}
