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

/// Real-time chunking on the wire (spotter's convention, in LeRobot's names, for servers that declare
/// `"rtc_prefix": true`): `prev_chunk_left_over` is the frozen prefix followed by the old chunk's planned rest,
/// [rows, D] with D the server's action size; `inference_delay` is the prefix's row count, the rows the server must
/// keep. Sent only when the client keeps every column the server returns (`keep_dims == dims`): a cut column
/// would have to be made up.
struct PrefixOnWire {
  Eigen::MatrixXd left_over;  // rows x dims
  int inference_delay = 0;    // 0 .. rows
};
result<PrefixOnWire> prefix_on_wire(const ActionPrefix& prefix, int dims, std::string_view server);

}  // namespace spotter::policy
