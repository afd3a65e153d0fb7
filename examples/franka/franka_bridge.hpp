#pragma once
// The robot-side interface of the Franka Research 3 example: a small ZeroMQ bridge next to libfranka.
//
// Why ZeroMQ: the stacks Franka learning labs already run put a ZeroMQ server on the robot's real-time PC and talk
// to it from the GPU machine — DROID's robot server (zerorpc over ZeroMQ), deoxys (ZeroMQ + protobuf). ROS 2
// (franka_ros2) is the other common choice, but it is not in Debian's archive and brings its own executor; a bridge
// with three messages is something a lab writes in an afternoon inside its existing libfranka (or franka_ros2)
// node. The bridge, not spotter, owns the 1 kHz loop.
//
// Transport: one ZeroMQ REQ/REP socket (tcp://ROBOT_PC:5555), one JSON request per reply.
//   {"op": "state"}
//   {"op": "target", "seq": n, "pose": [16 numbers, row-major 4x4, base frame, metres], "gripper": -1..1,
//    "hold_after_ms": 200}
//   {"op": "stop", "reason": "..."}       the software emergency stop: latched until the operator resumes
//   {"op": "resume"}                      the operator's, after an emergency stop (never sent by the adapter)
// Every reply is the state:
//   {"ok": true|false, "error": "...", "mode": "idle" | "tracking" | "holding" | "stopped", "seq": last target,
//    "pose": [16], "gripper_width_m": w, "external_force_n": [fx, fy, fz] (libfranka's O_F_ext_hat_K),
//    "time_s": t, "stop_reason": "..."}
// What the bridge must do (the fake in fake_bridge.hpp does it, tests/robot/franka_test.cpp checks it):
//   - track each target with its Cartesian impedance controller, within its own velocity limits;
//   - the WATCHDOG: when no target arrived for hold_after_ms, hold the current pose (mode "holding") — a runtime
//     that stopped sending (crashed, killed, stuck) leaves the arm still, not moving toward a stale target. A
//     later target moves it again (the adapter always sends targets relative to the measured pose);
//   - "stop": stop at once (libfranka: robot.stop(), then hold) and refuse targets until "resume".
#include <fmt/format.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <string>

#include "spotter/codec/json.hpp"
#include "spotter/codec/json_escape.hpp"
#include "spotter/core/error.hpp"
#include "spotter/core/names.hpp"

namespace spotter::franka {

enum class BridgeMode { idle, tracking, holding, stopped };
}  // namespace spotter::franka
template <>
struct spotter::enum_names<spotter::franka::BridgeMode> {
  static constexpr std::array<std::string_view, 4> names{"idle", "tracking", "holding", "stopped"};
};
static_assert(spotter::names_every_enumerator(spotter::franka::BridgeMode::stopped));
namespace spotter::franka {

struct BridgeState {
  bool ok = true;
  std::string error;
  BridgeMode mode = BridgeMode::idle;
  std::int64_t seq = 0;
  Eigen::Isometry3d pose = Eigen::Isometry3d::Identity();
  double gripper_width_m = 0.08;
  Eigen::Vector3d external_force_n = Eigen::Vector3d::Zero();
  double time_s = 0;
  std::string stop_reason;
};

inline std::string pose_json(const Eigen::Isometry3d& pose) {
  std::string out = "[";
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) out += fmt::format("{}{}", r + c == 0 ? "" : ",", pose.matrix()(r, c));
  return out + "]";
}

inline result<Eigen::Isometry3d> pose_of_json(const json::Value* v) {
  if (v == nullptr || !v->is_array() || v->array().size() != 16)
    return fail(errc::invalid_reply, "'pose' is not 16 numbers");
  Eigen::Isometry3d pose;
  for (int i = 0; i < 16; ++i) {
    const json::Value& x = v->array()[static_cast<std::size_t>(i)];
    if (!x.is_number() || !std::isfinite(x.number())) return fail(errc::invalid_reply, "'pose' holds a non-number");
    pose.matrix()(i / 4, i % 4) = x.number();
  }
  return pose;
}

inline std::string state_json(const BridgeState& s) {
  std::string out =
      fmt::format(R"({{"ok":{},"mode":"{}","seq":{},"pose":{},"gripper_width_m":{},)", s.ok ? "true" : "false",
                  to_string(s.mode), s.seq, pose_json(s.pose), s.gripper_width_m);
  out += fmt::format(R"("external_force_n":[{},{},{}],"time_s":{},"error":)", s.external_force_n.x(),
                     s.external_force_n.y(), s.external_force_n.z(), s.time_s);
  append_json_string(out, s.error);
  out += ",\"stop_reason\":";
  append_json_string(out, s.stop_reason);
  return out + "}";
}

inline result<BridgeState> parse_state(std::string_view text) {
  auto v = json::parse(text);
  if (!v || !v->is_object()) return fail(errc::invalid_reply, "the bridge's reply is not a JSON object");
  BridgeState s;
  const json::Value* ok = v->find("ok");
  const json::Value* mode = v->find("mode");
  if (ok == nullptr || !ok->is_bool() || mode == nullptr || !mode->is_string())
    return fail(errc::invalid_reply, "the bridge's reply has no 'ok' or 'mode'");
  s.ok = ok->boolean();
  s.mode = from_string<BridgeMode>(mode->string()).value_or(BridgeMode::idle);
  auto pose = pose_of_json(v->find("pose"));
  if (!pose) return unexpected{pose.error()};
  s.pose = *pose;
  if (const json::Value* x = v->find("seq"); x != nullptr && x->is_number())
    s.seq = static_cast<std::int64_t>(x->number());
  if (const json::Value* x = v->find("gripper_width_m"); x != nullptr && x->is_number())
    s.gripper_width_m = x->number();
  if (const json::Value* x = v->find("time_s"); x != nullptr && x->is_number()) s.time_s = x->number();
  if (const json::Value* f = v->find("external_force_n"); f != nullptr && f->is_array() && f->array().size() == 3)
    for (int i = 0; i < 3; ++i)
      if (f->array()[static_cast<std::size_t>(i)].is_number())
        s.external_force_n[i] = f->array()[static_cast<std::size_t>(i)].number();
  if (const json::Value* e = v->find("error"); e != nullptr && e->is_string()) s.error = e->string();
  if (const json::Value* r = v->find("stop_reason"); r != nullptr && r->is_string()) s.stop_reason = r->string();
  return s;
}

/// The bridge's watchdog as a pure function of time (what the real bridge runs in its loop): holding once no
/// target arrived for `hold_after`.
class Watchdog {
 public:
  void fed(std::chrono::nanoseconds now, std::chrono::nanoseconds hold_after) {
    last_ = now;
    hold_after_ = hold_after;
    armed_ = true;
  }
  /// Whether it has fired by `now` (it stays fired until fed again).
  bool fired(std::chrono::nanoseconds now) const { return armed_ && now - last_ > hold_after_; }

 private:
  std::chrono::nanoseconds last_{0}, hold_after_{0};
  bool armed_ = false;
};

}  // namespace spotter::franka
