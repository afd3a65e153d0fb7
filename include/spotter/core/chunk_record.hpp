#pragma once
// z_i: the record of one executed chunk — what the supervisor sees of it, and nothing privileged.
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <cstdint>
#include <memory>
#include <string_view>
#include <vector>

#include "spotter/core/image.hpp"
#include "spotter/core/names.hpp"

namespace spotter {

/// Camera frames sampled at one step of a chunk.
struct Frame {
  std::int64_t step = 0;
  std::vector<NamedImage> images;
};

/// A telemetry row: one arm over one chunk.
struct ArmTelemetry {
  Eigen::Vector3d commanded_translation_m = Eigen::Vector3d::Zero();  // sum of commanded deltas [m]
  double commanded_rotation_rad = 0.0;                                // sum of commanded rotation angles [rad]
  double gripper_command = 0.0;                                       // last command: -1 open ... +1 close
  double aperture_start_mm = 0.0;                                     // at the start of the chunk [mm]
  double achieved_travel_m = 0.0;                                     // path length the end effector actually moved [m]
  double aperture_mm = 0.0;                                           // at the end of the chunk [mm]
  double max_contact_force_n = 0.0;                                   // over the chunk [N]
  Eigen::Isometry3d ee_pose_end = Eigen::Isometry3d::Identity();      // at the chunk boundary [m]
};

enum class GripperEventKind { opened, closed };
template <>
struct enum_names<GripperEventKind> {
  static constexpr std::array<std::string_view, 2> names{"opened", "closed"};
};
static_assert(names_every_enumerator(GripperEventKind::closed));

/// A closure below this aperture holds nothing: an empty grasp [mm] (the method's one default).
inline constexpr double default_empty_grasp_mm = 12.0;
/// On mug tasks a handle grasp reads 6-12 mm, so only a near-complete closure is empty there [mm].
inline constexpr double mug_empty_grasp_mm = 4.0;

/// A gripper transition, reported in the chunk in which it was commanded.
struct GripperEvent {
  std::int64_t step = 0;  // when the command changed
  GripperEventKind kind = GripperEventKind::closed;
  double aperture_mm = 0.0;  // once the fingers settled, or at the chunk's end if they had not [mm]; ~0: on nothing
  int arm = 0;
  Eigen::Vector3d ee_position_m = Eigen::Vector3d::Zero();  // where the end effector was [m]
  bool settled = true;  // false: the fingers were still moving when the chunk ended (aperture_mm is not final)
};

enum class ChunkSource { policy, repair_act };
template <>
struct enum_names<ChunkSource> {
  static constexpr std::array<std::string_view, 2> names{"policy", "repair_act"};
};
static_assert(names_every_enumerator(ChunkSource::repair_act));

struct ChunkRecord {
  int index = 0;                // i, counted from 1 over the whole episode
  std::int64_t first_step = 0;  // steps [first_step, end_step) of the episode
  std::int64_t end_step = 0;
  ChunkSource source = ChunkSource::policy;
  std::vector<Frame> frames;  // sampled in time order
  std::vector<ArmTelemetry> arms;
  std::vector<GripperEvent> gripper_events;
  /// Pose of each arm at the chunk's start and end boundary (the pose history retreat uses).
  std::vector<Eigen::Isometry3d> start_pose;
  std::vector<Eigen::Isometry3d> end_pose;

  std::int64_t steps() const noexcept { return end_step - first_step; }
};

using ChunkPtr = std::shared_ptr<const ChunkRecord>;

}  // namespace spotter
