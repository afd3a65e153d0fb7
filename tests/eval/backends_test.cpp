// The factories of spotter::eval: each builds what its config section names, and says what is wrong with one it
// cannot build. The worlds against the embedded world and serve-world's server on 127.0.0.1.
#include <asio/io_context.hpp>
#include <asio/thread_pool.hpp>
#include <catch2/catch.hpp>
#include <memory>
#include <string>

#include "co_test.hpp"
#include "spotter/backends/sim/tabletop_world.hpp"
#include "spotter/backends/simservice/world_server.hpp"
#include "spotter/eval/backends.hpp"

using namespace spotter;
using namespace spotter::eval;

namespace {

using WorldResult = result<std::unique_ptr<WorldBackend>>;

WorldResult open_world(VirtualClock& clock, const WorldSettings& settings, WorldRequest request,
                       asio::thread_pool* physics) {
  request.physics = physics;
  const Services none;
  auto opened = run_to_completion(clock, make_world(settings, clock, std::move(request), none));
  REQUIRE(opened.has_value());
  return std::move(*opened);
}

WorldRequest pick_cube(std::uint64_t seed) {
  WorldRequest r;
  r.task = "PickCubeToPlate";
  r.seed = seed;
  return r;
}

}  // namespace

TEST_CASE("the embedded world: the task, the scene's seed, three rendered cameras, an environment that holds",
          "[eval][backends]") {
  asio::io_context context;
  VirtualClock clock(context);
  asio::thread_pool physics(1);
  WorldRequest request = pick_cube(507);
  request.cameras = true;
  auto world = open_world(clock, WorldSettings{}, request, &physics);
  REQUIRE(world.has_value());
  WorldBackend& w = **world;
  CHECK(w.spec.id == "PickCubeToPlate");
  CHECK(w.env_seed == sim::environment_seed(507, 0));
  CHECK(w.hooks.cameras.size() == 3);
  CHECK(w.env().can_hold());
  CHECK_FALSE(w.hooks.succeeded());  // a fresh scene is not solved
  auto observed = run_to_completion(clock, w.env().observe());
  REQUIRE(observed.has_value());
  REQUIRE(observed->has_value());
  CHECK((*observed)->images.size() == 3);  // request.cameras: the world renders its cameras
  REQUIRE(run_to_completion(clock, w.close()).has_value());
}

TEST_CASE("a world the factory cannot open says why", "[eval][backends]") {
  asio::io_context context;
  VirtualClock clock(context);
  asio::thread_pool physics(1);
  SECTION("an unknown task") {
    WorldRequest r = pick_cube(1);
    r.task = "NoSuchTask";
    auto world = open_world(clock, WorldSettings{}, r, &physics);
    REQUIRE_FALSE(world.has_value());
    CHECK_THAT(world.error().message, Catch::Contains("NoSuchTask"));
  }
  SECTION("the embedded world without a physics thread") {
    auto world = open_world(clock, WorldSettings{}, pick_cube(1), nullptr);
    REQUIRE_FALSE(world.has_value());
    CHECK_THAT(world.error().message, Catch::Contains("physics thread"));
  }
  SECTION("a remote world without a URL") {
    WorldSettings s;
    s.kind = WorldKind::remote;
    auto world = open_world(clock, s, pick_cube(1), nullptr);
    REQUIRE_FALSE(world.has_value());
    CHECK_THAT(world.error().message, Catch::Contains("world.url"));
  }
}

TEST_CASE("a served world holds the served arm, and closing it closes the session", "[eval][backends][remote]") {
  simservice::WorldServerOptions o;
  o.max_sessions = 2;
  auto server = simservice::WorldServer::start(o);
  REQUIRE(server.has_value());
  asio::io_context context;
  VirtualClock clock(context);
  WorldSettings s;
  s.kind = WorldKind::remote;
  s.url = (*server)->url();
  s.oracle_url = (*server)->oracle_url();
  auto world = open_world(clock, s, pick_cube(507), nullptr);
  REQUIRE(world.has_value());
  WorldBackend& w = **world;
  CHECK(w.spec.id == "PickCubeToPlate");
  CHECK((*server)->sessions() == 1);
  REQUIRE(w.env().can_hold());  // the harness's wrapper of RemoteEnv forwards hold()
  const std::size_t before = (*server)->requests();
  auto held = run_to_completion(clock, w.env().hold());
  REQUIRE(held.has_value());
  CHECK(held->has_value());
  CHECK((*server)->requests() == before + 1);  // exactly one servo step, and no oracle call
  REQUIRE(run_to_completion(clock, w.close()).has_value());
  CHECK((*server)->sessions() == 0);
}

TEST_CASE("a policy or supervisor that needs a server is refused on the virtual clock, by name", "[eval][backends]") {
  asio::io_context context;
  VirtualClock clock(context);
  const Services none;
  Trace trace;
  const sim::TaskSpec task = *sim::find_task("PickCubeToPlate");
  PolicySettings p;
  p.kind = PolicyKind::http_npz;
  p.url = "http://127.0.0.1:1";
  const PolicyRequest policy_request{.task = task,
                                     .env_seed = 1,
                                     .session = "s",
                                     .preset = preset_of(ChunkingPreset::cosmos),
                                     .chunk_steps = 16,
                                     .truth = {},
                                     .trace = trace};
  auto policy = make_policy(p, clock, policy_request, none);
  REQUIRE_FALSE(policy.has_value());
  CHECK_THAT(policy.error().message, Catch::Contains("http-npz") && Catch::Contains("real time"));

  SupervisorSettings v;
  v.kind = SupervisorKind::vlm;
  const SupervisorRequest supervisor_request{.env_seed = 1,
                                             .session = "s",
                                             .context = {},
                                             .layout = {},
                                             .cameras = {},
                                             .workspace = std::nullopt,
                                             .trace = trace,
                                             .instruction = {},
                                             .lessons = nullptr,
                                             .choices = {},
                                             .exemplar = nullptr,
                                             .earlier_attempt = {}};
  auto supervisor = make_supervisor(v, clock, supervisor_request, none);
  REQUIRE_FALSE(supervisor.has_value());
  CHECK_THAT(supervisor.error().message, Catch::Contains("real time"));

  // In real time, without the run's clients, each says what it lacks.
  RealClock real(context);
  auto real_policy = make_policy(p, real, policy_request, none);
  REQUIRE_FALSE(real_policy.has_value());
  CHECK_THAT(real_policy.error().message, Catch::Contains("HTTP client"));
  auto real_supervisor = make_supervisor(v, real, supervisor_request, none);
  REQUIRE_FALSE(real_supervisor.has_value());
  CHECK_THAT(real_supervisor.error().message, Catch::Contains("replica pool"));
}
