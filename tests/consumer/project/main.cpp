// A user's program: its own (trivial) adapters, the runtime, and the virtual clock.
#include <spotter/spotter.hpp>
#include <spotter/testing/doubles.hpp>

#include <cstdio>

int main() {
  asio::io_context context;
  spotter::VirtualClock clock(context);
  spotter::testing::ScriptedEnvironment env(clock);
  spotter::testing::ScriptedPolicy policy(clock, 32, 16);
  spotter::testing::ScriptedScreener screener(clock);
  spotter::testing::ScriptedJudge judge(clock);
  spotter::testing::ScriptedRepairExecutor repairer(clock);
  spotter::Trace trace;
  auto config = spotter::make_config({.task_id = "demo", .instruction = "pick the lime", .step_budget = 320});
  auto result = spotter::run_to_completion(
      clock, spotter::run_episode(
                 clock, spotter::Robot{.env = env, .policy = policy},
                 spotter::Supervision{.screener = screener, .judge = judge, .repairer = repairer}, [] { return false; },
                 config, trace));
  if (!result) return 1;
  std::printf("spotter %s: steps %lld of 320\n", spotter::version_string, static_cast<long long>(result->steps_used));
  return 0;
}
