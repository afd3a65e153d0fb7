// The protocol layer of python/spotter_sim_server.py (the robosuite / RoboCasa server), tested with its FakeEnv
// test double on 127.0.0.1: the C++ client against the Python server, round trips and error paths, and the
// service dying mid-episode.
#include <stdlib.h>
#include <unistd.h>

#include <catch2/catch.hpp>
#include <filesystem>

#include "co_test.hpp"
#include "simservice/fake_service.hpp"
#include "spotter/backends/simservice/remote_env.hpp"
#include "spotter/io/read_file.hpp"

using namespace spotter;
using namespace spotter::simservice;

namespace {

using test::FakeService;

RemoteOptions options(const FakeService& s) {
  RemoteOptions o;
  o.url = s.url;
  o.timeout = std::chrono::seconds(10);
  o.pace_robot_time = false;
  return o;
}

ActionChunk chunk(int steps, double dx, double dz, double gripper) {
  ActionChunk c;
  c.actions = Eigen::MatrixXd::Zero(steps, 7);
  c.actions.col(0).setConstant(dx);
  c.actions.col(2).setConstant(dz);
  c.actions.col(6).setConstant(gripper);
  c.execute_steps = steps;
  return c;
}

}  // namespace

CO_TEST_CASE("the Python server's protocol layer: info, observations, chunks, servo, depth, snapshots, success",
             "[simservice][python]") {
  FakeService service;
  transport::HttpClient http(co.context.get_executor());
  auto info = co_await fetch_info(http, co.clock, service.url, std::chrono::seconds(10));
  REQUIRE(info.has_value());
  CHECK(info->simulator == "FakeEnv");
  REQUIRE(info->cameras.size() == 2);
  CHECK(info->cameras[0].name == "front");
  CHECK(info->cameras[0].width == 64);
  CHECK(info->cameras[0].height == 48);
  CHECK_FALSE(info->truth);
  CHECK(info->grasp);
  REQUIRE(info->tasks.size() == 2);
  CHECK(info->tasks[0].id == "FakeLift");
  CHECK(info->tasks[0].object == "cube");
  CHECK(info->tasks[1].object.empty());

  RemoteOptions with_depth = options(service);
  with_depth.depth_cameras = {"front"};
  RemoteEnv<RealClock> env(http, co.clock, with_depth, *info);
  auto done1 = co_await env.open("FakeLift", 7, 2);
  REQUIRE(done1.has_value());
  RemoteOracle<RealClock> oracle(http, co.clock, service.oracle_url, env.session());

  auto o = co_await env.observe();
  REQUIRE(o.has_value());
  CHECK(o->step == 0);
  REQUIRE(o->arms.size() == 1);
  CHECK(o->arms[0].ee_pose.translation().z() == Approx(0.3));
  CHECK(o->arms[0].aperture_mm == Approx(80));
  REQUIRE(o->images.size() == 2);
  const Image& front = o->images[0].image;
  CHECK(front.width == 64);
  CHECK(front.height == 48);
  // Red = row index, green = column: row 0 arrives at the top, in numpy's C order.
  CHECK(front.rgb[(10 * 64 + 3) * 3 + 0] == 10);
  CHECK(front.rgb[(10 * 64 + 3) * 3 + 1] == 3);
  REQUIRE(o->depths.size() == 1);
  CHECK(o->depths[0].camera == "front");
  CHECK(o->depths[0].depth.at(47, 63) == Approx(1.3));

  // 12 steps: move +x, close at once. The record is made by the client from the server's per-step rows.
  auto record = co_await env.execute(chunk(12, 0.5, 0, 1.0));
  REQUIRE(record.has_value());
  CHECK(record->first_step == 0);
  CHECK(record->end_step == 12);
  REQUIRE(record->arms.size() == 1);
  CHECK(record->arms[0].commanded_translation_m.x() == Approx(12 * 0.5 * 0.05));
  CHECK(record->arms[0].achieved_travel_m == Approx(12 * 0.025));
  CHECK(record->arms[0].gripper_command == 1.0);
  REQUIRE(record->gripper_events.size() == 1);
  CHECK(record->gripper_events[0].kind == GripperEventKind::closed);
  CHECK(record->gripper_events[0].step == 1);
  CHECK(record->gripper_events[0].settled);            // 8 settle steps fit in the chunk
  CHECK(record->gripper_events[0].aperture_mm < 1.0);  // closed on nothing
  REQUIRE(record->frames.size() == 2);                 // the middle and the end
  CHECK(record->frames[0].step == 6);
  CHECK(record->frames[1].step == 12);
  CHECK(record->frames[1].images.size() == 2);

  ServoCommand servo;
  servo.arms.push_back(ArmCommand{0, Eigen::Vector3d(0, 0, -0.01), Eigen::Vector3d::Zero(), 1.0});
  auto arms = co_await env.servo(servo);
  REQUIRE(arms.has_value());
  CHECK(arms->at(0).ee_pose.translation().z() == Approx(0.29));

  auto depth = co_await env.depth("wrist");
  REQUIRE(depth.has_value());
  CHECK(depth->width == 32);
  CHECK(depth->at(5, 5) == Approx(1.29));
  auto wrist = env.camera_model("wrist");
  REQUIRE(wrist.has_value());
  CHECK(wrist->world_from_camera.translation().z() == Approx(0.39));  // the wrist camera moved with the arm
  CHECK(wrist->intrinsics(0, 2) == Approx(16));

  auto snap = co_await env.snapshot();
  REQUIRE(snap.has_value());
  auto done2 = co_await env.execute(chunk(5, -1, 0, -1));
  REQUIRE(done2.has_value());
  auto done3 = co_await env.restore(*snap);
  REQUIRE(done3.has_value());
  auto back = co_await env.observe();
  REQUIRE(back.has_value());
  CHECK(back->step == 13);
  CHECK(back->arms[0].ee_pose.translation().z() == Approx(0.29));

  auto success = co_await oracle.refresh();
  REQUIRE(success.has_value());
  CHECK_FALSE(*success);
  // The oracle port serves the success predicate and the task object's grasp: no truth for a stand-in there.
  auto truth = co_await oracle.truth();
  REQUIRE_FALSE(truth.has_value());
  CHECK_THAT(truth.error().message, Catch::Contains("serves success and, where declared, grasp"));
  auto grasp = co_await oracle.grasp(1);
  REQUIRE(grasp.has_value());
  CHECK(grasp->object == "cube");
  CHECK(grasp->position.z() == Approx(0.02));
  CHECK_FALSE(grasp->held);
  REQUIRE(grasp->arms.size() == 1);
  CHECK(grasp->arms[0].state.ee_pose.translation().z() == Approx(0.29));
  // A task without an object: the grasp method refuses it (409 no_object), naming the method.
  RemoteEnv<RealClock> reach(http, co.clock, options(service), *info);
  auto opened = co_await reach.open("FakeReach", 7, 2);
  REQUIRE(opened.has_value());
  RemoteOracle<RealClock> reach_oracle(http, co.clock, service.oracle_url, reach.session());
  auto nothing = co_await reach_oracle.grasp(1);
  REQUIRE_FALSE(nothing.has_value());
  CHECK_THAT(nothing.error().message, Catch::Contains("grasp") && Catch::Contains("no_object"));
  auto closed = co_await reach.close();
  REQUIRE(closed.has_value());
  auto done4 = co_await env.close();
  REQUIRE(done4.has_value());
}

CO_TEST_CASE("the Python server refuses bad requests with structured errors naming the method",
             "[simservice][python]") {
  FakeService service;
  transport::HttpClient http(co.context.get_executor());
  auto info = co_await fetch_info(http, co.clock, service.url, std::chrono::seconds(10));
  REQUIRE(info.has_value());
  RemoteEnv<RealClock> env(http, co.clock, options(service), *info);
  auto unknown = co_await env.open("PickPlaceCan", 0, 0);
  REQUIRE_FALSE(unknown.has_value());
  CHECK_THAT(unknown.error().message, Catch::Contains("reset") && Catch::Contains("unknown_task"));
  auto done5 = co_await env.open("FakeReach", 0, 0);
  REQUIRE(done5.has_value());

  ActionChunk bad = chunk(3, 0, 0, -1);
  bad.actions(1, 3) = std::numeric_limits<double>::infinity();
  auto refused = co_await env.execute(bad);
  REQUIRE_FALSE(refused.has_value());
  CHECK_THAT(refused.error().message, Catch::Contains("step") && Catch::Contains("NaN or inf"));
  ServoCommand arm1;
  arm1.arms.push_back(ArmCommand{1, Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero(), -1.0});
  auto one_arm = co_await env.servo(arm1);
  REQUIRE_FALSE(one_arm.has_value());
  CHECK_THAT(one_arm.error().message, Catch::Contains("servo") && Catch::Contains("arms 0..0"));
  auto camera = co_await env.depth("ceiling");
  REQUIRE_FALSE(camera.has_value());
  CHECK_THAT(camera.error().message, Catch::Contains("unknown_camera"));

  const auto raw = [&](std::string path, std::string body) -> task<result<transport::HttpResponse>> {
    transport::HttpRequest r;
    r.url = service.url + path;
    r.body = std::move(body);
    r.timeout = std::chrono::seconds(10);
    co_return co_await http.send(std::move(r));
  };
  std::vector<npz::NamedArray> meta;
  meta.push_back({"__metadata__", npz::Array::from_text(R"({"protocol":"spotter-sim","version":2})")});
  auto v2 = co_await raw("/v1/sessions/" + env.session() + "/observe", *npz::write_npz(meta, false));
  REQUIRE(v2.has_value());
  CHECK(v2->status == 409);
  CHECK_THAT(v2->body, Catch::Contains("version 2, this server speaks 1"));
  auto junk = co_await raw("/v1/sessions/" + env.session() + "/step", "not an archive");
  REQUIRE(junk.has_value());
  CHECK(junk->status == 400);
  CHECK_THAT(junk->body, Catch::Contains(R"("method": "step")") && Catch::Contains("not a valid NPZ archive"));
  // An object array needs pickle to load: refused (np.load(allow_pickle=False)).
  const std::string pickled_path =
      (std::filesystem::temp_directory_path() / ("spotter_pickled_" + std::to_string(::getpid()) + ".npz")).string();
  test::run_python("npz_tool.py", {"pickled", pickled_path});
  auto archive = io::read_text(pickled_path, 1u << 20);
  std::filesystem::remove(pickled_path);
  REQUIRE(archive.has_value());
  auto object = co_await raw("/v1/sessions/" + env.session() + "/step", *archive);
  REQUIRE(object.has_value());
  CHECK(object->status == 400);
  CHECK_THAT(object->body, Catch::Contains("allow_pickle=False"));

  RemoteEnv<RealClock> second(http, co.clock, options(service), *info);
  auto second_open = co_await second.open("FakeReach", 0, 1);
  REQUIRE(second_open.has_value());  // --max-sessions 2
  RemoteEnv<RealClock> third(http, co.clock, options(service), *info);
  auto full = co_await third.open("FakeReach", 0, 2);
  REQUIRE_FALSE(full.has_value());
  CHECK_THAT(full.error().message, Catch::Contains("too_many_sessions"));
}

CO_TEST_CASE("a simulator that fails mid-chunk, or a service that dies, is an error naming the step",
             "[simservice][python]") {
  {
    FakeService failing({"--fake-fail-after", "20"});
    transport::HttpClient http(co.context.get_executor());
    auto info = co_await fetch_info(http, co.clock, failing.url, std::chrono::seconds(10));
    REQUIRE(info.has_value());
    RemoteEnv<RealClock> env(http, co.clock, options(failing), *info);
    auto done6 = co_await env.open("FakeLift", 0, 0);
    REQUIRE(done6.has_value());
    auto done7 = co_await env.execute(chunk(16, 0.1, 0, -1));
    REQUIRE(done7.has_value());
    auto failed = co_await env.execute(chunk(16, 0.1, 0, -1));
    REQUIRE_FALSE(failed.has_value());
    CHECK(failed.error().code == errc::unavailable);
    CHECK_THAT(failed.error().message,
               Catch::Contains("step: HTTP 500 simulator_error") && Catch::Contains("fails after 20 steps"));
    // The server goes on: the session still answers.
    auto done8 = co_await env.observe();
    CHECK(done8.has_value());
  }
  FakeService dying({"--fake-exit-after", "20"});
  transport::HttpClient http(co.context.get_executor());
  auto info = co_await fetch_info(http, co.clock, dying.url, std::chrono::seconds(10));
  REQUIRE(info.has_value());
  RemoteEnv<RealClock> env(http, co.clock, options(dying), *info);
  auto done9 = co_await env.open("FakeLift", 0, 0);
  REQUIRE(done9.has_value());
  auto done10 = co_await env.execute(chunk(16, 0.1, 0, -1));
  REQUIRE(done10.has_value());
  auto died = co_await env.execute(chunk(16, 0.1, 0, -1));  // never resent: the arm may have moved
  REQUIRE_FALSE(died.has_value());
  CHECK(died.error().code == errc::unavailable);
  CHECK_THAT(died.error().message,
             Catch::Contains("step") && Catch::Contains(dying.url) && Catch::Contains("has the service stopped?"));
  CHECK(WEXITSTATUS(dying.process.wait()) == 3);
}

CO_TEST_CASE("the robosuite adapter keeps robosuite's conventions: flipped images, linear depth, OpenCV camera pose",
             "[simservice][python]") {
  // tests/simservice/fake_robosuite: a TEST DOUBLE of robosuite that renders in OpenGL row order with MuJoCo depth.
  ::setenv("PYTHONPATH", SPOTTER_FAKE_ROBOSUITE, 1);
  FakeService service({"--robosuite-env", "Lift", "--cameras", "agentview,eye", "--image-px", "16", "--steps", "200"},
                      "robosuite");
  transport::HttpClient http(co.context.get_executor());
  auto info = co_await fetch_info(http, co.clock, service.url, std::chrono::seconds(10));
  REQUIRE(info.has_value());
  CHECK(info->simulator == "RobosuiteEnv");
  REQUIRE(info->cameras.size() == 2);
  CHECK(info->cameras[1].name == "eye");
  REQUIRE(info->tasks.size() == 1);
  CHECK(info->tasks[0].official_steps == 200);
  RemoteEnv<RealClock> env(http, co.clock, options(service), *info);
  auto opened = co_await env.open("Lift", 3, 1);
  REQUIRE(opened.has_value());
  auto o = co_await env.observe();
  REQUIRE(o.has_value());
  const Image& image = o->images.at(0).image;
  CHECK(image.rgb[0] == 255);  // robosuite's last row is the picture's top: row 0 after the flip
  CHECK(image.rgb[15 * 16 * 3] == 0);
  const ArmState& arm = o->arms.at(0);
  CHECK(arm.ee_pose.translation().isApprox(Eigen::Vector3d(0.1, 0, 1.0)));
  CHECK(arm.ee_pose.linear().isApprox(Eigen::AngleAxisd(M_PI / 2, Eigen::Vector3d::UnitZ()).toRotationMatrix()));
  CHECK(arm.aperture_mm == Approx(40.0));     // 1000 (q0 - q1)
  CHECK(arm.contact_force_n == Approx(5.0));  // |ee_force|
  auto camera = env.camera_model("agentview");
  REQUIRE(camera.has_value());
  CHECK(camera->intrinsics(0, 0) == Approx(8.0 / std::tan(M_PI / 8)));
  CHECK(camera->world_from_camera.linear().isApprox(Eigen::Vector3d(1, -1, -1).asDiagonal().toDenseMatrix()));
  CHECK(camera->far_m == Approx(100.0));  // zfar x extent
  auto depth = co_await env.depth("agentview");
  REQUIRE(depth.has_value());
  const double near = 0.02, far = 100.0;
  CHECK(depth->at(0, 0) == Approx(near / (1 - 0.25 * (1 - near / far))));  // flipped and made linear
  CHECK(depth->at(15, 0) == Approx(near / (1 - 0.5 * (1 - near / far))));
  ActionChunk close;
  close.actions = Eigen::MatrixXd::Zero(4, 7);
  close.actions.col(0).setConstant(1.0);
  close.actions.col(6).setConstant(1.0);
  close.execute_steps = 4;
  auto record = co_await env.execute(close);
  REQUIRE(record.has_value());
  CHECK(record->end_pose.at(0).translation().x() == Approx(0.3));  // OSC_POSE: 4 x 5 cm
  REQUIRE(record->gripper_events.size() == 1);
  CHECK(record->gripper_events[0].kind == GripperEventKind::closed);
  CHECK(record->arms.at(0).aperture_mm == 0.0);
  ServoCommand up;
  up.arms.push_back(ArmCommand{0, Eigen::Vector3d(0, 0, 0.01), Eigen::Vector3d::Zero(), 1.0});
  auto snap = co_await env.snapshot();
  REQUIRE(snap.has_value());
  auto arms = co_await env.servo(up);
  REQUIRE(arms.has_value());
  CHECK(arms->at(0).ee_pose.translation().z() == Approx(1.01));
  auto restored = co_await env.restore(*snap);
  REQUIRE(restored.has_value());
  auto back = co_await env.observe();
  REQUIRE(back.has_value());
  CHECK(back->arms.at(0).ee_pose.translation().z() == Approx(1.0));
  RemoteOracle<RealClock> oracle(http, co.clock, service.oracle_url, env.session());
  auto success = co_await oracle.refresh();
  REQUIRE(success.has_value());
  CHECK_FALSE(*success);
  ::unsetenv("PYTHONPATH");
}
