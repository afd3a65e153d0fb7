#pragma once
// The judge's repair vocabulary as value types. A plan segment is a short list of steps; a repair is at
// most 3 segments and 8 steps in all (rules/repair_rules.hpp). The names the judge writes are here, once.
#include <Eigen/Core>
#include <algorithm>
#include <array>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <variant>
#include <vector>

#include "spotter/core/names.hpp"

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
template <>
struct enum_names<GripperCommand> {
  static constexpr std::array<std::string_view, 2> names{"open", "close"};
};
static_assert(names_every_enumerator(GripperCommand::close));
struct SetGripper {
  GripperCommand command = GripperCommand::open;
};
enum class RetreatTarget { takeover_pose, pregrasp_anchor, chunk_pose };
template <>
struct enum_names<RetreatTarget> {  // as the judge writes them in "to"
  static constexpr std::array<std::string_view, 3> names{"takeover_pose", "pregrasp_anchor", "chunk"};
};
static_assert(names_every_enumerator(RetreatTarget::chunk_pose));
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

/// The primitives' names as they appear in the judge's JSON, in the order of the Primitive variant.
inline constexpr std::array<std::string_view, 9> op_names{
    "move_to", "move_by", "lift", "rotate_wrist", "set_gripper", "retreat", "move_both_arms", "act", "hand_back"};
static_assert(op_names.size() == std::variant_size_v<Primitive>);

inline std::string_view op_name(const Primitive& op) { return op_names[op.index()]; }

/// The KIND of a repair, defined once and computed the same way for a repair whose expectation failed and for
/// the one proposed next: the operations of the plan the judge proposed with its intervene verdict (the first
/// segment; later segments are continuations chosen while watching it run), in order, with runs of the same
/// operation merged, each with the choice that changes what the motion does (open or close, the retreat target,
/// the sense of a rotation, an arm other than the first). Numbers, pixels and cameras are offsets, not kinds:
/// three short hops are one move, and aiming at the same object from the other camera is a new offset of the
/// same move.
struct RepairKind {
  /// One operation of a kind: which primitive, the choice that changes what it does, and the arm.
  struct Operation {
    std::uint8_t op = 0;      // index in op_names
    std::int8_t choice = -1;  // open/close, the retreat target, or the rotation's sense (0 +, 1 -); -1 none
    std::uint8_t arm = 0;
    friend bool operator==(const Operation&, const Operation&) = default;
  };
  std::vector<Operation> operations;

  bool empty() const noexcept { return operations.empty(); }
  /// As the judge is told it: "retreat:pregrasp_anchor, set_gripper:open, move_to".
  std::string text() const {
    std::string out;
    for (const auto& o : operations) {
      if (!out.empty()) out += ", ";
      out += op_names[o.op];
      if (o.choice >= 0) {
        out += ':';
        if (op_names[o.op] == "set_gripper")
          out += to_string(static_cast<GripperCommand>(o.choice));
        else if (op_names[o.op] == "retreat")
          out += to_string(static_cast<RetreatTarget>(o.choice));
        else
          out += o.choice == 0 ? "+" : "-";
      }
      if (o.arm != 0) out += "@arm" + std::to_string(o.arm);
    }
    return out;
  }
  friend bool operator==(const RepairKind&, const RepairKind&) = default;
};

inline RepairKind repair_kind(const Segment& proposed) {
  RepairKind kind;
  kind.operations.reserve(proposed.steps.size());
  for (const auto& step : proposed.steps) {
    RepairKind::Operation o;
    o.op = static_cast<std::uint8_t>(step.op.index());
    if (const auto* gripper = std::get_if<SetGripper>(&step.op)) o.choice = static_cast<std::int8_t>(gripper->command);
    if (const auto* retreat = std::get_if<Retreat>(&step.op)) o.choice = static_cast<std::int8_t>(retreat->target);
    if (const auto* rotate = std::get_if<RotateWrist>(&step.op)) o.choice = rotate->angle_rad >= 0 ? 0 : 1;
    o.arm = static_cast<std::uint8_t>(std::clamp(step.arm, 0, 255));
    if (kind.operations.empty() || !(kind.operations.back() == o)) kind.operations.push_back(o);
  }
  return kind;
}

}  // namespace spotter
