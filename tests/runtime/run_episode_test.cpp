#include "spotter/runtime/run_episode.hpp"

#include "support.hpp"

using namespace spotter;
using spotter::test::Rig;

TEST_CASE("the policy alone runs its chunks back to back in robot time", "[run_episode]") {
  Rig rig;
  rig.config.supervise = false;
  const auto result = rig.run();
  CHECK(result.end_reason == EndReason::budget_spent);
  CHECK(result.steps_used == 400);
  CHECK(result.summary.policy_chunks == 25);
  CHECK(result.summary.wall_s == Approx(20.0).epsilon(1e-12));  // 400 steps at 20 Hz
  CHECK(rig.screener.calls() == 0);
}

TEST_CASE("a zero-latency supervisor costs exactly nothing in virtual time", "[run_episode]") {
  Rig alone;
  alone.config.supervise = false;
  const auto a = alone.run();
  Rig supervised;
  const auto s = supervised.run();
  CHECK(s.summary.wall_s == a.summary.wall_s);
  CHECK(s.summary.sync_equivalent_s == a.summary.wall_s);
  CHECK(supervised.screener.calls() == 12);  // 25 chunks, a check every 2; the last one is never checked
  CHECK(s.summary.lead_pause_s == 0.0);
}
