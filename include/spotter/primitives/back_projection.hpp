#pragma once
// Lifting one pixel to 3-D with a single depth sample, and the inverse projection (for tests and overlays).
// Pixel coordinates are (row, col) with col = u, row = v of the pinhole model, no half-pixel shift: the
// point X_cam = d · K⁻¹ · (col, row, 1) (the reference's (c·d, r·d, d, 1) through the inverse projection).
// Images from OpenGL renderers have row 0 at the bottom: say so with ImageOrigin::bottom_left and the row
// is flipped before the intrinsics are applied. DepthImage is always stored with row 0 at the top.
#include <fmt/format.h>

#include <Eigen/Geometry>
#include <cmath>
#include <optional>

#include "spotter/core/camera.hpp"
#include "spotter/core/error.hpp"
#include "spotter/core/image.hpp"

namespace spotter {

enum class ImageOrigin {
  top_left,     // OpenCV: row 0 at the top
  bottom_left,  // OpenGL: row 0 at the bottom
};
template <>
struct enum_names<ImageOrigin> {
  static constexpr std::array<std::string_view, 2> names{"top_left", "bottom_left"};
};
static_assert(names_every_enumerator(ImageOrigin::bottom_left));

/// The OpenCV-convention row of a row given in `origin`.
inline double opencv_row(double row, int height, ImageOrigin origin) noexcept {
  return origin == ImageOrigin::bottom_left ? static_cast<double>(height - 1) - row : row;
}

/// Whether a depth reading can be a target: finite, positive, and not beyond the far plane.
inline result<void> check_depth(double depth_m, const CameraModel& camera) {
  if (!std::isfinite(depth_m)) return fail(errc::invalid_input, "no depth reading at that pixel (not finite)");
  if (depth_m <= 0) return fail(errc::invalid_input, fmt::format("no depth reading at that pixel ({} m)", depth_m));
  if (depth_m > camera.far_m)
    return fail(errc::invalid_input,
                fmt::format("depth {:.3f} m at that pixel is beyond the far plane ({:.3f} m): background", depth_m,
                            camera.far_m));
  return ok();
}

/// World point of (row, col) at depth d [m] along the optical axis.
inline result<Eigen::Vector3d> back_project(const CameraModel& camera, double row, double col, double depth_m,
                                            ImageOrigin origin = ImageOrigin::top_left) {
  if (auto ok = check_depth(depth_m, camera); !ok) return unexpected{ok.error()};
  const Eigen::Vector3d pixel(col, opencv_row(row, camera.height, origin), 1.0);
  const Eigen::Vector3d in_camera = depth_m * camera.intrinsics.inverse() * pixel;
  return Eigen::Vector3d(camera.world_from_camera * in_camera);
}

/// Back-projects one integer pixel with its own depth sample (a single sample, as the method says).
inline result<Eigen::Vector3d> back_project_pixel(const CameraModel& camera, const DepthImage& depth, int row, int col,
                                                  ImageOrigin origin = ImageOrigin::top_left) {
  if (depth.empty()) return fail(errc::invalid_input, "no depth image");
  if (row < 0 || col < 0 || row >= depth.height || col >= depth.width)
    return fail(errc::invalid_input,
                fmt::format("pixel ({}, {}) is outside the {}x{} image", row, col, depth.width, depth.height));
  const int stored_row = static_cast<int>(opencv_row(row, depth.height, origin));
  const double d = depth.at(stored_row, col);
  auto point = back_project(camera, row, col, d, origin);
  if (!point) return fail(errc::invalid_input, fmt::format("pixel ({}, {}): {}", row, col, point.error().message));
  return point;
}

struct Projection {
  double row = 0;  // in the requested origin convention
  double col = 0;
  double depth_m = 0;  // along the optical axis
};

/// Where a world point appears; nullopt when it is behind the camera.
inline std::optional<Projection> project(const CameraModel& camera, const Eigen::Vector3d& world,
                                         ImageOrigin origin = ImageOrigin::top_left) {
  const Eigen::Vector3d in_camera = camera.world_from_camera.inverse() * world;
  if (in_camera.z() <= 0) return std::nullopt;
  const Eigen::Vector3d pixel = camera.intrinsics * (in_camera / in_camera.z());
  return Projection{opencv_row(pixel.y(), camera.height, origin), pixel.x(), in_camera.z()};
}

}  // namespace spotter
