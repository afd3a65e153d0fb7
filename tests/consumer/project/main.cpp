// A user's program: its own (trivial) adapters, the runtime, and the virtual clock.
#include <spotter/spotter.hpp>
#include <spotter/testing/doubles.hpp>

#include <cstdio>

int main() {
  asio::io_context context;
  spotter::VirtualClock clock(context);
  spotter::testing::ScriptedEnvironment<spotter::VirtualClock> env(clock);
  spotter::testing::ScriptedPolicy<spotter::VirtualClock> policy(clock, 32, 16);
  spotter::testing::ScriptedScreener<spotter::VirtualClock> screener(clock);
  spotter::testing::ScriptedJudge<spotter::VirtualClock> judge(clock);
  spotter::testing::ScriptedRepairExecutor<spotter::VirtualClock> repairer(clock);
  spotter::Trace trace;
  auto config =
      spotter::make_config(spotter::cosmos_policy, spotter::ContextPreset::full_context, "demo", "pick the lime", 320);
  auto parts = spotter::EpisodeParts{env, policy, screener, judge, repairer, clock};
  auto result = spotter::run_to_completion(clock, spotter::run_episode(
                                                      parts, [] { return false; }, config, trace));
  if (!result) return 1;
  std::printf("spotter %s: steps %lld of 320\n", spotter::version_string, static_cast<long long>(result->steps_used));
  return 0;
}
