#pragma once
// A kinematic test double of a robot for the primitive executor: arms that move as commanded (or as a
// scripted dynamics says), a gripper whose closed aperture is scripted (0 mm: nothing in it), a contact force
// script, and one downward-looking camera over a flat table with exact depth. It models CartesianControl and
// DepthSensing; it simulates no physics.
#include <Eigen/Geometry>
#include <cmath>
#include <functional>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/concepts.hpp"

namespace spotter::testing {

/// A camera at `eye` looking straight down (-z), OpenCV axes, square pixels.
inline CameraModel downward_camera(const Eigen::Vector3d& eye, int size_px = 128, double focal_px = 100.0) {
  CameraModel camera;
  camera.width = camera.height = size_px;
  camera.intrinsics << focal_px, 0, size_px / 2.0, 0, focal_px, size_px / 2.0, 0, 0, 1;
  Eigen::Matrix3d r;
  r << 1, 0, 0, 0, -1, 0, 0, 0, -1;  // camera x = world x, camera y = -world y, optical axis = -world z
  camera.world_from_camera = Eigen::Isometry3d::Identity();
  camera.world_from_camera.linear() = r;
  camera.world_from_camera.translation() = eye;
  camera.far_m = 5.0;
  return camera;
}

/// Exact depth of the plane z = plane_z for every pixel of `camera` (row 0 at the top).
inline DepthImage plane_depth(const CameraModel& camera, double plane_z) {
  auto data = std::shared_ptr<float[]>(new float[static_cast<std::size_t>(camera.width * camera.height)]);
  const Eigen::Matrix3d k_inv = camera.intrinsics.inverse();
  for (int r = 0; r < camera.height; ++r)
    for (int c = 0; c < camera.width; ++c) {
      const Eigen::Vector3d ray = camera.world_from_camera.linear() * (k_inv * Eigen::Vector3d(c, r, 1));
      const double depth = (plane_z - camera.world_from_camera.translation().z()) / ray.z();
      data[static_cast<std::size_t>(r * camera.width + c)] = depth > 0 ? static_cast<float>(depth) : 0.0f;
    }
  return DepthImage{camera.width, camera.height, data};
}

class KinematicArm {
 public:
  explicit KinematicArm(int arms = 1)
      : poses_(static_cast<std::size_t>(arms), Eigen::Isometry3d::Identity()),
        gripper_(static_cast<std::size_t>(arms), -1.0) {
    for (auto& p : poses_) p.translation() = Eigen::Vector3d(0.4, 0.0, 0.3);
  }

  /// Where an arm ends up after a commanded translation (default: exactly as commanded).
  std::function<Eigen::Vector3d(int arm, const Eigen::Vector3d& from, const Eigen::Vector3d& delta)> dynamics =
      [](int, const Eigen::Vector3d& from, const Eigen::Vector3d& delta) { return Eigen::Vector3d(from + delta); };
  /// Contact force at the fingers at a position [N].
  std::function<double(int arm, const Eigen::Vector3d& at)> contact_force = [](int, const Eigen::Vector3d&) {
    return 0.0;
  };
  double closed_aperture_mm = 0.0;  // what a closed gripper reads: 0 = nothing between the fingers
  double open_aperture_mm = 80.0;
  CameraModel camera = downward_camera(Eigen::Vector3d(0.5, 0.0, 1.0));
  double table_z_m = 0.0;
  std::function<bool(std::string_view camera)> depth_fails = [](std::string_view) { return false; };

  void place(int arm, const Eigen::Vector3d& at) { poses_[static_cast<std::size_t>(arm)].translation() = at; }
  void grip(int arm, double command) { gripper_[static_cast<std::size_t>(arm)] = command; }
  std::int64_t servo_steps() const noexcept { return servo_steps_; }
  const Eigen::Isometry3d& pose(int arm) const { return poses_[static_cast<std::size_t>(arm)]; }

  task<result<Observation>> observe() {
    Observation o;
    o.arms = states();
    co_return o;
  }
  task<result<ChunkRecord>> execute(const ActionChunk& chunk) {
    ChunkRecord record;
    record.start_pose = {poses_.front()};
    record.first_step = 0;
    record.end_step = chunk.execute_steps;
    record.end_pose = {poses_.front()};
    co_return record;
  }
  task<result<std::vector<ArmState>>> servo(const ServoCommand& command) {
    ++servo_steps_;
    for (const auto& arm : command.arms) {
      auto& pose = poses_.at(static_cast<std::size_t>(arm.arm));
      pose.translation() = dynamics(arm.arm, pose.translation(), arm.delta_position_m);
      if (arm.delta_rotation_rad.norm() > 0)
        pose.linear() =
            Eigen::AngleAxisd(arm.delta_rotation_rad.norm(), arm.delta_rotation_rad.normalized()) * pose.linear();
      gripper_[static_cast<std::size_t>(arm.arm)] = arm.gripper;
    }
    co_return states();
  }
  task<result<DepthImage>> depth(std::string_view name) {
    if (name != "top") co_return fail(errc::invalid_input, "unknown camera \"" + std::string(name) + "\"");
    if (depth_fails(name)) co_return DepthImage{camera.width, camera.height, blank_depth()};
    co_return plane_depth(camera, table_z_m);
  }
  result<CameraModel> camera_model(std::string_view name) {
    if (name != "top") return fail(errc::invalid_input, "unknown camera \"" + std::string(name) + "\"");
    return camera;
  }

 private:
  std::shared_ptr<float[]> blank_depth() const {
    auto data = std::shared_ptr<float[]>(new float[static_cast<std::size_t>(camera.width * camera.height)]);
    for (int i = 0; i < camera.width * camera.height; ++i) data[static_cast<std::size_t>(i)] = 0.0f;
    return data;
  }
  std::vector<ArmState> states() const {
    std::vector<ArmState> out;
    for (std::size_t a = 0; a < poses_.size(); ++a) {
      ArmState s;
      s.ee_pose = poses_[a];
      s.aperture_mm = gripper_[a] > 0 ? closed_aperture_mm : open_aperture_mm;
      s.contact_force_n = contact_force(static_cast<int>(a), poses_[a].translation());
      out.push_back(s);
    }
    return out;
  }
  std::vector<Eigen::Isometry3d> poses_;
  std::vector<double> gripper_;
  std::int64_t servo_steps_ = 0;
};

}  // namespace spotter::testing
