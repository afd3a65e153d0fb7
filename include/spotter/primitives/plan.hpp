#pragma once
// The judge's repair vocabulary as value types. A plan segment is a short list of steps; a repair is at
// most 3 segments and 8 steps in all (rules/budgets.hpp).
#include <Eigen/Core>
#include <optional>
#include <string>
#include <string_view>
#include <variant>
#include <vector>

namespace spotter {

/// One pixel of a named camera, lifted to 3-D with a single depth sample; then raised by dz_m.
struct PixelTarget {
  std::string camera;
  int row = 0;        // [px], row 0 at the top
  int col = 0;        // [px]
  double dz_m = 0.0;  // vertical offset added to the back-projected point [m]
};

struct MoveTo {
  std::variant<Eigen::Vector3d, PixelTarget> target;  // world point [m] or pixel
};
struct MoveBy {
  Eigen::Vector3d offset_m = Eigen::Vector3d::Zero();  // relative displacement in the world frame [m]
};
struct Lift {
  double height_m = 0.0;  // raise the end effector [m]
};
struct RotateWrist {
  double angle_rad = 0.0;  // about the gripper's approach axis [rad]
};
enum class GripperCommand { open, close };
struct SetGripper {
  GripperCommand command = GripperCommand::open;
};
enum class RetreatTarget { takeover_pose, pregrasp_anchor, chunk_pose };
struct Retreat {
  RetreatTarget target = RetreatTarget::takeover_pose;
  int chunk = 0;  // with chunk_pose: the recorded boundary pose at the start of this chunk
};
/// One arm's part of a bimanual move: a target or an offset.
struct ArmMotion {
  std::variant<Eigen::Vector3d, PixelTarget, MoveBy> motion;
};
struct MoveBothArms {
  ArmMotion left;
  ArmMotion right;
};
struct Act {
  int chunks = 1;  // run the policy for this many chunks (screened like any other chunk)
};
struct HandBack {};

using Primitive = std::variant<MoveTo, MoveBy, Lift, RotateWrist, SetGripper, Retreat, MoveBothArms, Act, HandBack>;

struct Step {
  Primitive op;
  int arm = 0;              // which arm (ignored by move_both_arms)
  bool checkpoint = false;  // stop the segment after this step for a judge review
};

struct Segment {
  std::vector<Step> steps;
};

/// The primitive's name as it appears in the judge's JSON ("move_to", "lift", ...).
inline std::string_view op_name(const Primitive& op) {
  constexpr std::string_view names[] = {"move_to", "move_by",        "lift", "rotate_wrist", "set_gripper",
                                        "retreat", "move_both_arms", "act",  "hand_back"};
  return names[op.index()];
}

/// The KIND of a repair: its sequence of operations, without numbers. A repair after a failed
/// expectation must differ in kind, not just in offsets.
inline std::vector<std::string> repair_kind(const std::vector<Segment>& segments) {
  std::vector<std::string> kind;
  for (const auto& segment : segments)
    for (const auto& step : segment.steps) {
      std::string name(op_name(step.op));
      if (const auto* move = std::get_if<MoveTo>(&step.op))
        if (const auto* pixel = std::get_if<PixelTarget>(&move->target)) name += ":" + pixel->camera;
      if (const auto* retreat = std::get_if<Retreat>(&step.op))
        name += ":" + std::to_string(static_cast<int>(retreat->target));
      if (const auto* gripper = std::get_if<SetGripper>(&step.op))
        name += gripper->command == GripperCommand::open ? ":open" : ":close";
      if (const auto* rotate = std::get_if<RotateWrist>(&step.op)) name += rotate->angle_rad >= 0 ? ":+" : ":-";
      kind.push_back(std::move(name));
    }
  return kind;
}

}  // namespace spotter
