#pragma once
// A TEST DOUBLE of the Franka bridge (franka_bridge.hpp) on a loopback ZeroMQ socket: a Cartesian point that
// follows targets at a bounded speed, a gripper, a rigid obstacle top (contact force = stiffness x penetration),
// the watchdog (hold after hold_after_ms without a target) and the latched emergency stop. Its time is logical:
// each target advances it by one control period, and a test advances it by hand (advance()) — so the watchdog
// firing is tested without sleeping. It stands in for the interface, not for the robot's dynamics.
#include <atomic>
#include <condition_variable>
#include <mutex>
#include <thread>
#include <zmq.hpp>

#include "franka/franka_bridge.hpp"

namespace spotter::franka {

struct FakeBridgeOptions {
  Eigen::Vector3d start{0.45, 0.0, 0.30};
  double speed_m_s = 0.5;                // the bridge's own tracking speed limit
  double obstacle_top_z = -1.0;          // a rigid surface below this height (none by default) [m]
  double stiffness_n_m = 2000.0;         // contact: 1 cm of penetration reads 20 N
  std::chrono::milliseconds period{50};  // logical time each target advances (20 Hz)
};

class FakeBridge {
 public:
  explicit FakeBridge(FakeBridgeOptions options = {}) : options_(options) {
    state_.pose = Eigen::Isometry3d::Identity();
    state_.pose.linear() = Eigen::Vector3d(1, -1, -1).asDiagonal();  // the gripper points down
    state_.pose.translation() = options_.start;
    target_ = state_.pose;
    socket_.set(zmq::sockopt::linger, 0);
    socket_.bind("tcp://127.0.0.1:*");
    endpoint_ = socket_.get(zmq::sockopt::last_endpoint);
    thread_ = std::thread([this] { serve(); });
  }
  ~FakeBridge() {
    {
      std::lock_guard lock(mute_mutex_);
      running_ = false;
    }
    unmuted_.notify_all();
    thread_.join();
  }
  FakeBridge(const FakeBridge&) = delete;
  FakeBridge& operator=(const FakeBridge&) = delete;

  const std::string& endpoint() const noexcept { return endpoint_; }
  /// Lets logical time pass with no request (the runtime has stopped sending).
  void advance(std::chrono::nanoseconds d) {
    std::lock_guard lock(mutex_);
    update(now_ + d);
  }
  BridgeState state() const {
    std::lock_guard lock(mutex_);
    return state_;
  }
  std::int64_t targets_received() const {
    std::lock_guard lock(mutex_);
    return targets_;
  }
  std::chrono::milliseconds last_hold_after() const {
    std::lock_guard lock(mutex_);
    return hold_after_;
  }
  /// Stops answering (a bridge that hangs), or answers again.
  void mute(bool on) {
    {
      std::lock_guard lock(mute_mutex_);
      muted_ = on;
    }
    unmuted_.notify_all();
  }

 private:
  void serve() {
    while (running_) {
      zmq::pollitem_t item{static_cast<void*>(socket_), 0, ZMQ_POLLIN, 0};
      zmq::poll(&item, 1, std::chrono::milliseconds(5));
      if (!(item.revents & ZMQ_POLLIN)) continue;
      zmq::message_t request;
      if (!socket_.recv(request, zmq::recv_flags::none)) continue;
      {  // a hung bridge: the request waits, unanswered, until unmuted (its reply then goes to a peer long gone)
        std::unique_lock lock(mute_mutex_);
        unmuted_.wait(lock, [this] { return !muted_ || !running_; });
      }
      const std::string reply = handle(request.to_string());
      socket_.send(zmq::buffer(reply), zmq::send_flags::none);
    }
  }

  std::string handle(const std::string& text) {
    std::lock_guard lock(mutex_);
    auto v = json::parse(text);
    const json::Value* op = v && v->is_object() ? v->find("op") : nullptr;
    if (op == nullptr || !op->is_string()) return refuse("the request has no 'op'");
    const std::string& name = op->string();
    if (name == "state") {
      update(now_);
    } else if (name == "target") {
      if (state_.mode == BridgeMode::stopped)
        return refuse("the arm is stopped (" + state_.stop_reason + "): resume first");
      auto pose = pose_of_json(v->find("pose"));
      const json::Value* hold = v->find("hold_after_ms");
      const json::Value* gripper = v->find("gripper");
      const json::Value* seq = v->find("seq");
      if (!pose || hold == nullptr || !hold->is_number() || gripper == nullptr || !gripper->is_number() ||
          seq == nullptr || !seq->is_number())
        return refuse("a target needs 'seq', 'pose', 'gripper' and 'hold_after_ms'");
      update(now_);
      target_ = *pose;
      gripper_ = gripper->number();
      state_.seq = static_cast<std::int64_t>(seq->number());
      state_.mode = BridgeMode::tracking;
      hold_after_ = std::chrono::milliseconds(static_cast<std::int64_t>(hold->number()));
      watchdog_.fed(now_, hold_after_);
      fed_at_ = now_;
      ++targets_;
      update(now_ + options_.period);
    } else if (name == "stop") {
      update(now_);
      state_.mode = BridgeMode::stopped;
      const json::Value* reason = v->find("reason");
      state_.stop_reason = reason != nullptr && reason->is_string() ? reason->string() : "stop";
      target_ = state_.pose;
    } else if (name == "resume") {
      state_.mode = BridgeMode::idle;
      state_.stop_reason.clear();
    } else {
      return refuse("unknown op '" + name + "'");
    }
    return state_json(state_);
  }

  std::string refuse(std::string why) {
    BridgeState s = state_;
    s.ok = false;
    s.error = std::move(why);
    return state_json(s);
  }

  // Moves the point toward its target until `to` (or until the watchdog fires), then sets the sensors.
  void update(std::chrono::nanoseconds to) {
    std::chrono::nanoseconds until = to;
    const bool fires = state_.mode == BridgeMode::tracking && watchdog_.fired(to);
    if (fires) until = std::min(to, fed_at_ + hold_after_);
    if (state_.mode == BridgeMode::tracking) {
      const double dt = std::chrono::duration<double>(until - now_).count();
      const Eigen::Vector3d to_go = target_.translation() - state_.pose.translation();
      const double reach = options_.speed_m_s * std::max(dt, 0.0);
      state_.pose.translation() += to_go.norm() <= reach ? to_go : to_go * (reach / to_go.norm());
      state_.pose.linear() = target_.linear();
    }
    if (fires) {
      state_.mode = BridgeMode::holding;
      target_ = state_.pose;
    }
    now_ = to;
    state_.time_s = std::chrono::duration<double>(now_).count();
    state_.gripper_width_m = gripper_ > 0 ? 0.0 : 0.08;
    const double depth = options_.obstacle_top_z - state_.pose.translation().z();
    state_.external_force_n = Eigen::Vector3d(0, 0, depth > 0 ? options_.stiffness_n_m * depth : 0.0);
  }

  FakeBridgeOptions options_;
  zmq::context_t context_{1};
  zmq::socket_t socket_{context_, zmq::socket_type::rep};
  std::string endpoint_;
  std::atomic<bool> running_{true};
  bool muted_ = false;  // under mute_mutex_
  std::mutex mute_mutex_;
  std::condition_variable unmuted_;
  mutable std::mutex mutex_;
  BridgeState state_;
  Eigen::Isometry3d target_;
  double gripper_ = -1.0;
  Watchdog watchdog_;
  std::chrono::nanoseconds now_{0}, fed_at_{0};
  std::chrono::milliseconds hold_after_{200};
  std::int64_t targets_ = 0;
  std::thread thread_;
};

}  // namespace spotter::franka
