#include "spotter/backends/latency/latency.hpp"

#include "support.hpp"

using namespace spotter;
using spotter::test::Rig;
using std::chrono::milliseconds;

TEST_CASE("latency wrappers add their service time on the clock, and nothing else", "[latency]") {
  Rig rig;
  rig.config.trigger = rules::TriggerMode::every_window;
  rig.config.step_budget = 64;  // 4 chunks, 2 windows
  latency::DelayedPolicy policy(rig.policy, rig.clock, latency::Model{milliseconds(300), 0.0}, 1);
  latency::DelayedScreener screener(rig.screener, rig.clock, latency::Model{milliseconds(100), 0.0}, 2);
  latency::DelayedJudge judge(rig.judge, rig.clock, latency::Model{milliseconds(700), 0.0},
                              latency::Model{milliseconds(50), 0.0}, 3);
  auto outcome =
      run_to_completion(rig.clock, run_episode(
                                       rig.clock, Robot{rig.env, policy}, Supervision{screener, judge, rig.repairer},
                                       [] { return false; }, rig.config, rig.trace));
  REQUIRE(outcome);
  // 4 chunks of 0.3 s inference + 0.8 s execution; the judge (0.7 s) is hidden behind chunks 3-4.
  CHECK(outcome->summary.wall_s == Approx(4.4));
  for (const auto* e : rig.events(EventKind::inference)) CHECK(e->length() == milliseconds(300));
  for (const auto* e : rig.events(EventKind::judge_call)) CHECK(e->length() == milliseconds(700));
  latency::Sampler sampler(7);
  for (int i = 0; i < 100; ++i) {
    const auto d = sampler.sample(latency::Model{milliseconds(1000), 0.2});
    CHECK(d >= milliseconds(800));
    CHECK(d <= milliseconds(1200));
  }
}
