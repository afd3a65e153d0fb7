// The paper's Section 3.1 on the embedded world: the grasp-failure oracle's rule, CR recomputed by hand, the lines'
// format, restore-and-resample against a fresh run from the same state, and a whole experiment on real episodes.
#include <catch2/catch.hpp>
#include <filesystem>
#include <fstream>
#include <optional>
#include <set>

#include "spotter/backends/policy/scripted_tabletop_policy.hpp"
#include "spotter/backends/sim/tabletop_world.hpp"
#include "spotter/eval/experiments.hpp"
#include "spotter/eval/run.hpp"
#include "spotter/io/read_file.hpp"
#include "temp_dir.hpp"

using namespace spotter;
using namespace spotter::eval;

namespace {

CorrectionLine line_with(std::vector<bool> lifted) {
  CorrectionLine l;
  l.id = {"PickCubeToPlate", 500, 0};
  l.failed_chunk = 3;
  l.failed_at_step = 32;
  l.budget_steps = 540;
  l.failure = "missed_grasp";
  std::uint64_t seed = 1;
  for (bool up : lifted) l.attempts.push_back({seed++, up, up, 100});
  return l;
}

/// The stand-in and the world stepped in turn for `chunks` chunks (16 steps each, the Cosmos preset's).
void run_chunks(sim::TabletopWorld& world, policy::ScriptedTabletopPolicy& p, int chunks) {
  for (int c = 0; c < chunks; ++c) {
    const ActionChunk chunk = p.next_chunk(policy::truth_of(world));
    for (int i = 0; i < chunk.execute_steps; ++i) world.step(chunk.actions.row(i).head<7>().transpose());
  }
}

}  // namespace

TEST_CASE("experiments: the oracle's failed grasp is the paper's rule", "[eval][experiments]") {
  ChunkGrasp g;
  g.closest_m = 0.03;
  g.aperture_change_mm = 20;
  g.held_at_end = false;
  CHECK(grasp_attempted(g));
  CHECK(grasp_failed(g));  // closed near the object, and it is not in the hand
  g.held_at_end = true;
  CHECK_FALSE(grasp_failed(g));  // a grasp
  g.held_at_end = false;
  g.task_done = true;
  CHECK_FALSE(grasp_failed(g));  // let go on the plate: a placement, not a drop
  g.task_done = false;
  g.closest_m = 0.051;
  CHECK_FALSE(grasp_attempted(g));  // never within 5 cm
  g.closest_m = 0.05;
  g.aperture_change_mm = 7.9;
  CHECK_FALSE(grasp_attempted(g));  // the gripper hardly moved
  g.aperture_change_mm = 8;
  CHECK(grasp_failed(g));
}

TEST_CASE("experiments: CR is the mean over failures of max over attempts, its interval over failures",
          "[eval][experiments]") {
  // Failures: lifted by the 2nd seed, never, by the 1st and the 3rd, never: CR = 2/4.
  const std::vector<CorrectionLine> lines{line_with({false, true, false}), line_with({false, false, false}),
                                          line_with({true, false, true}), line_with({false, false, false})};
  const Bootstrap cr = correction_rate(lines);
  CHECK(cr.mean == 0.5);
  CHECK(cr.resamples == 1000);
  CHECK(cr.interval.low <= 0.5);
  CHECK(cr.interval.high >= 0.5);
  CHECK(cr.interval.low >= 0.0);
  CHECK(cr.interval.high <= 1.0);
  CHECK(cr.interval.low < cr.interval.high);  // four failures do not pin it down
  const std::string text = render_correction(lines);
  CHECK_THAT(text, Catch::Contains("4 oracle-detected failures, 3 new seeds each"));
  CHECK_THAT(text, Catch::Contains("CR = 50.0%"));
  // Within the first k attempts: 1 of 4 by the first, 2 of 4 by the second and the third.
  CHECK_THAT(text, Catch::Contains("k <= 1: 25.0%, k <= 2: 50.0%, k <= 3: 50.0%"));
  CHECK_THAT(text, Catch::Contains("PickCubeToPlate 2/4"));
  CHECK(correction_rate({line_with({false, false, true})}).mean == 1.0);
  CHECK(render_correction({}) == "Correction by resampling: no oracle-detected failure\n");
}

TEST_CASE("experiments: a correction line reads back as written, and a wrong one is named", "[eval][experiments]") {
  const CorrectionLine line = line_with({false, true, false});
  auto back = parse_correction_line(to_json(line));
  REQUIRE(back);
  CHECK(to_json(*back) == to_json(line));
  CHECK(back->corrected());
  CHECK(back->attempts.size() == 3);
  CHECK(back->attempts[1].seed == 2);

  auto contradicted = parse_correction_line(R"({"task":"PickCubeToPlate","seed":500,"episode":0,"failed_chunk":3,)"
                                            R"("failed_at_step":32,"budget_steps":540,"failure":"missed_grasp",)"
                                            R"("attempts":[{"seed":1,"lifted":false,"success":false,"steps":540}],)"
                                            R"("corrected":true})");
  REQUIRE_FALSE(contradicted);
  CHECK_THAT(contradicted.error().message, Catch::Contains("\"corrected\" disagrees"));
  auto missing = parse_correction_line(R"({"task":"PickCubeToPlate","seed":500})");
  REQUIRE_FALSE(missing);
  CHECK_THAT(missing.error().message, Catch::Contains("missing \"episode\""));
  auto bad_attempt = parse_correction_line(R"({"task":"T","seed":1,"episode":0,"failed_chunk":1,"failed_at_step":0,)"
                                           R"("budget_steps":9,"failure":"x","attempts":[{"seed":-1}],)"
                                           R"("corrected":false})");
  REQUIRE_FALSE(bad_attempt);
  CHECK_THAT(bad_attempt.error().message, Catch::Contains("attempt: \"seed\" must be a whole number"));

  const std::string dir = test::fresh_temp_dir("experiments", "lines");
  std::filesystem::create_directories(dir);
  const std::string path = dir + "/correction.jsonl";
  std::ofstream(path) << to_json(line) << "\n"
                      << R"({"task":"T"})"
                      << "\n";
  auto read = read_correction(path);
  REQUIRE_FALSE(read);
  CHECK_THAT(read.error().message, Catch::StartsWith(path + ":2: missing"));
  std::filesystem::remove_all(dir);
}

TEST_CASE("experiments: restore and resample is a fresh run from the same state", "[eval][experiments]") {
  const auto spec = sim::find_task("PickCubeToPlate");
  REQUIRE(spec);
  sim::WorldOptions options;
  options.render = false;
  const std::uint64_t env_seed = sim::environment_seed(500, 3);
  auto world = sim::TabletopWorld::create(*spec, env_seed, options);
  REQUIRE(world);
  policy::ScriptedTabletopPolicy p(**world, env_seed + 7);
  run_chunks(**world, p, 3);
  const std::vector<double> saved = (*world)->snapshot();
  const policy::ScriptedTabletopPolicy copy = p;
  run_chunks(**world, p, 6);
  const Eigen::Vector3d uninterrupted = (*world)->object_position("cube");

  struct End {
    Eigen::Vector3d cube, hand;
    std::int64_t steps;
    bool held;
  };
  const auto resampled = [&](std::optional<std::uint64_t> seed) {
    (*world)->restore(saved);
    policy::ScriptedTabletopPolicy again = copy;
    if (seed) again.reseed(*seed);
    run_chunks(**world, again, 6);
    return End{(*world)->object_position("cube"), (*world)->arm().ee_pose.translation(), (*world)->steps(),
               (*world)->object_held("cube")};
  };
  // Twice from the same state with the same seed: the same episode, bit for bit.
  for (const std::optional<std::uint64_t> seed : {std::optional<std::uint64_t>{}, std::optional<std::uint64_t>{99}}) {
    const End a = resampled(seed), b = resampled(seed);
    CHECK(a.cube == b.cube);
    CHECK(a.hand == b.hand);
    CHECK(a.steps == b.steps);
    CHECK(a.held == b.held);
  }
  // Reseeded with its own seed, every draw comes out as it was: the episode the uninterrupted run went on with, up
  // to what a restore cannot bring back (MuJoCo's positions computed before the last step: under a millimetre).
  const End own = resampled(env_seed + 7);
  CHECK(own.steps == 9 * 16);
  CHECK((own.cube - uninterrupted).norm() < 1e-3);
}

TEST_CASE("experiments: correction by resampling on the embedded world's episodes", "[eval][experiments]") {
  EvalConfig c;
  c.run.out = test::fresh_temp_dir("experiments", "correction");
  // Of the demo's episodes: four the oracle sees fail (a miss no seed repairs, a drop, a miss from the bowl, the
  // bimanual task's right arm), one that grasps, one drawer task.
  const std::vector<EpisodeId> set{{"PickLimeToPlate", 500, 7},         {"PickLimeToPlate", 500, 8},
                                   {"PickLimeFromBowlToPlate", 500, 7}, {"PutCubeInDrawer", 500, 7},
                                   {"PickCubeToPlate", 500, 0},         {"OpenDrawer", 500, 0}};
  auto run = run_correction(c, set);
  REQUIRE(run);
  CHECK(run->episodes == 5);
  CHECK(run->skipped_tasks == 1);  // the drawer tasks grasp nothing
  REQUIRE(run->lines.size() == 4);
  CHECK(run->lines[0].id.name() == "PickLimeToPlate:500:7");
  CHECK_FALSE(run->lines[0].corrected());
  CHECK(run->lines[3].id.task == "PutCubeInDrawer");
  for (const auto& l : run->lines) {
    CAPTURE(l.id.name(), l.failure, l.failed_chunk);
    // What the oracle saw is something the stand-in drew for that grasp, never "none".
    CHECK((l.failure == "missed_grasp" || l.failure == "wrong_object" || l.failure == "premature_release"));
    CHECK(l.failed_at_step < l.budget_steps);
    REQUIRE(l.attempts.size() == 3);
    std::set<std::uint64_t> seeds;
    for (const auto& a : l.attempts) {
      seeds.insert(a.seed);
      CHECK(a.steps > l.failed_at_step);
      CHECK(a.steps <= l.budget_steps);  // the original budget, never more
      if (!a.succeeded) CHECK(a.steps == l.budget_steps);
    }
    CHECK(seeds.size() == 3);
  }
  // The file holds the lines, and the same episode run again gives the same line.
  auto read = read_correction(run->path);
  REQUIRE(read);
  REQUIRE(read->size() == run->lines.size());
  for (std::size_t i = 0; i < read->size(); ++i) CHECK(to_json((*read)[i]) == to_json(run->lines[i]));
  auto again = run_correction(c, {set[1]});
  REQUIRE(again);
  REQUIRE(again->lines.size() == 1);
  CHECK(to_json(again->lines[0]) == to_json(run->lines[1]));
  // Neither a tautology nor impossible: the stand-in's fresh draws repair some failures and not others.
  const Bootstrap cr = correction_rate(run->lines);
  CHECK(cr.mean > 0.0);
  CHECK(cr.mean < 1.0);
  std::filesystem::remove_all(c.run.out);
}

TEST_CASE("experiments: correction on a policy server or a simulator service is refused, saying so",
          "[eval][experiments]") {
  EvalConfig c;
  c.policy.kind = PolicyKind::http_npz;
  auto run = run_correction(c, {{"PickCubeToPlate", 500, 0}});
  REQUIRE_FALSE(run);
  CHECK_THAT(run.error().message, Catch::Contains("runs the scripted policy on the embedded world"));
  EvalConfig d;
  CorrectionOptions options;
  options.attempts = 0;
  auto none = run_correction(d, {{"PickCubeToPlate", 500, 0}}, options);
  REQUIRE_FALSE(none);
  CHECK_THAT(none.error().message, Catch::Contains("--attempts 0"));
}
