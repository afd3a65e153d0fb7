#pragma once
// The privileged state the scripted stand-in policy reads at a chunk boundary: the embedded world computes it
// (policy::truth_of), a simulator service sends it on its oracle port only. Plain values: no simulator needed.
#include <Eigen/Core>
#include <array>
#include <cstddef>
#include <string_view>
#include <vector>

#include "spotter/core/arm_state.hpp"

namespace spotter::policy {

/// What the scripted stand-in policy reads of the simulator at a chunk boundary (privileged: the policy is a
/// stand-in for a VLA, never the supervisor). A simulator service sends it on its oracle port only.
struct TabletopTruth {
  ArmState arm;
  double gripper_command = -1.0;  // the latched command: -1 open, +1 closed
  Eigen::Vector3d plate = Eigen::Vector3d::Zero();
  Eigen::Vector3d handle = Eigen::Vector3d::Zero();
  static constexpr std::array<std::string_view, 3> object_names{"lime", "cube", "can"};
  std::array<Eigen::Vector3d, 3> objects{};  // in object_names' order [m]
  std::array<bool, 3> held{};                // between arm 0's fingers
  // Arms after the first (a bimanual task), with their latched commands and what each holds.
  std::vector<ArmState> other_arms;
  std::vector<double> other_gripper_commands;
  std::vector<std::array<bool, 3>> other_held;
  /// The same state with arm `k` in the place of arm 0 (what a script for that arm reads).
  TabletopTruth seen_by(int k) const {
    if (k <= 0 || static_cast<std::size_t>(k) > other_arms.size()) return *this;
    TabletopTruth t = *this;
    const auto i = static_cast<std::size_t>(k - 1);
    t.arm = other_arms[i];
    t.gripper_command = other_gripper_commands[i];
    t.held = other_held[i];
    return t;
  }
  Eigen::Vector3d object(std::string_view name) const { return objects[index(name)]; }
  bool holds(std::string_view name) const { return held[index(name)]; }
  static std::size_t index(std::string_view name) {
    for (std::size_t i = 0; i < object_names.size(); ++i)
      if (object_names[i] == name) return i;
    return 0;
  }
};

}  // namespace spotter::policy
