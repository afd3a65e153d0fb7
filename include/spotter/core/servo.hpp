#pragma once
// One control step of Cartesian control, per arm: what the primitive executor commands.
#include <Eigen/Core>
#include <vector>

namespace spotter {

struct ArmCommand {
  int arm = 0;
  Eigen::Vector3d delta_position_m = Eigen::Vector3d::Zero();    // this step's translation [m]
  Eigen::Vector3d delta_rotation_rad = Eigen::Vector3d::Zero();  // this step's rotation, axis-angle [rad]
  double gripper = -1.0;                                         // -1 open ... +1 close
};

/// One control step for one or both arms (both move in the same step: a synchronous bimanual move).
struct ServoCommand {
  std::vector<ArmCommand> arms;
};

}  // namespace spotter
