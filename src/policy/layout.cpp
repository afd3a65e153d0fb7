#include "spotter/backends/policy/layout.hpp"

#include <fmt/format.h>

#include <Eigen/Geometry>
#include <cmath>
#include <memory>

#define STB_IMAGE_RESIZE_IMPLEMENTATION
#define STB_IMAGE_RESIZE_STATIC
#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-function"
#pragma GCC diagnostic ignored "-Wmissing-field-initializers"
#pragma GCC diagnostic ignored "-Wsign-compare"
#endif
#include <stb/stb_image_resize.h>
#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif

namespace spotter::policy {

result<Image> camera_image(const Observation& observation, std::string_view camera, int side_px) {
  const Image* image = observation.image(camera);
  if (image == nullptr || image->empty())
    return fail(errc::invalid_input, fmt::format("the observation has no image from camera '{}'", camera));
  if (side_px < 8 || side_px > 4096) return fail(errc::invalid_input, fmt::format("image size {} px", side_px));
  if (image->width == side_px && image->height == side_px) return *image;
  const std::size_t bytes = static_cast<std::size_t>(side_px) * static_cast<std::size_t>(side_px) * 3;
  auto out = std::make_shared<std::uint8_t[]>(bytes);
  if (stbir_resize_uint8(image->rgb.get(), image->width, image->height, 0, out.get(), side_px, side_px, 0, 3) == 0)
    return fail(errc::adapter_failure, fmt::format("cannot resize camera '{}'", camera));
  return Image{side_px, side_px, std::move(out)};
}

result<std::vector<double>> robosuite_proprio(const Observation& observation, std::size_t arm) {
  if (arm >= observation.arms.size())
    return fail(errc::invalid_input,
                fmt::format("the observation has no arm {} (it has {})", arm, observation.arms.size()));
  const ArmState& a = observation.arms[arm];
  const double finger_m = a.aperture_mm / 2000.0;
  const Eigen::Vector3d p = a.ee_pose.translation();
  const Eigen::Quaterniond q(a.ee_pose.rotation());
  return std::vector<double>{finger_m, -finger_m, p.x(), p.y(), p.z(), q.x(), q.y(), q.z(), q.w()};
}

result<ActionChunk> checked_chunk(const Eigen::MatrixXd& actions, int dims, int execute_steps, int keep_dims,
                                  std::string_view server) {
  if (actions.cols() != dims)
    return fail(errc::invalid_reply,
                fmt::format("{} sent {}-D actions; {}-D were expected", server, actions.cols(), dims));
  if (actions.rows() < execute_steps)
    return fail(errc::invalid_reply,
                fmt::format("{} sent a chunk of {} actions; {} are executed", server, actions.rows(), execute_steps));
  for (Eigen::Index r = 0; r < actions.rows(); ++r)
    for (Eigen::Index c = 0; c < actions.cols(); ++c)
      if (!std::isfinite(actions(r, c)))
        return fail(
            errc::invalid_reply,
            fmt::format("{} sent a non-finite action (step {}, dimension {}); nothing is executed", server, r, c));
  if (keep_dims < 1 || keep_dims > dims)
    return fail(errc::invalid_input, fmt::format("keep_dims {} is outside 1..{}", keep_dims, dims));
  ActionChunk chunk;
  chunk.actions = actions.leftCols(keep_dims);
  chunk.execute_steps = execute_steps;
  return chunk;
}

result<PrefixOnWire> prefix_on_wire(const ActionPrefix& prefix, int dims, std::string_view server) {
  const Eigen::Index rows = prefix.actions.rows() + prefix.continuation.rows();
  if (prefix.actions.rows() < 1)
    return fail(errc::invalid_input, fmt::format("{}: a prefix of no actions conditions nothing", server));
  if (prefix.actions.cols() != dims || (prefix.continuation.rows() > 0 && prefix.continuation.cols() != dims))
    return fail(errc::invalid_input, fmt::format("{}: the prefix is {}-D; the server's actions are {}-D", server,
                                                 prefix.actions.cols(), dims));
  if (rows > 4096) return fail(errc::invalid_input, fmt::format("{}: a prefix of {} rows", server, rows));
  PrefixOnWire wire;
  wire.left_over.resize(rows, dims);
  wire.left_over.topRows(prefix.actions.rows()) = prefix.actions;
  if (prefix.continuation.rows() > 0) wire.left_over.bottomRows(prefix.continuation.rows()) = prefix.continuation;
  for (Eigen::Index r = 0; r < rows; ++r)
    for (Eigen::Index c = 0; c < dims; ++c)
      if (!std::isfinite(wire.left_over(r, c)))
        return fail(errc::invalid_input,
                    fmt::format("{}: the prefix holds a non-finite action (row {}, dimension {})", server, r, c));
  wire.inference_delay = static_cast<int>(prefix.actions.rows());
  return wire;
}

}  // namespace spotter::policy
