#include "spotter/primitives/back_projection.hpp"

#include <catch2/catch.hpp>
#include <limits>
#include <random>

#include "spotter/testing/kinematic_arm.hpp"

using namespace spotter;

namespace {
CameraModel random_camera(std::mt19937& rng) {
  std::uniform_real_distribution<double> focal(50, 600), unit(-1, 1), pos(-2, 2);
  CameraModel c;
  c.width = 256;
  c.height = 192;
  const double f = focal(rng);
  c.intrinsics << f, 0, 128 + 10 * unit(rng), 0, f * (1 + 0.1 * unit(rng)), 96 + 10 * unit(rng), 0, 0, 1;
  const Eigen::Quaterniond q(Eigen::Vector4d(unit(rng), unit(rng), unit(rng), unit(rng)).normalized());
  c.world_from_camera = Eigen::Isometry3d::Identity();
  c.world_from_camera.linear() = q.toRotationMatrix();
  c.world_from_camera.translation() = Eigen::Vector3d(pos(rng), pos(rng), pos(rng));
  c.far_m = 100;
  return c;
}
}  // namespace

TEST_CASE("back-projection inverts projection within 1e-9 m, in both image conventions", "[primitives][backproject]") {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> unit(-1, 1), depth(0.2, 5.0);
  int checked = 0;
  for (int trial = 0; trial < 2000; ++trial) {
    const CameraModel camera = random_camera(rng);
    // A point in front of the camera, expressed in the world.
    const Eigen::Vector3d in_camera(unit(rng), unit(rng), depth(rng));
    const Eigen::Vector3d world = camera.world_from_camera * in_camera;
    for (auto origin : {ImageOrigin::top_left, ImageOrigin::bottom_left}) {
      const auto projected = project(camera, world, origin);
      REQUIRE(projected.has_value());
      const auto back = back_project(camera, projected->row, projected->col, projected->depth_m, origin);
      REQUIRE(back.has_value());
      CHECK((*back - world).norm() < 1e-9);
      ++checked;
    }
  }
  CHECK(checked == 4000);
}

TEST_CASE("back-projection: analytic cases of a downward camera", "[primitives][backproject]") {
  const CameraModel camera = testing::downward_camera(Eigen::Vector3d(0.5, 0.0, 1.0), 128, 100.0);
  // The principal point at depth 1 m is straight below the camera, on the table.
  auto centre = back_project(camera, 64, 64, 1.0);
  REQUIRE(centre);
  CHECK((*centre - Eigen::Vector3d(0.5, 0.0, 0.0)).norm() < 1e-12);
  // 10 px right is +x; 10 px down (OpenCV) is -y in the world; 0.1 m per 10 px at 1 m with f = 100 px.
  auto right = back_project(camera, 64, 74, 1.0);
  CHECK((*right - Eigen::Vector3d(0.6, 0.0, 0.0)).norm() < 1e-12);
  auto down = back_project(camera, 74, 64, 1.0);
  CHECK((*down - Eigen::Vector3d(0.5, -0.1, 0.0)).norm() < 1e-12);
  // The same pixel named in OpenGL rows (row 0 at the bottom) is row 127 - 74 = 53.
  auto down_gl = back_project(camera, 53, 64, 1.0, ImageOrigin::bottom_left);
  CHECK((*down_gl - *down).norm() < 1e-12);
  // From the depth image of the table: every pixel lands on z = 0.
  const DepthImage depth = testing::plane_depth(camera, 0.0);
  for (int r : {0, 31, 64, 127})
    for (int c : {0, 50, 127}) {
      auto p = back_project_pixel(camera, depth, r, c);
      REQUIRE(p);
      CHECK(std::abs(p->z()) < 1e-6);
    }
}

TEST_CASE("back-projection refuses every invalid depth and pixel", "[primitives][backproject]") {
  const CameraModel camera = testing::downward_camera(Eigen::Vector3d(0.5, 0.0, 1.0));
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const double inf = std::numeric_limits<double>::infinity();
  CHECK(back_project(camera, 10, 10, 0.0).error().message == "no depth reading at that pixel (0 m)");
  CHECK(back_project(camera, 10, 10, -0.5).error().message == "no depth reading at that pixel (-0.5 m)");
  CHECK(back_project(camera, 10, 10, nan).error().message == "no depth reading at that pixel (not finite)");
  CHECK(back_project(camera, 10, 10, inf).error().message == "no depth reading at that pixel (not finite)");
  CHECK(back_project(camera, 10, 10, 7.0).error().message ==
        "depth 7.000 m at that pixel is beyond the far plane (5.000 m): background");
  const DepthImage depth = testing::plane_depth(camera, 0.0);
  CHECK(back_project_pixel(camera, depth, 128, 0).error().message == "pixel (128, 0) is outside the 128x128 image");
  CHECK(back_project_pixel(camera, depth, 0, -1).error().message == "pixel (0, -1) is outside the 128x128 image");
  CHECK(back_project_pixel(camera, DepthImage{}, 1, 1).error().message == "no depth image");
  // A camera looking at the sky: the plane is behind it, the depth image holds 0 = no reading.
  const CameraModel up = testing::downward_camera(Eigen::Vector3d(0.5, 0.0, -1.0));
  const DepthImage none = testing::plane_depth(up, 0.0);
  CHECK(back_project_pixel(up, none, 5, 5).error().message == "pixel (5, 5): no depth reading at that pixel (0 m)");
  CHECK_FALSE(project(camera, Eigen::Vector3d(0.5, 0.0, 2.0)).has_value());  // behind the camera
}
