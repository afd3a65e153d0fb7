#pragma once
// Turns the per-step state of a chunk's execution into its ChunkRecord: telemetry sums per arm, gripper events
// (reported once the fingers settle, or at the chunk's end marked unsettled; each names its arm) and boundary poses.
// The embedded world and the simulator-service client both use it, so a chunk executed in-process and one executed
// through the protocol make the same record from the same steps.
#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <optional>
#include <utility>
#include <vector>

#include "spotter/core/arm_state.hpp"
#include "spotter/core/chunk_record.hpp"

namespace spotter {

/// The action convention of a delta end-effector controller (robosuite's OSC_POSE and the embedded world).
struct ActionScales {
  double translation_m = 0.05;            // per unit action per step
  double rotation_rad = 0.5;              // per unit action per step
  std::int64_t gripper_settle_steps = 8;  // the fingers come to rest within this many steps after a command [steps]
};

class ChunkRecorder {
 public:
  /// `start`: each arm before the chunk; `gripper_commands`: their latched commands; `step`: the world's step count.
  ChunkRecorder(const std::vector<ArmState>& start, const std::vector<double>& gripper_commands, std::int64_t step,
                ActionScales scales)
      : scales_(scales), arms_(start.size()) {
    for (std::size_t a = 0; a < start.size(); ++a) {
      record_.start_pose.push_back(start[a].ee_pose);
      arms_[a].telemetry.aperture_start_mm = start[a].aperture_mm;
      arms_[a].previous = start[a].ee_pose.translation();
      arms_[a].command = a < gripper_commands.size() ? gripper_commands[a] : -1.0;
    }
    record_.first_step = step;
  }
  /// One arm.
  ChunkRecorder(const ArmState& start, double gripper_command, std::int64_t step, ActionScales scales)
      : ChunkRecorder(std::vector<ArmState>{start}, std::vector<double>{gripper_command}, step, scales) {}

  /// One control step was taken: the action sent (7 columns per arm), each arm after it, the latched gripper
  /// commands after it and the world's step count after it.
  void stepped(const Eigen::VectorXd& action, const std::vector<ArmState>& now,
               const std::vector<double>& gripper_commands, std::int64_t step) {
    for (std::size_t a = 0; a < arms_.size() && a < now.size() && a < gripper_commands.size(); ++a) {
      const Eigen::Index at = 7 * static_cast<Eigen::Index>(a);
      const Eigen::Matrix<double, 7, 1> arm_action = action.size() >= at + 7
                                                         ? Eigen::Matrix<double, 7, 1>(action.segment<7>(at))
                                                         : Eigen::Matrix<double, 7, 1>::Zero();
      stepped_arm(static_cast<int>(a), arm_action, now[a], gripper_commands[a], step);
    }
  }
  /// One arm.
  void stepped(const Eigen::Matrix<double, 7, 1>& action, const ArmState& now, double gripper_command,
               std::int64_t step) {
    stepped_arm(0, action, now, gripper_command, step);
  }

  void add_frame(Frame frame) { record_.frames.push_back(std::move(frame)); }

  /// The record, once the chunk has ended with the arms at `end`.
  ChunkRecord finish(const std::vector<ArmState>& end, const std::vector<double>& gripper_commands,
                     std::int64_t step) && {
    for (std::size_t a = 0; a < arms_.size() && a < end.size(); ++a) {
      PerArm& arm = arms_[a];
      // An event belongs to the chunk in which it happened: one still settling is reported here, marked so.
      if (arm.pending) record_.gripper_events.push_back(unsettled(*arm.pending, end[a]));
      arm.telemetry.gripper_command = a < gripper_commands.size() ? gripper_commands[a] : arm.command;
      arm.telemetry.aperture_mm = end[a].aperture_mm;
      arm.telemetry.ee_pose_end = end[a].ee_pose;
      record_.arms.push_back(arm.telemetry);
      record_.end_pose.push_back(end[a].ee_pose);
    }
    // Events in the order they happened (arm 0's first at a tie).
    std::stable_sort(record_.gripper_events.begin(), record_.gripper_events.end(),
                     [](const GripperEvent& x, const GripperEvent& y) { return x.step < y.step; });
    record_.end_step = step;
    return std::move(record_);
  }
  /// One arm.
  ChunkRecord finish(const ArmState& end, double gripper_command, std::int64_t step) && {
    return std::move(*this).finish(std::vector<ArmState>{end}, std::vector<double>{gripper_command}, step);
  }

  /// The steps after which a chunk of `steps` samples its frames: the middle (when there is one) and the end.
  static std::vector<int> frame_steps(int steps) {
    if (steps / 2 >= 1 && steps / 2 != steps) return {steps / 2, steps};
    return {steps};
  }

 private:
  struct PerArm {
    ArmTelemetry telemetry;
    Eigen::Vector3d previous = Eigen::Vector3d::Zero();
    double command = -1.0;
    std::optional<GripperEvent> pending;  // a transition whose fingers are still moving
    std::int64_t settle_at = 0;
  };

  void stepped_arm(int index, const Eigen::Matrix<double, 7, 1>& action, const ArmState& now, double gripper_command,
                   std::int64_t step) {
    PerArm& arm = arms_[static_cast<std::size_t>(index)];
    ArmTelemetry& t = arm.telemetry;
    t.commanded_translation_m += action.head<3>().cwiseMax(-1).cwiseMin(1) * scales_.translation_m;
    t.commanded_rotation_rad += std::abs(std::clamp(action[5], -1.0, 1.0)) * scales_.rotation_rad;
    t.achieved_travel_m += (now.ee_pose.translation() - arm.previous).norm();
    t.max_contact_force_n = std::max(t.max_contact_force_n, now.contact_force_n);
    arm.previous = now.ee_pose.translation();
    if (gripper_command != arm.command) {
      arm.command = gripper_command;
      if (arm.pending) record_.gripper_events.push_back(unsettled(*arm.pending, now));  // overtaken by the next
      arm.pending = GripperEvent{step, arm.command > 0 ? GripperEventKind::closed : GripperEventKind::opened, 0.0,
                                 index, now.ee_pose.translation()};
      arm.settle_at = step + scales_.gripper_settle_steps;
    }
    if (arm.pending && step >= arm.settle_at) {
      arm.pending->aperture_mm = now.aperture_mm;
      record_.gripper_events.push_back(*arm.pending);
      arm.pending.reset();
    }
  }

  static GripperEvent unsettled(GripperEvent event, const ArmState& now) {
    event.aperture_mm = now.aperture_mm;
    event.settled = false;
    return event;
  }

  ActionScales scales_;
  ChunkRecord record_;
  std::vector<PerArm> arms_;
};

}  // namespace spotter
