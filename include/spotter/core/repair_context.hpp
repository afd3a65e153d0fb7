#pragma once
// What the runtime offers the repair executor while the policy is parked.
#include <Eigen/Geometry>
#include <cstdint>
#include <span>
#include <vector>

#include "spotter/core/chunk_record.hpp"
#include "spotter/core/task.hpp"

namespace spotter {

class RepairContext {
 public:
  virtual ~RepairContext() = default;

  /// Control steps left in the episode budget T.
  virtual std::int64_t remaining_steps() const = 0;
  /// Count executed control steps (every repair motion and gripper action counts).
  virtual void count_steps(std::int64_t steps) = 0;
  /// True once the episode must end (its termination predicate holds or T is spent): stop at once.
  /// Checked after every control step, so a success reached during a repair is never undone.
  virtual bool episode_should_end() = 0;
  /// Run the policy for one chunk (an act step); the chunk is screened before the next review.
  virtual task<result<ChunkPtr>> act_chunk() = 0;
  /// Counts interventions in the episode (1 for the first): budgets per intervention reset when it changes.
  virtual int intervention_index() const = 0;
  /// The arm poses when the takeover began.
  virtual std::span<const Eigen::Isometry3d> takeover_pose() const = 0;
  /// Every chunk record so far (boundary poses for retreat).
  virtual std::span<const ChunkPtr> history() const = 0;
};

}  // namespace spotter
