#pragma once
// One policy inference: H actions of dimension D, of which the first `execute_steps` are executed.
#include <Eigen/Core>
#include <algorithm>
#include <cstdint>
#include <optional>

#include "spotter/core/time.hpp"

namespace spotter {

struct ActionChunk {
  Eigen::MatrixXd actions;                // H x D, one row per control step
  int execute_steps = 0;                  // n <= H: the part that is executed (the "chunk")
  std::optional<duration> server_time{};  // a remote policy server's own inference time, when it reports one

  int horizon() const noexcept { return static_cast<int>(actions.rows()); }
  /// The executed length after the episode budget is applied.
  int steps_within(std::int64_t remaining_steps) const noexcept {
    return static_cast<int>(
        std::min<std::int64_t>({execute_steps, horizon(), std::max<std::int64_t>(remaining_steps, 0)}));
  }
};

/// The actions the robot executes while an overlapped inference runs (real-time chunking, Black et al. 2025): the
/// reply's first rows() rows stand for these, already executed from the observation on. A policy that conditions on
/// them (Policy's optional infer(observation, instruction, prefix)) makes the rest of its chunk continue from them;
/// the runtime skips the rows the robot actually consumed meanwhile, whatever the policy was told.
struct ActionPrefix {
  Eigen::MatrixXd actions;       // d x D, in execution order from the observation on
  Eigen::MatrixXd continuation;  // the old chunk's planned rows after them (never executed; may be empty): what a
                                 // soft mask over the overlap eases from (RTC's "prev_chunk_left_over" past d)

  int delay_steps() const noexcept { return static_cast<int>(actions.rows()); }
};

}  // namespace spotter
