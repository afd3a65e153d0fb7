#pragma once
// The limits a repair plan is validated against. One table (primitives/plan_schema.hpp) turns these into the
// validator, the JSON Schema sent for structured output, and the interface text shown to the judge.
#include <Eigen/Geometry>
#include <numbers>
#include <optional>
#include <string>
#include <vector>

namespace spotter {

struct CameraInfo {
  std::string name;  // e.g. "left"
  int width = 0;     // [px]
  int height = 0;    // [px]
};

struct PlanRules {
  int max_steps = 8;                           // per plan segment (and per intervention, rules/repair_rules.hpp)
  int arms = 1;                                // valid "arm" values are 0..arms-1
  std::vector<CameraInfo> cameras;             // pixel targets must name one and lie inside it
  double max_lift_m = 0.30;                    // lift height in (0, max] [m]
  double max_offset_m = 0.60;                  // |move_by| and per-arm offsets [m]
  double max_vertical_offset_m = 0.30;         // |dz_m| of a pixel target [m]
  double max_rotation_rad = std::numbers::pi;  // |rotate_wrist| [rad]
  int max_act_chunks_per_step = 2;
  int max_act_chunks_per_plan = 4;
  bool forbid_leading_act = true;                // a repair must do something before it lets the policy act
  std::optional<Eigen::AlignedBox3d> workspace;  // world targets outside are refused [m]
};

}  // namespace spotter
