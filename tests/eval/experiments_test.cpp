// The paper's Section 3.1 on the embedded world: the grasp-failure oracle's rule, CR recomputed by hand, the lines'
// format, restore-and-resample against a fresh run from the same state, and a whole experiment on real episodes.
#include <algorithm>
#include <catch2/catch.hpp>
#include <filesystem>
#include <fstream>
#include <map>
#include <optional>
#include <set>

#include "policy/python_server.hpp"
#include "simservice/fake_service.hpp"
#include "spotter/backends/policy/scripted_tabletop_policy.hpp"
#include "spotter/backends/sim/tabletop_world.hpp"
#include "spotter/backends/simservice/world_server.hpp"
#include "spotter/codec/json.hpp"
#include "spotter/eval/experiments.hpp"
#include "spotter/eval/report.hpp"
#include "spotter/eval/results.hpp"
#include "spotter/eval/run.hpp"
#include "spotter/io/read_file.hpp"
#include "spotter/runtime/clock.hpp"
#include "spotter/runtime/run.hpp"
#include "spotter/transport/http.hpp"
#include "temp_dir.hpp"
#include "vlm/loopback_server.hpp"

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

TEST_CASE("experiments: a grasp still closing at a chunk's end is decided at the next one", "[eval][experiments]") {
  ChunkGrasp closing;
  closing.closest_m = 0.02;
  closing.aperture_change_mm = 30;
  closing.fingers_moving = true;
  ChunkGrasp held;
  held.held_at_end = true;
  ChunkGrasp empty;  // nothing near, nothing moving, nothing held
  GraspOracle a;
  CHECK_FALSE(a.failed_after(closing));
  CHECK(a.pending);
  CHECK_FALSE(a.failed_after(held));  // it took hold across the boundary
  CHECK_FALSE(a.pending);
  GraspOracle b;
  CHECK_FALSE(b.failed_after(closing));
  CHECK(b.failed_after(empty));  // the attempt of the chunk before, and still nothing in the hand
  CHECK_FALSE(b.failed_after(empty));
  GraspOracle c;
  ChunkGrasp settled = closing;
  settled.fingers_moving = false;
  CHECK(c.failed_after(settled));  // closed on nothing within the chunk: failed at once
  ChunkGrasp far = closing;
  far.closest_m = 0.3;
  CHECK_FALSE(GraspOracle{}.failed_after(far));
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
  CHECK(run->lines[0].failure == "missed_grasp");  // the draw of the approach that failed
  CHECK_FALSE(run->lines[0].corrected());
  CHECK(run->lines[3].id.task == "PutCubeInDrawer");
  std::set<std::uint64_t> every_seed;  // three tasks' episode 7: their attempts are keyed by the task too
  for (const auto& l : run->lines) {
    CAPTURE(l.id.name(), l.failure, l.failed_chunk);
    CHECK((l.failure == "missed_grasp" || l.failure == "wrong_object" || l.failure == "premature_release" ||
           l.failure == "none"));
    CHECK(l.failed_at_step < l.budget_steps);
    REQUIRE(l.attempts.size() == 3);
    std::set<std::uint64_t> seeds;
    for (const auto& a : l.attempts) {
      seeds.insert(a.seed);
      every_seed.insert(a.seed);
      CHECK(a.steps > l.failed_at_step);
      CHECK(a.steps <= l.budget_steps);  // the original budget, never more
      if (!a.succeeded) CHECK(a.steps == l.budget_steps);
    }
    CHECK(seeds.size() == 3);
  }
  CHECK(every_seed.size() == 3 * run->lines.size());
  // The file holds the lines, and the same episode run again gives the same line.
  auto read = read_correction(run->path);
  REQUIRE(read);
  REQUIRE(read->size() == run->lines.size());
  for (std::size_t i = 0; i < read->size(); ++i) CHECK(to_json((*read)[i]) == to_json(run->lines[i]));
  // The same episodes again give the same lines: a one-arm one, and the bimanual task (its two scripts copied).
  auto again = run_correction(c, {set[1], set[3]});
  REQUIRE(again);
  REQUIRE(again->lines.size() == 2);
  CHECK(to_json(again->lines[0]) == to_json(run->lines[1]));
  CHECK(to_json(again->lines[1]) == to_json(run->lines[3]));
  // Neither a tautology nor impossible: the stand-in's fresh draws repair some failures and not others.
  const Bootstrap cr = correction_rate(run->lines);
  CHECK(cr.mean > 0.0);
  CHECK(cr.mean < 1.0);
  std::filesystem::remove_all(c.run.out);
}

namespace {

/// The metadata of every request the NPZ fixture's mode accepted, in arrival order (its inspection port).
std::vector<json::Value> requests_seen(const test::PythonServer& server, const std::string& mode) {
  asio::io_context context;
  RealClock clock(context);
  transport::HttpClient http(context.get_executor());
  transport::HttpRequest request;
  request.method = "GET";
  request.url = server.http("/" + mode + "/requests");
  request.timeout = std::chrono::seconds(10);
  auto response = run_to_completion(clock, http.send(std::move(request)));
  REQUIRE(response);
  REQUIRE(*response);
  REQUIRE((*response)->status == 200);
  auto list = json::parse((*response)->body);
  REQUIRE(list);
  REQUIRE(list->is_array());
  return list->array();
}

EvalConfig npz_experiment(const test::PythonServer& server, const std::string& mode, const std::string& name) {
  EvalConfig c;
  c.run.out = test::fresh_temp_dir("experiments", name);
  c.policy.kind = PolicyKind::http_npz;
  c.policy.url = server.http("/" + mode);
  c.policy.num_queries = 2;
  c.episode.budget_factor = 0.2;  // 60 steps: four chunks of 16
  return c;
}

}  // namespace

namespace {
int images_in(const std::string& body) {
  int n = 0;
  constexpr std::string_view part = R"("type":"image_url")";
  for (auto at = body.find(part); at != std::string::npos; at = body.find(part, at + part.size())) ++n;
  return n;
}

/// TEST DOUBLE of a chat-completions server judging grasps: candidate k (named in the prompt) gets p = k / 10,
/// and a prompt naming `odd` gets `odd_reply` instead.
testing::ServerReply grasp_double(const testing::ServerRequest& r, std::vector<std::string>& bodies,
                                  const std::string& odd, const std::string& odd_reply) {
  testing::ServerReply reply;
  if (r.target != "/v1/chat/completions") {
    reply.status = 404;
    return reply;
  }
  bodies.push_back(r.body);
  std::string content = "{\"p_grasp\": 0.0}";
  for (int k = 1; k <= 9; ++k)
    if (r.body.find(fmt::format("candidate motion {} of", k)) != std::string::npos)
      content = fmt::format("```json\n{{\"p_grasp\": {}}}\n```", k / 10.0);
  if (!odd.empty() && r.body.find(odd) != std::string::npos) content = odd_reply;
  reply.body = R"({"choices":[{"index":0,"message":{"role":"assistant","content":)";
  append_json_string(reply.body, content);
  reply.body += R"(},"finish_reason":"stop"}],"usage":{"prompt_tokens":900,"completion_tokens":9}})";
  return reply;
}
}  // namespace

TEST_CASE("experiments: correction over an HTTP + NPZ server, with language feedback in its instruction",
          "[eval][experiments][policy]") {
  // The fixture's actions close the gripper and barely move: with a reach of 0.5 m the oracle sees its first
  // chunk's grasp fail, and no attempt lifts anything (only the plumbing can be checked: seeds, text, budget).
  test::PythonServer server("npz_policy_server.py");
  EvalConfig c = npz_experiment(server, "ok", "npz-correction");
  CorrectionOptions options;
  options.attempts = 2;
  options.near_m = 0.5;
  options.language_feedback = true;
  const EpisodeId id{"PickLimeToPlate", 500, 1};
  auto run = run_correction(c, {id, {"OpenDrawer", 500, 0}, {"PutCubeInDrawer", 500, 0}}, options);
  if (!run) FAIL(run.error().message);
  CHECK(run->skipped_tasks == 1);
  CHECK(run->skipped_two_arm == 1);  // a server's 7-D chunks drive one arm
  REQUIRE(run->lines.size() == 1);
  const CorrectionLine& line = run->lines[0];
  CHECK(line.failed_chunk == 1);
  CHECK(line.failure.empty());  // a server's draws are its own
  CHECK(line.seen == "missed");
  CHECK_THAT(line.feedback, Catch::StartsWith("The last grasp closed the gripper without the lime in it"));
  REQUIRE(line.attempts.size() == 2);
  for (const auto& a : line.attempts) {
    CHECK_FALSE(a.lifted);
    CHECK(a.steps == line.budget_steps);
  }
  const auto seen = requests_seen(server, "ok");
  // The policy alone: the evaluation's seeds (the scene's seed, K = 2 per request) and the task's instruction.
  // Then each attempt from the restored state: its own seed, K per request, and the instruction with the words.
  const std::string instruction = sim::find_task(id.task)->instruction;
  const std::uint64_t scene = sim::environment_seed(id.seed, id.episode);
  const std::int64_t chunks_per_attempt = (line.budget_steps - line.failed_at_step + 15) / 16;
  REQUIRE(seen.size() == static_cast<std::size_t>(1 + 2 * chunks_per_attempt));
  for (const auto& request : seen) {
    CHECK(request.find("num_queries")->number() == 2);
    CHECK_FALSE(request.find("return_future_images")->boolean());
  }
  CHECK(seen[0].find("seed")->number() == static_cast<double>(scene));
  CHECK(seen[0].find("task_description")->string() == instruction);
  for (int k = 0; k < 2; ++k)
    for (std::int64_t n = 0; n < chunks_per_attempt; ++n) {
      const json::Value& request = seen[static_cast<std::size_t>(1 + k * chunks_per_attempt + n)];
      CAPTURE(k, n);
      CHECK(request.find("seed")->number() ==
            static_cast<double>(line.attempts[static_cast<std::size_t>(k)].seed + 2 * static_cast<std::uint64_t>(n)));
      CHECK(request.find("task_description")->string() == instruction + " " + line.feedback);
    }
  // The same over `spotter serve-world`'s protocol, the observations from the service: the same line.
  simservice::WorldServerOptions served;
  auto world_server = simservice::WorldServer::start(served);
  REQUIRE(world_server.has_value());
  EvalConfig remote = c;
  remote.world.kind = WorldKind::remote;
  remote.world.url = (*world_server)->url();
  remote.world.oracle_url = (*world_server)->oracle_url();
  remote.world.image_px = c.world.image_px;
  auto over_protocol = run_correction(remote, {id}, options);
  if (!over_protocol) FAIL(over_protocol.error().message);
  REQUIRE(over_protocol->lines.size() == 1);
  CHECK(to_json(over_protocol->lines[0]) == to_json(line));
  // Read back with its two new fields; resampling alone writes no words.
  auto read = read_correction(run->path);
  REQUIRE(read);
  REQUIRE(read->size() == 1);
  CHECK(to_json(read->front()) == to_json(line));
  CHECK_THAT(render_correction(*read), Catch::Contains("Correction by language feedback"));
  CHECK_THAT(render_correction(*read), Catch::Contains("per failure the oracle saw: missed 0/1"));
  options.language_feedback = false;
  auto resampled = run_correction(c, {id}, options);
  REQUIRE(resampled);
  REQUIRE(resampled->lines.size() == 1);
  CHECK(resampled->lines[0].feedback.empty());
  CHECK(requests_seen(server, "ok").back().find("task_description")->string() == instruction);
  // The stand-in reads no instruction: language feedback on it is refused, and so are bad attempts.
  EvalConfig scripted;
  auto refused = run_correction(
      scripted, {id}, options.language_feedback ? options : [&] {
        CorrectionOptions o = options;
        o.language_feedback = true;
        return o;
      }());
  REQUIRE_FALSE(refused);
  CHECK_THAT(refused.error().message, Catch::Contains("the scripted stand-in reads no instruction"));
  CorrectionOptions none;
  none.attempts = 0;
  auto zero = run_correction(scripted, {id}, none);
  REQUIRE_FALSE(zero);
  CHECK_THAT(zero.error().message, Catch::Contains("--attempts 0"));
  std::filesystem::remove_all(c.run.out);
}

TEST_CASE("experiments: a ranking over an HTTP + NPZ server scores its candidates by its values and futures",
          "[eval][experiments][policy]") {
  test::PythonServer server("npz_policy_server.py");
  EvalConfig c = npz_experiment(server, "meta", "npz-ranking");
  RankingOptions options;
  options.candidates = 4;
  options.near_m = 0.5;
  // The defaults with an HTTP + NPZ server: random, reach and the server's values; no scorer asks for futures.
  auto run = run_ranking(c, {{"PickLimeToPlate", 500, 1}}, options);
  if (!run) FAIL(run.error().message);
  REQUIRE(run->scorers == std::vector<std::string>{"random", "no-network reach", "policy value"});
  REQUIRE(run->states.size() == 1);  // the first chunk's failed grasp; the fixture never grasps
  CHECK(run->states[0].regime == Regime::post_failure);
  const std::vector<double> values{-1.5, -0.5, -0.5, -1.5};  // the fixture's: -|k - 1.5|
  for (std::size_t k = 0; k < 4; ++k) CHECK(run->states[0].candidates[k].scores[2] == values[k]);
  for (const auto& request : requests_seen(server, "meta"))
    CHECK_FALSE(request.find("return_future_images")->boolean());
  // Consistency-Consensus and the VLM judge ask for the imagined frames. Candidate k imagines a frame of bytes 20 k,
  // whose mean is 30: minus the mean squared distance from it, in [0, 1] units. The VLM judge is shown the camera
  // at the failed chunk's start and at the state, and that one frame.
  std::vector<std::string> bodies;
  const std::string none;
  testing::LoopbackServer vlm_server(
      [&](const testing::ServerRequest& r) { return grasp_double(r, bodies, none, none); });
  c.supervisor.vlm.urls = {vlm_server.url()};
  c.supervisor.vlm.model = "judge-double";
  auto vlm = vlm_grasp_scorer(c.supervisor.vlm);
  REQUIRE(vlm);
  options.scorers = {any_scorer(PolicyValueScorer{}), any_scorer(ConsistencyConsensusScorer{}), *vlm};
  const std::size_t before = requests_seen(server, "meta").size();
  auto judged = run_ranking(c, {{"PickLimeToPlate", 500, 1}}, options);
  if (!judged) FAIL(judged.error().message);
  REQUIRE(judged->scorers == std::vector<std::string>{"policy value", "consistency-consensus", "vlm grasp"});
  REQUIRE(judged->states.size() == 1);
  const RankingState& state = judged->states[0];
  REQUIRE(state.candidates.size() == 4);
  const double far = -(30.0 / 255) * (30.0 / 255), near = -(10.0 / 255) * (10.0 / 255);
  const std::vector<double> consensus{far, near, near, far};
  for (std::size_t k = 0; k < 4; ++k) {
    CAPTURE(k);
    CHECK_FALSE(state.candidates[k].grasped);
    CHECK(state.candidates[k].seed == state.candidates[0].seed + k);  // the server's seeds, one request
    CHECK(state.candidates[k].scores[0] == values[k]);
    CHECK(state.candidates[k].scores[1] == Approx(consensus[k]).epsilon(1e-12));
    CHECK(state.candidates[k].scores[2] == (k + 1) / 10.0);
  }
  REQUIRE(bodies.size() == 4);  // one VLM request per candidate
  for (const auto& body : bodies) CHECK(images_in(body) == 3);
  // One request of K = 4 with the futures asked, at the state, among the rollout's K = 2 requests.
  const auto seen = requests_seen(server, "meta");
  int asked = 0;
  for (std::size_t i = before; i < seen.size(); ++i)
    if (seen[i].find("num_queries")->number() == 4) {
      ++asked;
      CHECK(seen[i].find("return_future_images")->boolean());
      CHECK(seen[i].find("seed")->number() == static_cast<double>(state.candidates[0].seed));
    } else {
      CHECK(seen[i].find("num_queries")->number() == 2);
      CHECK_FALSE(seen[i].find("return_future_images")->boolean());
    }
  CHECK(asked == 1);
  // More candidates than one request draws are refused before any episode.
  options.candidates = 33;
  auto refused = run_ranking(c, {{"PickLimeToPlate", 500, 1}}, options);
  REQUIRE_FALSE(refused);
  CHECK_THAT(refused.error().message, Catch::Contains("at most 32 per request"));
  std::filesystem::remove_all(c.run.out);
}

TEST_CASE("experiments: a policy server on a service that is not spotter's, through its oracle's grasp method",
          "[eval][experiments][policy][remote]") {
  // python/spotter_sim_server.py with its FakeEnv (a point gripper and a cube, the robosuite server's protocol
  // layer): its oracle port serves the task object's grasp, not the stand-in's state.
  test::FakeService service;
  test::PythonServer policy("npz_policy_server.py");
  EvalConfig c = npz_experiment(policy, "ok", "fake-service");
  c.world.kind = WorldKind::remote;
  c.world.url = service.url;
  c.world.oracle_url = service.oracle_url;
  c.policy.cameras = {"front", "front", "wrist"};
  CorrectionOptions options;
  options.attempts = 2;
  options.near_m = 0.5;
  auto run = run_correction(c, {{"FakeLift", 500, 1}, {"FakeReach", 500, 1}}, options);
  if (!run) FAIL(run.error().message);
  CHECK(run->skipped_tasks == 1);  // FakeReach lists no object
  REQUIRE(run->lines.size() == 1);
  CHECK(run->lines[0].id.task == "FakeLift");
  CHECK(run->lines[0].seen == "missed");
  const CorrectionLine& line = run->lines[0];
  CHECK(line.attempts.size() == 2);
  // One request for the failed chunk, then one per chunk of each attempt to the budget.
  const std::int64_t chunks_per_attempt = (line.budget_steps - line.failed_at_step + 15) / 16;
  CHECK(requests_seen(policy, "ok").size() == static_cast<std::size_t>(line.failed_chunk + 2 * chunks_per_attempt));
  // The scripted stand-in cannot run there: it reads a state only serve-world serves.
  EvalConfig scripted = c;
  scripted.policy = PolicySettings{};
  auto refused = run_correction(scripted, {{"FakeLift", 500, 1}}, options);
  REQUIRE_FALSE(refused);
  CHECK_THAT(refused.error().message, Catch::Contains("does not serve the scripted stand-in's state"));
  std::filesystem::remove_all(c.run.out);
}

TEST_CASE("experiments: an openpi server is asked once per candidate, with no seeds to send",
          "[eval][experiments][policy]") {
  test::PythonServer server("openpi_server.py");
  EvalConfig c;
  c.run.out = test::fresh_temp_dir("experiments", "openpi");
  c.policy.kind = PolicyKind::openpi;
  c.policy.url = server.ws("/libero/ok");
  c.policy.layout = "libero";
  c.policy.cameras = {"left", "wrist"};
  c.policy.execute_steps = 5;
  c.episode.budget_factor = 0.2;
  RankingOptions options;
  options.candidates = 3;
  options.near_m = 0.5;
  auto run = run_ranking(c, {{"PickLimeToPlate", 500, 1}}, options);
  if (!run) FAIL(run.error().message);
  // Random and reach: an openpi server returns neither values nor imagined futures.
  REQUIRE(run->scorers == std::vector<std::string>{"random", "no-network reach"});
  REQUIRE_FALSE(run->states.empty());
  for (const auto& state : run->states) {
    REQUIRE(state.candidates.size() == 3);
    CHECK(state.candidates[1].seed == state.candidates[0].seed + 1);  // the harness's labels, one call each
  }
  CorrectionOptions correction;
  correction.attempts = 2;
  correction.near_m = 0.5;
  correction.language_feedback = true;  // openpi's prompt is free text
  auto corrected = run_correction(c, {{"PickLimeToPlate", 500, 1}}, correction);
  if (!corrected) FAIL(corrected.error().message);
  REQUIRE(corrected->lines.size() == 1);
  CHECK_FALSE(corrected->lines[0].feedback.empty());
  CHECK(corrected->lines[0].attempts.size() == 2);
  std::filesystem::remove_all(c.run.out);
}

TEST_CASE("experiments: over spotter serve-world's protocol, the same lines as in-process",
          "[eval][experiments][remote]") {
  simservice::WorldServerOptions served;
  served.max_sessions = 2;
  auto server = simservice::WorldServer::start(served);
  REQUIRE(server.has_value());
  EvalConfig local;
  local.run.out = test::fresh_temp_dir("experiments", "local");
  EvalConfig remote = local;
  remote.run.out = test::fresh_temp_dir("experiments", "remote");
  remote.world.kind = WorldKind::remote;
  remote.world.url = (*server)->url();
  remote.world.oracle_url = (*server)->oracle_url();
  // Two one-arm failures (a miss no seed repairs, a drop), a miss from the bowl; the bimanual task is left out on
  // the service (its protocol drives one arm), the drawer task everywhere.
  const std::vector<EpisodeId> set{{"PickLimeToPlate", 500, 7},
                                   {"PickLimeToPlate", 500, 8},
                                   {"PickLimeFromBowlToPlate", 500, 7},
                                   {"PutCubeInDrawer", 500, 7},
                                   {"OpenDrawer", 500, 0}};
  auto in_process = run_correction(local, set);
  auto over_protocol = run_correction(remote, set);
  REQUIRE(in_process);
  if (!over_protocol) FAIL(over_protocol.error().message);
  CHECK(over_protocol->skipped_two_arm == 1);
  CHECK(over_protocol->skipped_tasks == 1);
  std::vector<std::string> expected;
  for (const auto& l : in_process->lines)
    if (l.id.task != "PutCubeInDrawer") expected.push_back(to_json(l));
  REQUIRE(expected.size() == 3);
  std::vector<std::string> got;
  for (const auto& l : over_protocol->lines) got.push_back(to_json(l));
  CHECK(got == expected);
  // The ranking too, with the scorer that looks at the left camera (its image and depth through the protocol).
  const std::vector<EpisodeId> one{{"PickLimeToPlate", 500, 7}, {"PutCubeInDrawer", 500, 0}};
  auto ranked_here = run_ranking(local, {one[0]});
  auto ranked_there = run_ranking(remote, one);
  REQUIRE(ranked_here);
  if (!ranked_there) FAIL(ranked_there.error().message);
  CHECK(ranked_there->skipped_two_arm == 1);
  REQUIRE(ranked_here->states.size() == ranked_there->states.size());
  CHECK_FALSE(ranked_here->states.empty());
  for (std::size_t i = 0; i < ranked_here->states.size(); ++i)
    CHECK(to_json(ranked_there->states[i], ranked_there->scorers) ==
          to_json(ranked_here->states[i], ranked_here->scorers));
  // A budget whose snapshots a session could not hold is refused before the episode, naming the limit.
  remote.episode.budget_factor = 10;
  auto too_long = run_correction(remote, {set[0]});
  REQUIRE_FALSE(too_long);
  CHECK_THAT(too_long.error().message, Catch::Contains("more than the 64 a simulator service keeps per session"));
  std::filesystem::remove_all(local.run.out);
  std::filesystem::remove_all(remote.run.out);
}

// ---- judging a correction ---------------------------------------------------------------------------------------

namespace {
RankingState state_of(Regime regime, std::vector<std::pair<bool, double>> candidates) {
  RankingState s;
  s.id = {"PickCubeToPlate", 500, 0};
  s.regime = regime;
  std::uint64_t seed = 0;
  for (const auto& [grasped, score] : candidates) s.candidates.push_back({++seed, grasped, {score}});
  return s;
}
}  // namespace

TEST_CASE("experiments: pairwise accuracy counts every (successful, failed) pair of a state, ties 1/2",
          "[eval][experiments]") {
  // Pairs: 0.9 > 0.5, 0.9 > 0.1, 0.5 = 0.5 (1/2), 0.5 > 0.1: 3.5 of 4.
  const RankingState a = state_of(Regime::normal, {{true, 0.9}, {true, 0.5}, {false, 0.5}, {false, 0.1}});
  const RankingState all_good = state_of(Regime::normal, {{true, 0.1}, {true, 0.2}});  // unusable
  // One pair, ranked wrong: 0 of 1.
  const RankingState b = state_of(Regime::normal, {{true, 0.2}, {false, 0.3}});
  const RankingState post = state_of(Regime::post_failure, {{true, 0.0}, {false, 1.0}});
  CHECK(usable(a));
  CHECK_FALSE(usable(all_good));
  const std::vector<RankingState> states{a, all_good, b, post};
  const ScorerAccuracy normal = pairwise_accuracy(states, 0, Regime::normal, "s");
  CHECK(normal.states == 3);
  CHECK(normal.usable == 2);
  CHECK(normal.pairs == 5);
  CHECK(normal.accuracy == Approx(3.5 / 5));  // pooled over pairs, not averaged over states
  CHECK(normal.interval.low <= normal.accuracy);
  CHECK(normal.interval.high >= normal.accuracy);
  const ScorerAccuracy after = pairwise_accuracy(states, 0, Regime::post_failure, "s");
  CHECK(after.pairs == 1);
  CHECK(after.accuracy == 0.0);
  CHECK(pairwise_accuracy({all_good}, 0, Regime::normal).pairs == 0);
}

namespace {
Image grey_image(int width, int height, std::uint8_t level) {
  auto bytes = std::make_shared<std::uint8_t[]>(static_cast<std::size_t>(width * height * 3));
  std::fill(bytes.get(), bytes.get() + width * height * 3, level);
  return Image{width, height, bytes};
}
}  // namespace

TEST_CASE("experiments: the value-head and Consistency-Consensus scorers, by hand, and without a server",
          "[eval][experiments]") {
  StateView v;
  v.candidates.resize(3);
  // Without a server's values and futures (the scripted stand-in has neither), both refuse, saying why.
  auto no_values = PolicyValueScorer{}.score(v);
  REQUIRE_FALSE(no_values);
  CHECK_THAT(no_values.error().message, Catch::Contains("the policy returned no values"));
  auto no_futures = ConsistencyConsensusScorer{}.score(v);
  REQUIRE_FALSE(no_futures);
  CHECK_THAT(no_futures.error().message, Catch::Contains("the policy imagined no futures"));
  v.values = {0.2, -1.5, 0.7};
  auto values = PolicyValueScorer{}.score(v);
  REQUIRE(values);
  CHECK(*values == std::vector<double>{0.2, -1.5, 0.7});
  // Two candidates imagine black, one white (one frame of 2 x 1 pixels each): the mean is 1/3 in every byte, so
  // the black ones are (1/3)^2 away and the white one (2/3)^2.
  v.futures = {{grey_image(2, 1, 0)}, {grey_image(2, 1, 0)}, {grey_image(2, 1, 255)}};
  auto agreement = ConsistencyConsensusScorer{}.score(v);
  REQUIRE(agreement);
  REQUIRE(agreement->size() == 3);
  CHECK((*agreement)[0] == Approx(-1.0 / 9.0));
  CHECK((*agreement)[1] == Approx(-1.0 / 9.0));
  CHECK((*agreement)[2] == Approx(-4.0 / 9.0));
  // Frames of different sizes, or a candidate without a future, are the server's error, named.
  v.futures[1] = {grey_image(1, 1, 0)};
  auto mismatched = ConsistencyConsensusScorer{}.score(v);
  REQUIRE_FALSE(mismatched);
  CHECK_THAT(mismatched.error().message, Catch::Contains("imagined frame 0 differs in size"));
  v.futures.pop_back();
  CHECK_FALSE(ConsistencyConsensusScorer{}.score(v));
  v.values.pop_back();
  CHECK_FALSE(PolicyValueScorer{}.score(v));
  // Both plug into the ranking as any scorer does.
  const AnyCandidateScorer any = any_scorer(ConsistencyConsensusScorer{});
  CHECK(any.name == "consistency-consensus");
  CHECK_FALSE(any.needs_images);
}

TEST_CASE("experiments: the VLM grasp scorer asks once per candidate, from images only", "[eval][experiments][vlm]") {
  std::vector<std::string> bodies;
  std::string odd, odd_reply;
  testing::LoopbackServer server(
      [&](const testing::ServerRequest& r) { return grasp_double(r, bodies, odd, odd_reply); });
  VlmSettings v;
  v.urls = {server.url()};
  v.model = "judge-double";
  v.max_images = 4;
  auto scorer = vlm_grasp_scorer(v);
  REQUIRE(scorer);
  CHECK(scorer->name == "vlm grasp");
  CHECK(scorer->needs_images);
  CHECK(scorer->needs_before);
  StateView view;
  view.instruction = "pick up the green lime and place it on the white plate";
  view.candidates.resize(3);
  view.arms.resize(1);
  view.arms[0].aperture_mm = 61.5;  // telemetry a deployment has, which this scorer must not be shown
  // Without imagined futures there is nothing to judge: refused, and no request is sent.
  auto none = scorer->score(view);
  REQUIRE_FALSE(none);
  CHECK_THAT(none.error().message, Catch::Contains("the policy imagined no futures"));
  CHECK(bodies.empty());
  view.before = {grey_image(4, 4, 10), grey_image(4, 4, 20)};
  for (int k = 0; k < 3; ++k)
    view.futures.push_back({grey_image(4, 4, 100), grey_image(4, 4, 110), grey_image(4, 4, 120)});
  auto scores = scorer->score(view);
  if (!scores) FAIL(scores.error().message);
  CHECK(*scores == std::vector<double>{0.1, 0.2, 0.3});
  REQUIRE(bodies.size() == 3);  // exactly one request per candidate
  for (const auto& body : bodies) {
    CHECK(images_in(body) == 4);  // the two before, then the last two of three imagined frames: the server's 4
    CHECK_THAT(body, Catch::Contains(view.instruction));
    CHECK_THAT(body, Catch::Contains(R"("model":"judge-double")"));
    CHECK_THAT(body, Catch::Contains("grasp_likelihood"));
    CHECK_THAT(body, !Catch::Contains("61.5") && !Catch::Contains("aperture") && !Catch::Contains("lesson"));
  }
  // A reply that is not the object, or a p outside [0, 1], is an error naming the candidate.
  odd = "candidate motion 2 of";
  for (const std::string reply : {"I think it will grasp", "{\"p_grasp\": 1.5}", "{\"p\": 0.5}"}) {
    CAPTURE(reply);
    odd_reply = reply;
    auto wrong = scorer->score(view);
    REQUIRE_FALSE(wrong);
    CHECK_THAT(wrong.error().message, Catch::Contains("candidate 1: the VLM's reply is not {\"p_grasp\""));
  }
  // Settings without a server are refused before any episode.
  VlmSettings empty;
  auto no_server = vlm_grasp_scorer(empty);
  REQUIRE_FALSE(no_server);
  CHECK_THAT(no_server.error().message, Catch::Contains("needs supervisor.urls"));
}

TEST_CASE("experiments: the random scorer lands at 0.5 within its interval", "[eval][experiments]") {
  // 300 states of 8 candidates, half of them grasping: the labels are fixed, the scores random.
  RandomScorer random;
  StateView view;
  view.candidates.resize(8);
  std::vector<RankingState> states;
  for (int s = 0; s < 300; ++s) {
    view.key = static_cast<std::uint64_t>(s) * 7919;
    const std::vector<double> scores = random.score(view);
    CHECK(scores == random.score(view));  // a state's draws, whatever was scored before
    RankingState state;
    for (int k = 0; k < 8; ++k)
      state.candidates.push_back({0, (k + s) % 2 == 0, {scores[static_cast<std::size_t>(k)]}});
    states.push_back(state);
  }
  const ScorerAccuracy a = pairwise_accuracy(states, 0, Regime::normal, "random");
  CAPTURE(a.accuracy, a.interval.low, a.interval.high);
  CHECK(a.pairs == 300 * 16);
  CHECK(a.interval.low <= 0.5);
  CHECK(a.interval.high >= 0.5);
  CHECK(a.interval.high - a.interval.low < 0.05);
}

TEST_CASE("experiments: candidates from saved states, scored before they run, read back as written",
          "[eval][experiments]") {
  EvalConfig c;
  c.run.out = test::fresh_temp_dir("experiments", "ranking");
  // A miss the oracle sees (post-failure states), and episodes that grasp (normal states).
  const std::vector<EpisodeId> set{{"PickLimeToPlate", 500, 7},
                                   {"PickCubeToPlate", 500, 0},
                                   {"PickCubeToPlate", 500, 1},
                                   {"PutCubeInDrawer", 500, 0},
                                   {"OpenDrawer", 500, 0}};
  auto run = run_ranking(c, set);
  REQUIRE(run);
  CHECK(run->episodes == 4);
  REQUIRE(run->scorers == std::vector<std::string>{"random", "no-network reach"});
  int normal = 0, post = 0;
  std::map<std::string, int> normal_per_episode;
  for (const auto& s : run->states) {
    CAPTURE(s.id.name(), to_string(s.regime), s.step);
    REQUIRE(s.candidates.size() == 8);
    std::set<std::uint64_t> seeds;
    for (const auto& cand : s.candidates) {
      seeds.insert(cand.seed);
      REQUIRE(cand.scores.size() == 2);
      CHECK(cand.scores[0] >= 0.0);
      CHECK(cand.scores[0] < 1.0);
    }
    CHECK(seeds.size() == 8);
    (s.regime == Regime::normal ? normal : post) += 1;
    if (s.regime == Regime::normal) ++normal_per_episode[s.id.name()];
  }
  CHECK(normal > 0);
  CHECK(post > 0);
  // The labels are real outcomes: some normal state's candidates hold both.
  CHECK(std::any_of(run->states.begin(), run->states.end(),
                    [](const RankingState& s) { return s.regime == Regime::normal && usable(s); }));
  for (const auto& [episode, n] : normal_per_episode) CHECK(n == 1);  // at most once per episode
  auto back = read_ranking(run->path);
  REQUIRE(back);
  CHECK(back->scorers == run->scorers);
  REQUIRE(back->states.size() == run->states.size());
  for (std::size_t i = 0; i < back->states.size(); ++i)
    for (std::size_t k = 0; k < back->states[i].candidates.size(); ++k) {
      CHECK(back->states[i].candidates[k].scores == run->states[i].candidates[k].scores);  // every bit
      CHECK(back->states[i].candidates[k].grasped == run->states[i].candidates[k].grasped);
    }
  CHECK_THAT(render_ranking(*run), Catch::Contains("no-network reach"));
  std::filesystem::remove_all(c.run.out);
}

TEST_CASE("experiments: the reach scorer aims at the object the instruction names for the carrying arm",
          "[eval][experiments]") {
  // A camera at the origin looking along +z, the object's colour (red) at the image's centre 1 m away.
  StateView v;
  v.instruction =
      "hold the drawer open by its yellow handle with the left arm and put the red cube in it with the "
      "right arm";
  v.carrier = 1;
  const int px = 21;
  auto rgb = std::shared_ptr<std::uint8_t[]>(new std::uint8_t[px * px * 3]());
  auto depth = std::shared_ptr<float[]>(new float[px * px]);
  for (int i = 0; i < px * px; ++i) depth[i] = 1.0f;
  for (int r = 8; r <= 12; ++r)
    for (int col = 8; col <= 12; ++col) rgb[(r * px + col) * 3] = 220;  // red
  for (int col = 0; col < 4; ++col)                                     // yellow, the left arm's handle
    for (int r = 9; r <= 11; ++r) rgb[(r * px + col) * 3] = 230, rgb[(r * px + col) * 3 + 1] = 210;
  v.left = Image{px, px, rgb};
  v.left_depth = DepthImage{px, px, depth};
  v.left_camera.width = v.left_camera.height = px;
  v.left_camera.intrinsics << 10, 0, 10, 0, 10, 10, 0, 0, 1;  // the centre pixel (10, 10) is the optical axis
  ArmState left, right;
  right.ee_pose.translation() = Eigen::Vector3d(0, 0, 0.5);  // 0.5 m short of the red object at (0, 0, 1)
  v.arms = {left, right};
  v.gripper_commands = {-1, -1};
  ActionChunk reaches, closes_at_once, never_closes;
  for (ActionChunk* c : {&reaches, &closes_at_once, &never_closes}) c->actions = Eigen::MatrixXd::Zero(10, 14);
  for (int i = 0; i < 10; ++i) reaches.actions(i, 7 + 2) = 1;  // 10 steps of 5 cm along z, closing on the last
  reaches.actions(9, 7 + 6) = 1;
  closes_at_once.actions.col(7 + 6).setOnes();
  v.candidates = {reaches, closes_at_once, never_closes};
  const std::vector<double> scores = ReachScorer{}.score(v);
  REQUIRE(scores.size() == 3);
  CHECK(scores[0] == Approx(0.0).margin(0.02));   // closes on the red cube (the top of its region), not the handle
  CHECK(scores[1] == Approx(-0.5).margin(0.02));  // closes where the hand is, 0.5 m short
  CHECK(scores[2] == -1.0);                       // never closes
}

TEST_CASE("experiments: a ranking line that is wrong is named with its line", "[eval][experiments]") {
  const std::string dir = test::fresh_temp_dir("experiments", "ranking-lines");
  std::filesystem::create_directories(dir);
  const std::string path = dir + "/ranking.jsonl";
  std::ofstream(path) << R"({"task":"T","seed":1,"episode":0,"regime":"normal","step":16,"scorers":["a"],)"
                      << R"("candidates":[{"seed":1,"grasped":true,"scores":[0.5]},)"
                      << R"({"seed":2,"grasped":false,"scores":[0.25]}]})"
                      << "\n"
                      << R"({"task":"T","seed":1,"episode":0,"regime":"later","step":16,"scorers":["a"],)"
                      << R"("candidates":[]})"
                      << "\n";
  auto read = read_ranking(path);
  REQUIRE_FALSE(read);
  CHECK_THAT(read.error().message, Catch::StartsWith(path + ":2: \"regime\" must be normal or post_failure"));
  std::ofstream(path) << R"({"task":"T","seed":1,"episode":0,"regime":"normal","step":16,"scorers":["a","b"],)"
                      << R"("candidates":[{"seed":1,"grasped":true,"scores":[0.5]}]})"
                      << "\n";
  auto short_scores = read_ranking(path);
  REQUIRE_FALSE(short_scores);
  CHECK_THAT(short_scores.error().message, Catch::Contains("one number per scorer"));
  std::ofstream(path) << R"({"task":"T","seed":1,"episode":0,"regime":"normal","step":16,"scorers":["a"],)"
                      << R"("candidates":[{"seed":1,"grasped":true,"scores":[0.5]},{"seed":1,"grasped":false,)"
                      << R"("scores":[0.1]}]})"
                      << "\n";
  auto twice = read_ranking(path);
  REQUIRE_FALSE(twice);
  CHECK_THAT(twice.error().message, Catch::Contains("candidate seed 1 appears twice"));
  std::filesystem::remove_all(dir);
}

TEST_CASE("experiments: the report draws the experiments found beside its results", "[eval][experiments]") {
  const std::string dir = test::fresh_temp_dir("experiments", "report");
  std::filesystem::create_directories(dir);
  ResultLine result;
  result.task = "PickCubeToPlate";
  result.seed = 500;
  result.arm = Arm::alone;
  result.end = "budget_spent";
  std::ofstream(dir + "/results.jsonl") << to_json(result) << "\n";
  std::ofstream(dir + "/correction.jsonl") << to_json(line_with({true, false, false})) << "\n"
                                           << to_json(line_with({false, false, false})) << "\n";
  const std::vector<std::string> scorers{"mine"};
  std::ofstream(dir + "/ranking.jsonl") << to_json(state_of(Regime::normal, {{true, 0.9}, {false, 0.1}}), scorers)
                                        << "\n"
                                        << to_json(state_of(Regime::post_failure, {{false, 0.9}, {false, 0.1}}),
                                                   scorers)
                                        << "\n";
  auto report = make_report({dir + "/results.jsonl"});
  REQUIRE(report);
  CHECK(report->problems.empty());
  CHECK_THAT(report->html, Catch::Contains("<h2 id=\"experiments\">Experiments</h2>"));
  CHECK_THAT(report->html, Catch::Contains("(a) correction rate"));
  CHECK_THAT(report->html, Catch::Contains("CR = 50.0%"));
  CHECK_THAT(report->html, Catch::Contains("mine normal: 1.000"));
  CHECK_THAT(report->html, Catch::Contains("mine post_failure: no usable state (1 saved)"));
  // A file that cannot be read is named, and the report is written without it.
  std::ofstream(dir + "/ranking.jsonl") << "{\n";
  auto broken = make_report({dir + "/results.jsonl"});
  REQUIRE(broken);
  REQUIRE(broken->problems.size() == 1);
  CHECK_THAT(broken->problems[0], Catch::StartsWith(dir + "/ranking.jsonl:1: "));
  std::filesystem::remove_all(dir);
}
