// One complete supervised episode on the embedded world: the policy misses the grasp, the screener flags the
// empty closure, the judge confirms it from the cameras, the executor repairs it with primitives, and the task
// succeeds — where the policy alone, on the same scene, fails.
#include <catch2/catch.hpp>

#include "spotter/backends/heuristic/tabletop_supervisor.hpp"
#include "spotter/backends/policy/scripted_tabletop_policy.hpp"
#include "spotter/backends/sim/tabletop_env.hpp"
#include "spotter/primitives/executor.hpp"
#include "spotter/spotter.hpp"

using namespace spotter;

namespace {
struct Run {
  bool success = false;
  EpisodeResult result;
  Trace trace;
};

Run run(std::string_view task_id, std::uint64_t env_seed, bool supervise) {
  auto task = sim::find_task(task_id);
  REQUIRE(task);
  auto world = sim::TabletopWorld::create(*task, env_seed);
  REQUIRE(world);
  asio::io_context context;
  VirtualClock clock(context);
  asio::thread_pool pool(1);
  sim::TabletopEnv<VirtualClock> env(**world, clock, pool);
  sim::FailureRates always_misses;
  always_misses.missed_grasp = 1.0;
  always_misses.retry_by_chance = 0.0;
  sim::ScriptedTabletopPolicy policy(**world, env_seed + 7, 32, 16, always_misses);
  REQUIRE(policy.failure() == sim::ScriptedTabletopPolicy::Failure::missed_grasp);
  heuristic::TelemetryScreener screener;
  heuristic::VisionJudge judge;
  const ExecutorLimits limits = sim::executor_limits(*task);
  PrimitiveExecutor<sim::TabletopEnv<VirtualClock>> executor(env, limits);
  sim::TabletopOracle oracle(**world);
  const auto config = make_config({.task_id = task->id,
                                   .instruction = task->instruction,
                                   .step_budget = static_cast<std::int64_t>(task->official_steps * 1.8)});
  Run out;
  auto done = [&] { return oracle.task_succeeded(); };
  const Robot robot{.env = env, .policy = policy};
  auto result = run_to_completion(
      clock, supervise ? run_episode(clock, robot, Supervision{screener, judge, executor}, done, config, out.trace)
                       : run_episode(clock, robot, done, config, out.trace));
  REQUIRE(result);
  out.success = oracle.task_succeeded();
  out.result = std::move(*result);
  return out;
}

int count(const Trace& trace, EventKind kind) {
  int n = 0;
  for (const auto& e : trace.events()) n += e.kind == kind ? 1 : 0;
  return n;
}
}  // namespace

TEST_CASE("a missed grasp is detected, confirmed from the cameras, repaired, and the task succeeds", "[sim]") {
  const std::uint64_t env_seed = sim::environment_seed(500, 1);
  const Run alone = run("PickCubeToPlate", env_seed, false);
  CHECK_FALSE(alone.success);
  CHECK(alone.result.end_reason == EndReason::budget_spent);

  const Run supervised = run("PickCubeToPlate", env_seed, true);
  CHECK(supervised.success);
  CHECK(supervised.result.end_reason == EndReason::terminated);
  CHECK(supervised.result.interventions == 1);
  CHECK(count(supervised.trace, EventKind::judge_call) >= 1);
  CHECK(count(supervised.trace, EventKind::repair_segment) >= 2);  // the approach, then the grasp
  // The screener flagged the empty closure before the judge was called.
  bool flagged = false;
  for (const auto& e : supervised.trace.events())
    if (e.kind == EventKind::screening && e.detail.find("closed on nothing") != std::string::npos) flagged = true;
  CHECK(flagged);
  if (!supervised.success)
    for (const auto& e : supervised.trace.events())
      if (!e.detail.empty()) WARN(to_string(e.kind) << ": " << e.detail);
}
