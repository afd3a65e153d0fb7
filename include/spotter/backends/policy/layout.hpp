#pragma once
// What a policy server is sent from spotter's Observation, and what comes back: camera images resized to the
// server's size, proprioception in the server's order, and the checks every reply's actions pass before any of
// them reaches the robot (shape, finiteness). Compiled in spotter::policy.
#include <Eigen/Core>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/core/action_chunk.hpp"
#include "spotter/core/error.hpp"
#include "spotter/core/observation.hpp"

namespace spotter::policy {

/// The camera's image resized (bilinear, stb_image_resize) to side x side RGB, row 0 at the top; an error names a
/// camera the observation lacks.
result<Image> camera_image(const Observation& observation, std::string_view camera, int side_px);

/// robosuite's proprioception of arm `arm`: gripper qpos (2, each finger at half the aperture [m], the second
/// negative), end-effector position (3) [m] and orientation as a quaternion (4, x y z w).
result<std::vector<double>> robosuite_proprio(const Observation& observation, std::size_t arm = 0);

/// An action chunk from a server's H x D actions: D must be `dims`, every value finite, H >= execute_steps; the
/// first `keep_dims` columns go to the environment (e.g. the 7 of a 12-D π0.5 action an arm-only world takes).
result<ActionChunk> checked_chunk(const Eigen::MatrixXd& actions, int dims, int execute_steps, int keep_dims,
                                  std::string_view server);

}  // namespace spotter::policy
