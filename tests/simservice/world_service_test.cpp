// The simulator-service protocol against `spotter serve-world`'s server (started here on 127.0.0.1): every call
// through the protocol gives what the in-process world gives for the same scene and the same commands, and every
// refusal is a structured error that names the method.
#include <catch2/catch.hpp>

#include <algorithm>

#include "co_test.hpp"
#include "spotter/backends/policy/scripted_tabletop_policy.hpp"
#include "spotter/backends/sim/tabletop_env.hpp"
#include "spotter/backends/simservice/remote_env.hpp"
#include "spotter/backends/simservice/world_server.hpp"

using namespace spotter;
using namespace spotter::simservice;

namespace {

std::unique_ptr<WorldServer> serve(int max_sessions = 4) {
  WorldServerOptions o;
  o.max_sessions = max_sessions;
  o.threads = 4;
  auto server = WorldServer::start(o);
  REQUIRE(server.has_value());
  return std::move(*server);
}

RemoteOptions remote_options(const WorldServer& server) {
  RemoteOptions o;
  o.url = server.url();
  o.timeout = std::chrono::seconds(20);
  o.pace_robot_time = false;
  return o;
}

// A chunk that reaches down, closes and lifts: gripper events, contact and travel all happen in it.
ActionChunk test_chunk(int steps) {
  ActionChunk chunk;
  chunk.actions = Eigen::MatrixXd::Zero(steps, 7);
  for (int i = 0; i < steps; ++i) {
    chunk.actions(i, 0) = 0.3 * std::sin(0.4 * i);
    chunk.actions(i, 2) = i < steps / 2 ? -0.6 : 0.5;
    chunk.actions(i, 5) = 0.2;
    chunk.actions(i, 6) = i < steps / 3 ? -1.0 : 1.0;
  }
  chunk.execute_steps = steps;
  return chunk;
}

void check_same_image(const Image& a, const Image& b) {
  REQUIRE(a.width == b.width);
  REQUIRE(a.height == b.height);
  CHECK(std::equal(a.rgb.get(), a.rgb.get() + a.size_bytes(), b.rgb.get()));
}

void check_same_record(const ChunkRecord& remote, const ChunkRecord& local) {
  CHECK(remote.first_step == local.first_step);
  CHECK(remote.end_step == local.end_step);
  REQUIRE(remote.arms.size() == 1);
  REQUIRE(local.arms.size() == 1);
  const ArmTelemetry &r = remote.arms[0], &l = local.arms[0];
  CHECK(r.commanded_translation_m == l.commanded_translation_m);
  CHECK(r.commanded_rotation_rad == l.commanded_rotation_rad);
  CHECK(r.achieved_travel_m == l.achieved_travel_m);
  CHECK(r.aperture_start_mm == l.aperture_start_mm);
  CHECK(r.aperture_mm == l.aperture_mm);
  CHECK(r.max_contact_force_n == l.max_contact_force_n);
  CHECK(r.gripper_command == l.gripper_command);
  CHECK(r.ee_pose_end.matrix() == l.ee_pose_end.matrix());
  REQUIRE(remote.gripper_events.size() == local.gripper_events.size());
  for (std::size_t i = 0; i < local.gripper_events.size(); ++i) {
    CHECK(remote.gripper_events[i].step == local.gripper_events[i].step);
    CHECK(remote.gripper_events[i].kind == local.gripper_events[i].kind);
    CHECK(remote.gripper_events[i].aperture_mm == local.gripper_events[i].aperture_mm);
    CHECK(remote.gripper_events[i].settled == local.gripper_events[i].settled);
  }
  REQUIRE(remote.frames.size() == local.frames.size());
  for (std::size_t f = 0; f < local.frames.size(); ++f) {
    CHECK(remote.frames[f].step == local.frames[f].step);
    REQUIRE(remote.frames[f].images.size() == local.frames[f].images.size());
    for (std::size_t i = 0; i < local.frames[f].images.size(); ++i)
      check_same_image(remote.frames[f].images[i].image, local.frames[f].images[i].image);
  }
  CHECK(remote.start_pose[0].matrix() == local.start_pose[0].matrix());
  CHECK(remote.end_pose[0].matrix() == local.end_pose[0].matrix());
}

}  // namespace

CO_TEST_CASE(
    "the served world gives what the in-process world gives: observations, chunks, servo, hold, depth, cameras",
    "[simservice]") {
  auto server = serve();
  transport::HttpClient http(co.context.get_executor());
  auto info = co_await fetch_info(http, co.clock, server->url(), std::chrono::seconds(10));
  REQUIRE(info.has_value());
  CHECK(info->simulator == "spotter-tabletop");
  REQUIRE(info->cameras.size() == 3);
  const auto one_arm = std::count_if(sim::builtin_tasks().begin(), sim::builtin_tasks().end(),
                                     [](const sim::TaskSpec& t) { return t.arms == 1; });
  CHECK(static_cast<std::ptrdiff_t>(info->tasks.size()) == one_arm);  // the bimanual task is served in-process only
  CHECK(info->truth);
  for (const auto& t : info->tasks) CHECK(t.object == sim::find_task(t.id)->object);  // empty for the drawer tasks

  // The same scene in-process.
  auto spec = sim::find_task("PickCubeToPlate");
  REQUIRE(spec.has_value());
  auto world = sim::TabletopWorld::create(*spec, sim::environment_seed(500, 3));
  REQUIRE(world.has_value());
  asio::thread_pool pool(1);
  sim::EnvOptions env_options;
  env_options.pace_robot_time = false;
  sim::TabletopEnv<RealClock> local(**world, co.clock, pool, env_options);

  RemoteEnv<RealClock> remote(http, co.clock, remote_options(*server), *info);
  auto done1 = co_await remote.open("PickCubeToPlate", 500, 3);
  REQUIRE(done1.has_value());
  RemoteOracle<RealClock> oracle(http, co.clock, server->oracle_url(), remote.session());

  auto o_remote = co_await remote.observe();
  auto o_local = co_await local.observe();
  REQUIRE(o_remote.has_value());
  REQUIRE(o_local.has_value());
  CHECK(o_remote->step == o_local->step);
  REQUIRE(o_remote->arms.size() == 1);
  CHECK(o_remote->arms[0].ee_pose.matrix() == o_local->arms[0].ee_pose.matrix());
  CHECK(o_remote->arms[0].joints == o_local->arms[0].joints);
  REQUIRE(o_remote->images.size() == 3);
  for (int i = 0; i < 3; ++i) check_same_image(o_remote->images[i].image, o_local->images[i].image);

  for (int steps : {16, 1, 7}) {
    CAPTURE(steps);
    const ActionChunk chunk = test_chunk(steps);
    auto r = co_await remote.execute(chunk);
    auto l = co_await local.execute(chunk);
    REQUIRE(r.has_value());
    REQUIRE(l.has_value());
    check_same_record(*r, *l);
  }
  ServoCommand servo;
  servo.arms.push_back(ArmCommand{0, Eigen::Vector3d(0.004, -0.003, 0.002), Eigen::Vector3d(0, 0, 0.05), 1.0});
  auto s_remote = co_await remote.servo(servo);
  auto s_local = co_await local.servo(servo);
  REQUIRE(s_remote.has_value());
  REQUIRE(s_local.has_value());
  CHECK(s_remote->at(0).ee_pose.matrix() == s_local->at(0).ee_pose.matrix());
  CHECK(s_remote->at(0).aperture_mm == s_local->at(0).aperture_mm);
  // A cancelled episode's hold: one step that keeps the arm and the gripper as last commanded, on both sides.
  REQUIRE((co_await remote.hold()).has_value());
  REQUIRE((co_await local.hold()).has_value());
  auto h_remote = co_await remote.observe();
  auto h_local = co_await local.observe();
  REQUIRE(h_remote.has_value());
  REQUIRE(h_local.has_value());
  CHECK(h_remote->step == h_local->step);
  CHECK(h_remote->arms[0].ee_pose.matrix() == h_local->arms[0].ee_pose.matrix());
  CHECK(h_remote->arms[0].aperture_mm == h_local->arms[0].aperture_mm);

  for (const char* camera : sim::TabletopWorld::cameras) {
    CAPTURE(camera);
    auto d_remote = co_await remote.depth(camera);
    auto d_local = co_await local.depth(camera);
    REQUIRE(d_remote.has_value());
    REQUIRE(d_local.has_value());
    REQUIRE(d_remote->width == d_local->width);
    const std::size_t n = static_cast<std::size_t>(d_local->width) * d_local->height;
    CHECK(std::equal(d_remote->metres.get(), d_remote->metres.get() + n, d_local->metres.get()));
    auto m_remote = remote.camera_model(camera);
    auto m_local = local.camera_model(camera);  // the wrist camera has moved with the arm: the last reply's model
    REQUIRE(m_remote.has_value());
    CHECK(m_remote->intrinsics == m_local->intrinsics);
    CHECK(m_remote->world_from_camera.matrix() == m_local->world_from_camera.matrix());
  }
  CHECK_FALSE(remote.camera_model("ceiling").has_value());

  // The privileged reads of the oracle port: the same truth and the same success as in-process.
  auto truth = co_await oracle.truth();
  REQUIRE(truth.has_value());
  const policy::TabletopTruth expected = policy::truth_of(**world);
  CHECK(truth->objects[1] == expected.objects[1]);
  CHECK(truth->held == expected.held);
  CHECK(truth->plate == expected.plate);
  // The grasp method: the task's object where the world has it, and the arm's state.
  CHECK(info->grasp);
  auto grasp = co_await oracle.grasp(1);
  REQUIRE(grasp.has_value());
  CHECK(grasp->object == "cube");
  CHECK(grasp->position == (*world)->object_position("cube"));
  CHECK(grasp->held == (*world)->object_held("cube"));
  REQUIRE(grasp->arms.size() == 1);
  CHECK(grasp->arms[0].state.ee_pose.matrix() == (*world)->arm().ee_pose.matrix());
  auto success = co_await oracle.refresh();
  REQUIRE(success.has_value());
  CHECK(*success == (*world)->task_succeeded());

  // Snapshot, move, restore: the arm is back where it was.
  auto before = co_await remote.observe();
  auto snap = co_await remote.snapshot();
  REQUIRE(snap.has_value());
  auto done2 = co_await remote.execute(test_chunk(10));
  REQUIRE(done2.has_value());
  auto done3 = co_await remote.restore(*snap);
  REQUIRE(done3.has_value());
  auto after = co_await remote.observe();
  REQUIRE(before.has_value());
  REQUIRE(after.has_value());
  CHECK(after->arms[0].ee_pose.matrix() == before->arms[0].ee_pose.matrix());
  CHECK(after->step == before->step);

  CHECK(remote.stats().requests > 10);
  CHECK(server->sessions() == 1);
  auto done4 = co_await remote.close();
  REQUIRE(done4.has_value());
  CHECK(server->sessions() == 0);
}

CO_TEST_CASE("the served world refuses bad requests with errors that name the method and the reason", "[simservice]") {
  auto server = serve(1);
  transport::HttpClient http(co.context.get_executor());
  auto info = co_await fetch_info(http, co.clock, server->url(), std::chrono::seconds(10));
  REQUIRE(info.has_value());
  RemoteEnv<RealClock> env(http, co.clock, remote_options(*server), *info);

  auto unknown = co_await env.open("PickUnicornToPlate", 1, 0);
  REQUIRE_FALSE(unknown.has_value());
  CHECK_THAT(unknown.error().message, Catch::Contains("reset") && Catch::Contains("unknown_task"));
  auto two_arms = co_await env.open("PutCubeInDrawer", 1, 0);
  REQUIRE_FALSE(two_arms.has_value());
  CHECK_THAT(two_arms.error().message, Catch::Contains("2 arms") && Catch::Contains("in-process"));

  auto done5 = co_await env.open("OpenDrawer", 1, 0);
  REQUIRE(done5.has_value());
  RemoteEnv<RealClock> second(http, co.clock, remote_options(*server), *info);
  auto full = co_await second.open("OpenDrawer", 1, 1);
  REQUIRE_FALSE(full.has_value());
  CHECK_THAT(full.error().message, Catch::Contains("too_many_sessions"));
  CHECK(full.error().code == errc::unavailable);

  ActionChunk nan = test_chunk(4);
  nan.actions(2, 1) = std::nan("");
  auto refused = co_await env.execute(nan);
  REQUIRE_FALSE(refused.has_value());
  CHECK_THAT(refused.error().message, Catch::Contains("step") && Catch::Contains("row 2 holds NaN"));

  ServoCommand other_arm;
  other_arm.arms.push_back(ArmCommand{1, Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero(), -1.0});
  auto one_arm = co_await env.servo(other_arm);
  REQUIRE_FALSE(one_arm.has_value());
  CHECK_THAT(one_arm.error().message, Catch::Contains("servo") && Catch::Contains("one arm"));

  auto camera = co_await env.depth("ceiling");
  REQUIRE_FALSE(camera.has_value());
  CHECK_THAT(camera.error().message, Catch::Contains("depth") && Catch::Contains("unknown camera"));

  auto restore = co_await env.restore("snap99");
  REQUIRE_FALSE(restore.has_value());
  CHECK_THAT(restore.error().message, Catch::Contains("unknown_snapshot"));

  // Raw requests: another protocol version, a body that is no NPZ, an unknown route.
  const auto raw = [&](std::string method, std::string path,
                       std::string body) -> task<result<transport::HttpResponse>> {
    transport::HttpRequest r;
    r.method = std::move(method);
    r.url = server->url() + path;
    r.body = std::move(body);
    r.timeout = std::chrono::seconds(10);
    co_return co_await http.send(std::move(r));
  };
  std::vector<npz::NamedArray> meta;
  meta.push_back({"__metadata__", npz::Array::from_text(R"({"protocol":"spotter-sim","version":2})")});
  auto v2 = co_await raw("POST", "/v1/sessions/" + env.session() + "/observe", *npz::write_npz(meta, false));
  REQUIRE(v2.has_value());
  CHECK(v2->status == 400);
  CHECK_THAT(v2->body, Catch::Contains("version 2, this side speaks 1") && Catch::Contains(R"("method":"observe")"));
  auto junk = co_await raw("POST", "/v1/sessions/" + env.session() + "/step", "PK\x03\x04 not really");
  REQUIRE(junk.has_value());
  CHECK(junk->status == 400);
  CHECK_THAT(junk->body, Catch::Contains("not a valid NPZ archive"));
  auto route = co_await raw("GET", "/v2/info", "");
  REQUIRE(route.has_value());
  CHECK(route->status == 404);
  CHECK_THAT(route->body, Catch::Contains("unknown_method"));

  // A client that speaks another version is told so by /v1/info's check.
  CHECK(parse_info(R"({"protocol":"spotter-sim","version":3})").error().message ==
        "simulator service, info: the server speaks version 3, this client 1");

  // A closed session is gone: the next call says which and why.
  const std::string id = env.session();
  auto done6 = co_await env.close();
  REQUIRE(done6.has_value());
  RemoteOracle<RealClock> oracle(http, co.clock, server->oracle_url(), id);
  auto gone = co_await oracle.refresh();
  REQUIRE_FALSE(gone.has_value());
  CHECK_THAT(gone.error().message, Catch::Contains("unknown_session") && Catch::Contains(id));
}

CO_TEST_CASE("a service that is gone is an error naming the method, the URL and the likely cause", "[simservice]") {
  std::string url;
  WorldInfo info;
  {
    auto server = serve();
    url = server->url();
    transport::HttpClient http(co.context.get_executor());
    auto fetched = co_await fetch_info(http, co.clock, url, std::chrono::seconds(10));
    REQUIRE(fetched.has_value());
    info = *fetched;
  }  // the server has stopped
  transport::HttpClient http(co.context.get_executor());
  RemoteOptions o;
  o.url = url;
  o.timeout = std::chrono::seconds(5);
  RemoteEnv<RealClock> env(http, co.clock, o, info);
  auto opened = co_await env.open("OpenDrawer", 1, 0);
  REQUIRE_FALSE(opened.has_value());
  CHECK(opened.error().code == errc::unavailable);
  CHECK_THAT(opened.error().message,
             Catch::Contains("reset") && Catch::Contains(url) && Catch::Contains("has the service stopped?"));
}

TEST_CASE("the protocol's codec: info round trip, poses checked, errors quoted", "[simservice]") {
  WorldInfo info;
  info.simulator = "robosuite";
  info.cameras = {{"robot0_agentview_left", 256, 256}, {"robot0_eye_in_hand", 128, 96}};
  info.arms = 2;
  info.action_dims = 14;
  info.workspace = Eigen::AlignedBox3d(Eigen::Vector3d(-0.25, -0.5, 0.8), Eigen::Vector3d(0.3, 0.5, 1.4));
  info.tasks = {{"PnPCounterToCab", "pick the \"apple\" from the counter", 500, "apple"}};
  info.grasp = true;
  auto back = parse_info(info_json(info));
  REQUIRE(back.has_value());
  CHECK(back->grasp);
  CHECK_FALSE(back->truth);
  CHECK(back->tasks.at(0).object == "apple");
  CHECK(back->simulator == "robosuite");
  REQUIRE(back->cameras.size() == 2);
  CHECK(back->cameras[1].height == 96);
  CHECK(back->arms == 2);
  CHECK(back->workspace.min() == info.workspace.min());
  CHECK(back->tasks.at(0).instruction == "pick the \"apple\" from the counter");

  // The oracle's grasp reply: the object, its position, held, and the arms' state; a held that is not 0 or 1 and a
  // reply without the object's name are refused, naming the method.
  std::vector<npz::NamedArray> grasp;
  put_grasp(grasp, Eigen::Vector3d(0.1, -0.2, 0.83), true);
  ArmState arm;
  arm.aperture_mm = 12.5;
  put_arm(grasp, 0, arm, 1.0);
  auto read = decode_message("grasp", encode_message(R"("step":7,"object":"apple")", grasp));
  REQUIRE(read.has_value());
  auto reading = get_grasp(*read, 1);
  REQUIRE(reading.has_value());
  CHECK(reading->object == "apple");
  CHECK(reading->position.isApprox(Eigen::Vector3d(0.1, -0.2, 0.83)));
  CHECK(reading->held);
  REQUIRE(reading->arms.size() == 1);
  CHECK(reading->arms[0].state.aperture_mm == 12.5);
  CHECK(reading->arms[0].gripper_command == 1.0);
  auto nameless = decode_message("grasp", encode_message(R"("step":7)", grasp));
  REQUIRE(nameless.has_value());
  CHECK_THAT(get_grasp(*nameless, 1).error().message, Catch::Contains("names no 'object'"));
  grasp[1] = {"grasp/held", npz::Array::from_doubles({0.5}, {})};
  auto halfway = decode_message("grasp", encode_message(R"("object":"apple")", grasp));
  REQUIRE(halfway.has_value());
  CHECK_THAT(get_grasp(*halfway, 1).error().message, Catch::Contains("'grasp/held' is neither 0 nor 1"));

  CHECK_FALSE(parse_info("not json").has_value());
  CHECK_THAT(parse_info(R"({"protocol":"other","version":1})").error().message,
             Catch::Contains("does not speak spotter-sim"));

  Eigen::Isometry3d skewed = Eigen::Isometry3d::Identity();
  skewed.matrix()(0, 1) = 0.5;  // not a rotation
  CHECK_THAT(pose_of(pose_array(skewed), "ee").error().message, Catch::Contains("not a rigid transform"));
  CHECK(pose_of(pose_array(Eigen::Isometry3d(Eigen::Translation3d(1, 2, 3))), "ee").has_value());

  const error e = error_of_reply("step", 500, error_json("step", "simulator_error", "MujocoException: unstable"));
  CHECK(e.code == errc::unavailable);
  CHECK(e.message == "simulator service, step: HTTP 500 simulator_error: MujocoException: unstable");
  CHECK(error_of_reply("observe", 502, "<html>bad gateway</html>").message ==
        "simulator service, observe: HTTP 502: <html>bad gateway</html>");

  auto decoded = decode_message("observe", encode_message(R"("step":4)", {}));
  REQUIRE(decoded.has_value());
  CHECK(integer_field(*decoded, "step", "observe").value() == 4);
  CHECK_THAT(decode_message("observe", "").error().message, Catch::Contains("not a valid NPZ archive"));
}
