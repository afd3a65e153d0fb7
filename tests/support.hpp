#pragma once
// A virtual-time rig of test doubles for runtime tests.
#include <asio/io_context.hpp>
#include <catch2/catch.hpp>
#include <functional>

#include "spotter/runtime/clock.hpp"
#include "spotter/runtime/run.hpp"
#include "spotter/runtime/run_episode.hpp"
#include "spotter/testing/doubles.hpp"

namespace spotter::test {

struct Rig {
  asio::io_context context;  // declared before the clock: the clock dies first
  VirtualClock clock{context};
  testing::ScriptedEnvironment env{clock};
  testing::ScriptedPolicy policy{clock, 32, 16};
  testing::ScriptedScreener screener{clock};
  testing::ScriptedJudge judge{clock};
  testing::ScriptedRepairExecutor repairer{clock};
  Trace trace;
  EpisodeConfig config = make_config({.task_id = "PickLime", .instruction = "pick the lime", .step_budget = 400});
  std::function<bool()> done = [] { return false; };
  bool supervise = true;  // false: the policy alone (no Supervision given)

  EpisodeResult run() {
    auto is_done = [this] { return done(); };
    const Robot robot{.env = env, .policy = policy};
    auto outcome = supervise
                       ? run_to_completion(
                             clock, run_episode(clock, robot,
                                                Supervision{.screener = screener, .judge = judge, .repairer = repairer},
                                                is_done, config, trace))
                       : run_to_completion(clock, run_episode(clock, robot, is_done, config, trace));
    REQUIRE(outcome.has_value());
    return *outcome;
  }

  std::vector<const TraceEvent*> events(EventKind kind) const {
    std::vector<const TraceEvent*> out;
    for (const auto& e : trace.events())
      if (e.kind == kind) out.push_back(&e);
    return out;
  }
};

inline Decision intervene_with(Segment plan, std::string expectation = "the gripper is open wider than 20 mm") {
  Decision d;
  d.verdict = Verdict::intervene;
  d.diagnosis = "missed grasp";
  d.expectation = std::move(expectation);
  d.plan = std::move(plan);
  return d;
}

/// A judge's script: every decision intervenes with a 5 cm lift and hands back; every verification finds the
/// expectation held.
inline Decision lift_then_held(const JudgeInput& in) {
  if (in.mode == JudgeMode::verification) {
    Decision d;
    d.expectation_check = ExpectationOutcome::held;
    return d;
  }
  Segment plan;
  plan.steps.push_back(Step{Lift{0.05}});
  plan.steps.push_back(Step{HandBack{}});
  return intervene_with(plan);
}

}  // namespace spotter::test
