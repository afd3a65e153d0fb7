#pragma once
// A pinhole camera: intrinsics and its pose in the world, in OpenCV axes (x right, y down, z forward).
#include <Eigen/Geometry>

namespace spotter {

struct CameraModel {
  Eigen::Matrix3d intrinsics = Eigen::Matrix3d::Identity();             // K [px]
  Eigen::Isometry3d world_from_camera = Eigen::Isometry3d::Identity();  // camera pose in the world [m]
  int width = 0;                                                        // [px]
  int height = 0;                                                       // [px]
  double far_m = 10.0;                                                  // depth beyond this is no reading [m]
};

}  // namespace spotter
