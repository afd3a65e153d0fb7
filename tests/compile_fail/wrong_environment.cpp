// Must NOT compile: the environment forgot execute(). The test checks the message says so.
#include "spotter/runtime/clock.hpp"
#include "spotter/runtime/run_episode.hpp"
#include "spotter/testing/doubles.hpp"

struct ForgotExecute {
  spotter::task<spotter::result<spotter::Observation>> observe();
};

spotter::task<spotter::EpisodeResult> attempt(spotter::VirtualClock& clock, spotter::Trace& trace,
                                              const spotter::EpisodeConfig& config) {
  ForgotExecute env;
  spotter::testing::ScriptedPolicy policy(clock, 32, 16);
  spotter::testing::ScriptedScreener screener(clock);
  spotter::testing::ScriptedJudge judge(clock);
  spotter::testing::ScriptedRepairExecutor repairer(clock);
  co_return co_await spotter::run_episode(clock, spotter::Robot{env, policy},
                                          spotter::Supervision{screener, judge, repairer}, [] { return false; },
                                          config, trace);
}
