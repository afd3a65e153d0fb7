#pragma once
// The simulator-service protocol, version 1 (docs/simulator-protocol.md): HTTP/1.1, bodies are NPZ archives
// (numpy's own format; stored, not deflated) whose "__metadata__" entry is UTF-8 JSON carrying
// {"protocol": "spotter-sim", "version": 1}; GET /v1/info and every error are JSON. These are the codec pieces
// both sides of spotter use (the RemoteEnv client and `spotter serve-world`); python/spotter_sim_server.py speaks
// the same protocol with numpy.
#include <Eigen/Geometry>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/backends/policy/tabletop_truth.hpp"
#include "spotter/codec/json.hpp"
#include "spotter/codec/npz.hpp"
#include "spotter/core/arm_state.hpp"
#include "spotter/core/camera.hpp"
#include "spotter/core/chunk_recorder.hpp"
#include "spotter/core/error.hpp"
#include "spotter/core/image.hpp"

namespace spotter::simservice {

inline constexpr std::string_view protocol_name = "spotter-sim";
inline constexpr int protocol_version = 1;
inline constexpr std::string_view npz_content_type = "application/vnd.spotter.sim+npz";
inline constexpr std::size_t max_body_bytes = 64u << 20;  // either direction

struct CameraSpec {
  std::string name;
  int width = 0;   // [px]
  int height = 0;  // [px]
};

struct TaskInfo {
  std::string id;
  std::string instruction;
  int official_steps = 300;  // the task's step limit at 1.0x
  std::string object;        // what the task grasps, as the oracle's grasp names it (empty: nothing, or not said)
};

/// GET /v1/info: what the service simulates and its conventions.
struct WorldInfo {
  std::string simulator;  // e.g. "spotter-tabletop", "robosuite"
  std::vector<CameraSpec> cameras;
  int arms = 1;
  int action_dims = 7;  // per arm: [dx, dy, dz, rx, ry, rz, gripper]
  double control_rate_hz = 20.0;
  ActionScales scales;
  Eigen::AlignedBox3d workspace{Eigen::Vector3d(-1, -1, 0), Eigen::Vector3d(1, 1, 1)};  // where repairs may move [m]
  std::vector<TaskInfo> tasks;
  int max_sessions = 1;
  bool truth = false;  // the oracle port serves the scripted stand-in's privileged state
  bool grasp = false;  // the oracle port serves the task's object and whether it is held (any policy's experiments)
};
std::string info_json(const WorldInfo& info);
result<WorldInfo> parse_info(std::string_view body);

/// A decoded request or reply: its metadata object and its arrays.
struct Message {
  json::Value meta;
  std::vector<npz::NamedArray> arrays;
  const npz::Array* find(std::string_view name) const { return npz::find(arrays, name); }
  /// A metadata field, or null.
  const json::Value* field(std::string_view name) const { return meta.find(name); }
};

/// An NPZ body: `meta_fields` are JSON members without braces ("" for none); protocol and version are added.
std::string encode_message(std::string_view meta_fields, std::vector<npz::NamedArray> arrays);
/// Decodes a body, checking the protocol name and version; errors name `method`.
result<Message> decode_message(std::string_view method, std::string_view body);

/// The JSON error body: {"error": {"method", "code", "message"}}.
std::string error_json(std::string_view method, std::string_view code, std::string_view message);
/// An error reply's HTTP status and body as a spotter error naming the method (a non-JSON body is quoted).
error error_of_reply(std::string_view method, long status, std::string_view body);

// ---- arrays ----------------------------------------------------------------------------------------------------
// Arm i: "arm/<i>/ee_pose" f8[4,4], "arm/<i>/aperture_mm" f8[], "arm/<i>/force_n" f8[], "arm/<i>/joints" f8[J],
// "arm/<i>/gripper_command" f8[]. Camera: "camera/<name>/intrinsics" f8[3,3], "camera/<name>/extrinsics" f8[4,4]
// (world_from_camera, OpenCV axes), "camera/<name>/far_m" f8[], "camera/<name>/size" i8[2] (height, width).
// Images "image/<camera>" u1[H,W,3] (row 0 at the top), depth "depth/<camera>" f4[H,W] (linear metres).

npz::Array pose_array(const Eigen::Isometry3d& pose);
result<Eigen::Isometry3d> pose_of(const npz::Array& array, std::string_view name);
void put_arm(std::vector<npz::NamedArray>& out, int arm, const ArmState& state, double gripper_command);
struct ArmReading {
  ArmState state;
  double gripper_command = -1.0;
};
result<ArmReading> get_arm(const Message& m, int arm, std::string_view method);
void put_camera(std::vector<npz::NamedArray>& out, std::string_view name, const CameraModel& model);
result<CameraModel> get_camera(const Message& m, std::string_view name, std::string_view method);
npz::Array image_array(const Image& image);
result<Image> image_of(const npz::Array& array, std::string_view name);
npz::Array depth_array(const DepthImage& depth);
result<DepthImage> depth_of(const npz::Array& array, std::string_view name);
/// A required integer metadata field.
result<std::int64_t> integer_field(const Message& m, std::string_view name, std::string_view method);

/// The scripted stand-in's privileged state ("truth/..."), for the oracle port of `spotter serve-world`.
void put_truth(std::vector<npz::NamedArray>& out, const policy::TabletopTruth& truth);
result<policy::TabletopTruth> get_truth(const Message& m);

/// The oracle port's grasp reply, for the experiments on any service: the task's object (meta "object"), its
/// position "grasp/position" f8[3] [m] and "grasp/held" f8[] (1: the arm the object is for holds it), beside every
/// arm's state.
struct GraspReading {
  std::string object;
  Eigen::Vector3d position = Eigen::Vector3d::Zero();
  bool held = false;
  std::vector<ArmReading> arms;
};
void put_grasp(std::vector<npz::NamedArray>& out, const Eigen::Vector3d& position, bool held);
result<GraspReading> get_grasp(const Message& m, int arms);

}  // namespace spotter::simservice
