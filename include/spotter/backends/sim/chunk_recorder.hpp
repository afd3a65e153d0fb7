#pragma once
// Turns the per-step state of a chunk's execution into its ChunkRecord: telemetry sums, gripper events (reported
// once the fingers settle, or at the chunk's end marked unsettled) and boundary poses. The embedded world and the
// simulator-service client both use it, so a chunk executed in-process and one executed through the protocol make
// the same record from the same steps.
#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <optional>
#include <utility>
#include <vector>

#include "spotter/core/arm_state.hpp"
#include "spotter/core/chunk_record.hpp"

namespace spotter::sim {

/// The action convention of a delta end-effector controller (robosuite's OSC_POSE and the embedded world).
struct ActionScales {
  double translation_m = 0.05;            // per unit action per step
  double rotation_rad = 0.5;              // per unit action per step
  std::int64_t gripper_settle_steps = 8;  // the fingers come to rest within this many steps after a command [steps]
};

class ChunkRecorder {
 public:
  /// `start`: the arm before the chunk; `gripper_command`: its latched command; `step`: the world's step count.
  ChunkRecorder(const ArmState& start, double gripper_command, std::int64_t step, ActionScales scales)
      : scales_(scales), previous_(start.ee_pose.translation()), command_(gripper_command) {
    record_.start_pose.push_back(start.ee_pose);
    telemetry_.aperture_start_mm = start.aperture_mm;
    record_.first_step = step;
  }

  /// One control step was taken: the 7-D action sent, the arm after it, the latched gripper command after it and
  /// the world's step count after it.
  void stepped(const Eigen::Matrix<double, 7, 1>& action, const ArmState& now, double gripper_command,
               std::int64_t step) {
    telemetry_.commanded_translation_m += action.head<3>().cwiseMax(-1).cwiseMin(1) * scales_.translation_m;
    telemetry_.commanded_rotation_rad += std::abs(std::clamp(action[5], -1.0, 1.0)) * scales_.rotation_rad;
    telemetry_.achieved_travel_m += (now.ee_pose.translation() - previous_).norm();
    telemetry_.max_contact_force_n = std::max(telemetry_.max_contact_force_n, now.contact_force_n);
    previous_ = now.ee_pose.translation();
    if (gripper_command != command_) {
      command_ = gripper_command;
      if (pending_) record_.gripper_events.push_back(unsettled(*pending_, now));  // overtaken by the next command
      pending_ = GripperEvent{step, command_ > 0 ? GripperEventKind::closed : GripperEventKind::opened, 0.0, 0,
                              now.ee_pose.translation()};
      settle_at_ = step + scales_.gripper_settle_steps;
    }
    if (pending_ && step >= settle_at_) {
      pending_->aperture_mm = now.aperture_mm;
      record_.gripper_events.push_back(*pending_);
      pending_.reset();
    }
  }

  void add_frame(Frame frame) { record_.frames.push_back(std::move(frame)); }

  /// The record, once the chunk has ended with the arm at `end`.
  ChunkRecord finish(const ArmState& end, double gripper_command, std::int64_t step) && {
    // An event belongs to the chunk in which it happened: one still settling is reported here, marked so.
    if (pending_) record_.gripper_events.push_back(unsettled(*pending_, end));
    telemetry_.gripper_command = gripper_command;
    telemetry_.aperture_mm = end.aperture_mm;
    telemetry_.ee_pose_end = end.ee_pose;
    record_.arms.push_back(telemetry_);
    record_.end_pose.push_back(end.ee_pose);
    record_.end_step = step;
    return std::move(record_);
  }

  /// The steps after which a chunk of `steps` samples its frames: the middle (when there is one) and the end.
  static std::vector<int> frame_steps(int steps) {
    if (steps / 2 >= 1 && steps / 2 != steps) return {steps / 2, steps};
    return {steps};
  }

 private:
  static GripperEvent unsettled(GripperEvent event, const ArmState& now) {
    event.aperture_mm = now.aperture_mm;
    event.settled = false;
    return event;
  }

  ActionScales scales_;
  ChunkRecord record_;
  ArmTelemetry telemetry_;
  Eigen::Vector3d previous_;
  double command_;
  std::optional<GripperEvent> pending_;  // a transition whose fingers are still moving
  std::int64_t settle_at_ = 0;
};

}  // namespace spotter::sim
