// The Franka Research 3 example adapter (examples/franka) against the loopback fake of its ZeroMQ bridge: the
// safety layer (speed cap, workspace clamp, force limit and emergency stop), the watchdog holding the arm when the
// runtime stops sending, a bridge that hangs, and whole episodes through run_episode on the virtual clock.
#include <catch2/catch.hpp>

#include "franka/fake_bridge.hpp"
#include "franka/franka_env.hpp"
#include "spotter/runtime/run.hpp"
#include "spotter/runtime/run_episode.hpp"
#include "spotter/runtime/run_until.hpp"

using namespace spotter;
using namespace spotter::franka;

namespace {

/// TEST DOUBLE policy: the same action every step (a direction at full scale).
struct ConstantPolicy {
  Eigen::Matrix<double, 1, 7> action;
  task<result<ActionChunk>> infer(const Observation&, std::string_view) {
    ActionChunk c;
    c.actions = action.replicate(16, 1);
    c.execute_steps = 8;
    co_return c;
  }
};

FrankaOptions options(const FakeBridge& bridge) {
  FrankaOptions o;
  o.bridge = bridge.endpoint();
  return o;
}

template <class T>
result<T> run(VirtualClock& clock, task<result<T>> work) {
  auto outcome = run_to_completion(clock, std::move(work));
  REQUIRE(outcome.has_value());
  return std::move(*outcome);
}

EpisodeConfig config(std::int64_t steps) {
  EpisodeConfig c;
  c.task_id = "FrankaTest";
  c.instruction = "move";
  c.step_budget = steps;
  c.chunk_steps = 8;
  return c;
}

}  // namespace

TEST_CASE("a commanded step is capped at the speed limit and clamped into the workspace", "[robot][franka]") {
  SafetyLimits limits;
  Eigen::Isometry3d now = Eigen::Isometry3d::Identity();
  now.translation() = Eigen::Vector3d(0.5, 0.0, 0.3);
  const SafeTarget slow = safe_target(now, Eigen::Vector3d(0.005, 0, 0), Eigen::Vector3d::Zero(), limits, 20);
  CHECK_FALSE(slow.speed_limited);
  CHECK_FALSE(slow.clamped);
  CHECK(slow.pose.translation().x() == Approx(0.505));
  const SafeTarget fast = safe_target(now, Eigen::Vector3d(0.05, 0.05, 0), Eigen::Vector3d(0, 0, 0.5), limits, 20);
  CHECK(fast.speed_limited);
  CHECK((fast.pose.translation() - now.translation()).norm() == Approx(0.25 / 20));
  CHECK(Eigen::AngleAxisd(fast.pose.linear() * now.linear().transpose()).angle() == Approx(1.0 / 20));
  now.translation() = Eigen::Vector3d(0.745, 0.0, 0.03);
  const SafeTarget wall = safe_target(now, Eigen::Vector3d(0.01, 0, -0.02), Eigen::Vector3d::Zero(), limits, 20);
  CHECK(wall.clamped);
  CHECK(wall.pose.translation().x() == 0.75);
  CHECK(wall.pose.translation().z() == 0.02);
  const SafeTarget nan = safe_target(now, Eigen::Vector3d(std::nan(""), 0, 0), Eigen::Vector3d::Zero(), limits, 20);
  CHECK(nan.pose.translation() == now.translation());  // a non-finite command does not move
}

TEST_CASE("an episode through the runtime: the policy leads, the arm never leaves the box nor exceeds its speed",
          "[robot][franka]") {
  FakeBridge bridge;
  asio::io_context context;
  VirtualClock clock(context);
  FrankaEnv<VirtualClock> env(clock, options(bridge));
  ConstantPolicy policy{(Eigen::Matrix<double, 1, 7>() << 1, 0.2, 0, 0, 0, 0, -1).finished()};  // 5 cm/step asked
  Trace trace;
  auto outcome = run_to_completion(clock, run_episode(
                                              clock, Robot{env, policy}, [] { return false; }, config(48), trace));
  REQUIRE(outcome.has_value());
  CHECK(outcome->end_reason == EndReason::budget_spent);
  CHECK(outcome->steps_used == 48);
  CHECK(bridge.targets_received() == 48);
  CHECK(env.safety().speed_limited_steps == 48);
  CHECK(env.safety().workspace_clamped_steps > 0);
  const Eigen::Vector3d at = bridge.state().pose.translation();
  CHECK(at.x() == Approx(0.75));  // slid along the wall
  CHECK(SafetyLimits{}.workspace.contains(at));
  CHECK_FALSE(env.safety().emergency_stopped);
  CHECK(bridge.last_hold_after() == std::chrono::milliseconds(200));  // every target arms the watchdog
  CHECK(to_seconds(clock.now()) == Approx(48 / 20.0));                // paced at 20 Hz
}

TEST_CASE("the bridge's watchdog holds the arm when the runtime stops sending", "[robot][franka]") {
  FakeBridge bridge;
  asio::io_context context;
  VirtualClock clock(context);
  FrankaEnv<VirtualClock> env(clock, options(bridge));
  ConstantPolicy policy{(Eigen::Matrix<double, 1, 7>() << 0, 1, 0, 0, 0, 0, -1).finished()};
  auto chunk = run(clock, policy.infer(Observation{}, ""));
  REQUIRE(chunk.has_value());
  REQUIRE(run(clock, env.execute(*chunk)).has_value());
  CHECK(bridge.state().mode == BridgeMode::tracking);
  bridge.advance(std::chrono::milliseconds(150));  // within the 200 ms the last target allowed
  CHECK(bridge.state().mode == BridgeMode::tracking);
  bridge.advance(std::chrono::milliseconds(100));  // 250 ms without a target: the runtime has stopped sending
  CHECK(bridge.state().mode == BridgeMode::holding);

  // A far target, then silence: the arm moves for 200 ms at the bridge's speed, then holds short of it.
  zmq::context_t zmq_context;
  zmq::socket_t raw(zmq_context, zmq::socket_type::req);
  raw.connect(bridge.endpoint());
  Eigen::Isometry3d far = bridge.state().pose;
  const Eigen::Vector3d from = far.translation();
  far.translation().x() -= 0.2;
  const std::string target =
      fmt::format(R"({{"op":"target","seq":99,"pose":{},"gripper":-1,"hold_after_ms":200}})", pose_json(far));
  raw.send(zmq::buffer(target), zmq::send_flags::none);
  zmq::message_t reply;
  REQUIRE(raw.recv(reply, zmq::recv_flags::none));
  bridge.advance(std::chrono::seconds(2));
  const BridgeState held = bridge.state();
  CHECK(held.mode == BridgeMode::holding);
  CHECK((held.pose.translation() - from).norm() == Approx(0.5 * 0.2));  // 200 ms at 0.5 m/s, not the 0.2 m asked
  // The runtime sends again: the arm moves again (from where it holds).
  REQUIRE(run(clock, env.execute(*chunk)).has_value());
  CHECK(bridge.state().mode == BridgeMode::tracking);
}

TEST_CASE("pushing into an obstacle trips the force limit: emergency stop, the episode ends, the bridge stays stopped",
          "[robot][franka]") {
  FakeBridgeOptions fake;
  fake.obstacle_top_z = 0.25;  // a box top 5 cm below the start
  FakeBridge bridge(fake);
  asio::io_context context;
  VirtualClock clock(context);
  FrankaEnv<VirtualClock> env(clock, options(bridge));
  ConstantPolicy down{(Eigen::Matrix<double, 1, 7>() << 0, 0, -1, 0, 0, 0, -1).finished()};
  Trace trace;
  auto outcome = run_to_completion(clock, run_episode(
                                              clock, Robot{env, down}, [] { return false; }, config(80), trace));
  REQUIRE(outcome.has_value());
  CHECK(outcome->end_reason == EndReason::env_failure);
  CHECK_THAT(outcome->end_detail, Catch::Contains("unsafe_motion") && Catch::Contains("exceeds the 25.0 N limit") &&
                                      Catch::Contains("emergency stop sent"));
  CHECK(outcome->steps_used < 80);
  CHECK(env.safety().emergency_stopped);
  const BridgeState stopped = bridge.state();
  CHECK(stopped.mode == BridgeMode::stopped);
  CHECK(stopped.external_force_n.z() > 25.0);
  CHECK(stopped.external_force_n.z() < 25.0 + 2000 * 0.0125 + 1e-9);  // one capped step past the limit at most
  // Nothing moves it until the operator resumes: the next call is refused by the bridge.
  auto chunk = run(clock, down.infer(Observation{}, ""));
  REQUIRE(chunk.has_value());
  auto refused = run(clock, env.execute(*chunk));
  REQUIRE_FALSE(refused.has_value());
  CHECK_THAT(refused.error().message, Catch::Contains("refused") && Catch::Contains("resume first"));
  CHECK(bridge.state().pose.translation() == stopped.pose.translation());
}

TEST_CASE("one servo step goes through the same safety layer, a second arm is refused", "[robot][franka]") {
  FakeBridge bridge;
  asio::io_context context;
  VirtualClock clock(context);
  FrankaEnv<VirtualClock> env(clock, options(bridge));
  ServoCommand fast;
  fast.arms.push_back(ArmCommand{0, Eigen::Vector3d(0.1, 0, 0), Eigen::Vector3d::Zero(), 1.0});
  auto arms = run(clock, env.servo(fast));
  REQUIRE(arms.has_value());
  CHECK(arms->at(0).ee_pose.translation().x() == Approx(0.45 + 0.0125));
  CHECK(arms->at(0).aperture_mm == 0.0);  // closed
  CHECK(env.safety().speed_limited_steps == 1);
  ServoCommand second;
  second.arms.push_back(ArmCommand{1, Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero(), -1.0});
  auto refused = run(clock, env.servo(second));
  REQUIRE_FALSE(refused.has_value());
  CHECK_THAT(refused.error().message, Catch::Contains("one arm"));
}

TEST_CASE("a bridge that does not answer is a timeout naming it, the adapter reconnects when it answers again",
          "[robot][franka]") {
  FakeBridge bridge;
  asio::io_context context;
  VirtualClock clock(context);
  FrankaEnv<VirtualClock> env(clock, options(bridge));
  bridge.mute(true);
  auto silent = run(clock, env.observe());
  REQUIRE_FALSE(silent.has_value());
  CHECK(silent.error().code == errc::timeout);
  CHECK_THAT(silent.error().message,
             Catch::Contains(bridge.endpoint()) && Catch::Contains("did not answer within 100 ms"));
  bridge.mute(false);
  auto back = run(clock, env.observe());
  REQUIRE(back.has_value());
  CHECK(back->arms.at(0).ee_pose.translation().z() == Approx(0.30));
}

TEST_CASE("a cancelled episode holds the arm once through the safety layer, without an emergency stop",
          "[robot][franka][cancel]") {
  FakeBridge bridge;
  asio::io_context context;
  VirtualClock clock(context);
  FrankaEnv<VirtualClock> env(clock, options(bridge));
  ConstantPolicy policy{(Eigen::Matrix<double, 1, 7>() << 0.2, 0, 0, 0, 0, 0, 1).finished()};
  Trace trace;
  auto episode = run_episode(
      clock, Robot{env, policy}, [] { return false; }, config(480), trace);
  auto watchdog = [&]() -> task<int> {  // the stack's watchdog: 1 s of robot time
    co_await clock.sleep_for(std::chrono::seconds(1));
    co_return 0;
  };
  auto outcome = run_to_completion(clock, run_until(std::move(episode), watchdog()));
  REQUIRE(outcome.has_value());
  CHECK(outcome->end_reason == EndReason::cancelled);
  CHECK(env.safety().holds == 1);
  CHECK_FALSE(env.safety().emergency_stopped);  // a soft stop: the bridge takes targets again
  // Every step went through the safety layer as a target: the episode's, those of the chunk the cancellation cut
  // (not in steps_used: no record came back) and the hold's one zero-motion target.
  CHECK(bridge.targets_received() == env.steps());
  CHECK(env.steps() > outcome->steps_used);
  CHECK(bridge.state().gripper_width_m == Approx(0.0));  // the hand stays closed, as commanded
}
