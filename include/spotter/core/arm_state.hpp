#pragma once
// The proprioceptive state of one arm, as the robot's own sensors report it.
#include <Eigen/Core>
#include <Eigen/Geometry>

namespace spotter {

struct ArmState {
  Eigen::Isometry3d ee_pose = Eigen::Isometry3d::Identity();  // end effector in the world [m]
  double aperture_mm = 0.0;                                   // gripper opening between the fingers [mm]
  Eigen::VectorXd joints;                                     // joint positions [rad or m]
  double contact_force_n = 0.0;                               // force at the fingers [N]
};

}  // namespace spotter
