#pragma once
// A Franka Research 3 as a spotter Environment with CartesianControl, over the ZeroMQ bridge of franka_bridge.hpp.
// An EXAMPLE adapter (not part of the library): it has not run against a real arm here, only against the loopback
// fake of the bridge (fake_bridge.hpp, tests/robot/franka_test.cpp).
//
// Safety, in this order, before every target leaves the adapter:
//   1. speed: a step's translation is capped at max_speed / control rate, its rotation at max_rotation / rate;
//   2. workspace: the target is clamped into the box (a policy that points outside slides along the wall);
//   3. force: a measured external force above max_force sends the emergency stop and fails the call
//      (errc::unsafe_motion), so the episode ends; the bridge stays stopped until the operator resumes it;
//   4. watchdog: every target tells the bridge to hold after hold_after_ms without a newer one, so the arm stops
//      when the runtime stops sending (killed, crashed, waiting on a judge);
//   5. emergency_stop(): the software stop path (also on SIGINT in examples/07_franka_robot.cpp). The hardware
//      button remains the real emergency stop.
#include <fmt/format.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <asio/thread_pool.hpp>
#include <chrono>
#include <memory>
#include <optional>
#include <string>
#include <zmq.hpp>

#include "franka/franka_bridge.hpp"
#include "spotter/concepts.hpp"
#include "spotter/core/chunk_recorder.hpp"
#include "spotter/runtime/clock.hpp"
#include "spotter/runtime/offload.hpp"

// g++ 12 reports a false -Wmismatched-new-delete for coroutine frames (their operator delete against their operator
// new), as in tests/co_test.hpp: a compiler bug, not a mismatch.
#if defined(__GNUC__) && !defined(__clang__) && __GNUC__ < 13
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
#endif

namespace spotter::franka {

struct SafetyLimits {
  Eigen::AlignedBox3d workspace{Eigen::Vector3d(0.25, -0.35, 0.02), Eigen::Vector3d(0.75, 0.35, 0.60)};  // base [m]
  double max_speed_m_s = 0.25;                   // end-effector translation
  double max_rotation_rad_s = 1.0;               // end-effector rotation
  double max_force_n = 25.0;                     // external force at the end effector: above it, the emergency stop
  std::chrono::milliseconds hold_after{200};     // the bridge's watchdog
  std::chrono::milliseconds reply_timeout{100};  // one request to the bridge
};

struct FrankaOptions {
  std::string bridge = "tcp://172.16.0.2:5555";
  double control_rate_hz = 20.0;
  ActionScales scales{0.05, 0.5, 8};  // OSC_POSE convention: delta xyz x 5 cm, axis-angle x 0.5 rad
  double gripper_open_width_m = 0.08;
  SafetyLimits limits;
};

/// What the safety layer did so far (reported by the example, checked by the tests).
struct SafetyReport {
  int speed_limited_steps = 0;
  int workspace_clamped_steps = 0;
  int holds = 0;  // hold() calls (a cancelled episode's soft stop)
  bool emergency_stopped = false;
  std::string stop_reason;
};

/// The pure part: the target a commanded step becomes, after the speed cap and the workspace clamp.
struct SafeTarget {
  Eigen::Isometry3d pose;
  bool speed_limited = false;
  bool clamped = false;
};
inline SafeTarget safe_target(const Eigen::Isometry3d& now, Eigen::Vector3d delta_m, Eigen::Vector3d rotation_rad,
                              const SafetyLimits& limits, double rate_hz) {
  SafeTarget t;
  const double max_step = limits.max_speed_m_s / rate_hz, max_turn = limits.max_rotation_rad_s / rate_hz;
  if (!delta_m.allFinite()) delta_m.setZero();
  if (!rotation_rad.allFinite()) rotation_rad.setZero();
  if (delta_m.norm() > max_step) {
    delta_m *= max_step / delta_m.norm();
    t.speed_limited = true;
  }
  if (rotation_rad.norm() > max_turn) {
    rotation_rad *= max_turn / rotation_rad.norm();
    t.speed_limited = true;
  }
  Eigen::Vector3d p = now.translation() + delta_m;
  const Eigen::Vector3d inside = p.cwiseMax(limits.workspace.min()).cwiseMin(limits.workspace.max());
  t.clamped = (inside - p).norm() > 1e-12;
  t.pose = Eigen::Isometry3d::Identity();
  t.pose.translation() = inside;
  const double angle = rotation_rad.norm();
  t.pose.linear() =
      (angle > 0 ? Eigen::AngleAxisd(angle, rotation_rad / angle).toRotationMatrix() : Eigen::Matrix3d::Identity()) *
      now.linear();
  return t;
}

template <class Clock>
class FrankaEnv {
 public:
  FrankaEnv(Clock& clock, FrankaOptions options) : clock_(clock), options_(std::move(options)) {}
  FrankaEnv(const FrankaEnv&) = delete;
  FrankaEnv& operator=(const FrankaEnv&) = delete;

  /// Reads the arm's state (and checks the bridge answers and is not stopped).
  task<result<Observation>> observe() {
    auto s = co_await exchange(R"({"op":"state"})");
    if (!s) co_return unexpected{s.error()};
    Observation o;
    o.step = steps_;
    o.arms.push_back(arm_state(*s));
    co_return o;  // cameras: add your camera driver's images here
  }

  task<result<ChunkRecord>> execute(const ActionChunk& chunk) {
    if (chunk.actions.cols() < 7) co_return fail(errc::invalid_input, "Franka actions are 7-D");
    if (!state_) {
      auto first = co_await exchange(R"({"op":"state"})");
      if (!first) co_return unexpected{first.error()};
    }
    ChunkRecorder recorder(arm_state(*state_), command_, steps_, options_.scales);
    for (int i = 0; i < chunk.execute_steps; ++i) {
      const Eigen::Matrix<double, 7, 1> a = chunk.actions.row(i).head<7>().transpose();
      const Eigen::Vector3d dp = a.head<3>().cwiseMax(-1).cwiseMin(1) * options_.scales.translation_m;
      const Eigen::Vector3d dr = a.segment<3>(3).cwiseMax(-1).cwiseMin(1) * options_.scales.rotation_rad;
      auto s = co_await step(dp, dr, a[6]);
      if (!s) co_return unexpected{s.error()};
      recorder.stepped(a, arm_state(*s), command_, steps_);
    }
    co_return std::move(recorder).finish(arm_state(*state_), command_, steps_);
  }

  task<result<std::vector<ArmState>>> servo(const ServoCommand& command) {
    if (!state_) {
      auto first = co_await exchange(R"({"op":"state"})");
      if (!first) co_return unexpected{first.error()};
    }
    for (const auto& arm : command.arms) {
      if (arm.arm != 0) co_return fail(errc::invalid_input, "the Franka has one arm, arm 0");
      auto s = co_await step(arm.delta_position_m, arm.delta_rotation_rad, arm.gripper);
      if (!s) co_return unexpected{s.error()};
    }
    co_return std::vector<ArmState>{arm_state(*state_)};
  }

  /// After a cancellation (spotter::Holds): one zero-motion target through the safety layer, the gripper as
  /// commanded; the bridge's watchdog then holds the arm when no newer target comes. A soft stop: unlike
  /// emergency_stop(), the bridge takes targets again at once.
  task<result<void>> hold() {
    if (!state_) {
      auto first = co_await exchange(R"({"op":"state"})");
      if (!first) co_return unexpected{first.error()};
    }
    ++report_.holds;
    auto s = co_await step(Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero(), command_);
    if (!s) co_return unexpected{s.error()};
    co_return ok();
  }

  /// The software emergency stop: the bridge stops the arm and refuses targets until the operator resumes it.
  task<result<void>> emergency_stop(std::string reason) {
    report_.emergency_stopped = true;
    report_.stop_reason = reason;
    std::string request = R"({"op":"stop","reason":)";
    append_json_string(request, reason);
    auto s = co_await exchange(request + "}");
    if (!s) co_return unexpected{s.error()};
    co_return ok();
  }

  const SafetyReport& safety() const noexcept { return report_; }
  std::int64_t steps() const noexcept { return steps_; }

 private:
  ArmState arm_state(const BridgeState& s) const {
    ArmState a;
    a.ee_pose = s.pose;
    a.aperture_mm = 1000.0 * s.gripper_width_m;
    a.contact_force_n = s.external_force_n.norm();
    return a;
  }

  // One 20 Hz control step through the safety layer; paced on the clock.
  task<result<BridgeState>> step(const Eigen::Vector3d& dp, const Eigen::Vector3d& dr, double gripper) {
    const SafeTarget t = safe_target(state_->pose, dp, dr, options_.limits, options_.control_rate_hz);
    report_.speed_limited_steps += t.speed_limited;
    report_.workspace_clamped_steps += t.clamped;
    command_ = gripper > 0 ? 1.0 : -1.0;
    const auto started = clock_.now();
    auto s = co_await exchange(fmt::format(R"({{"op":"target","seq":{},"pose":{},"gripper":{},"hold_after_ms":{}}})",
                                           ++seq_, pose_json(t.pose), command_, options_.limits.hold_after.count()));
    if (!s) co_return s;
    ++steps_;
    if (s->external_force_n.norm() > options_.limits.max_force_n) {
      const std::string why = fmt::format("external force {:.1f} N exceeds the {:.1f} N limit",
                                          s->external_force_n.norm(), options_.limits.max_force_n);
      auto stopped = co_await emergency_stop(why);
      co_return fail(errc::unsafe_motion,
                     why + (stopped ? ": emergency stop sent" : ": the emergency stop failed too"));
    }
    const duration period = steps_to_duration(1, options_.control_rate_hz);
    if (const duration spent = clock_.now() - started; spent < period) co_await clock_.sleep_for(period - spent);
    co_return s;
  }

  // One request/reply with the bridge, on the adapter's own thread (ZeroMQ sockets block; the io_context must not).
  task<result<BridgeState>> exchange(std::string request) {
    // By reference: g++ 12 double-frees a capture moved into a lambda written inside a co_await (PITFALLS.md).
    auto reply = co_await offload(io_, clock_, [this, &request]() -> result<std::string> {
      try {
        if (!socket_) {
          socket_ = std::make_unique<zmq::socket_t>(context_, zmq::socket_type::req);
          socket_->set(zmq::sockopt::linger, 0);
          socket_->set(zmq::sockopt::rcvtimeo, static_cast<int>(options_.limits.reply_timeout.count()));
          socket_->set(zmq::sockopt::sndtimeo, static_cast<int>(options_.limits.reply_timeout.count()));
          socket_->connect(options_.bridge);
        }
        if (!socket_->send(zmq::buffer(request), zmq::send_flags::none)) throw zmq::error_t();
        zmq::message_t message;
        if (!socket_->recv(message, zmq::recv_flags::none)) {
          socket_.reset();  // a REQ socket without its reply is stuck: start over
          return fail(errc::timeout, fmt::format("the Franka bridge at {} did not answer within {} ms", options_.bridge,
                                                 options_.limits.reply_timeout.count()));
        }
        return message.to_string();
      } catch (const zmq::error_t& e) {
        socket_.reset();
        return fail(errc::unavailable, fmt::format("the Franka bridge at {}: {}", options_.bridge, e.what()));
      }
    });
    if (!reply) co_return unexpected{reply.error()};
    auto s = parse_state(*reply);
    if (!s) co_return unexpected{error{s.error().code, "the Franka bridge: " + s.error().message}};
    if (!s->ok) co_return fail(errc::adapter_failure, "the Franka bridge refused: " + s->error);
    state_ = *s;
    if (s->mode == BridgeMode::stopped && !report_.emergency_stopped)
      co_return fail(errc::unsafe_motion, "the Franka bridge is stopped (" + s->stop_reason + "): resume it first");
    co_return s;
  }

  Clock& clock_;
  FrankaOptions options_;
  zmq::context_t context_{1};
  std::unique_ptr<zmq::socket_t> socket_;
  asio::thread_pool io_{1};  // the socket is used on this thread (declared last: joined before the socket goes)
  std::optional<BridgeState> state_;
  std::int64_t seq_ = 0, steps_ = 0;
  double command_ = -1.0;
  SafetyReport report_;
};

static_assert(CartesianControl<FrankaEnv<VirtualClock>>);

}  // namespace spotter::franka

#if defined(__GNUC__) && !defined(__clang__) && __GNUC__ < 13
#pragma GCC diagnostic pop
#endif
