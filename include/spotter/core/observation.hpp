#pragma once
// What the robot's own sensors give at one step: camera images, optional depth, and the arms' state.
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/core/arm_state.hpp"
#include "spotter/core/image.hpp"

namespace spotter {

struct NamedDepth {
  std::string camera;
  DepthImage depth;
};

struct Observation {
  std::int64_t step = 0;           // control steps executed so far in the episode
  std::vector<NamedImage> images;  // one per camera
  std::vector<NamedDepth> depths;  // only for cameras whose depth was requested
  std::vector<ArmState> arms;      // index 0 is the only arm of a single-arm robot

  const Image* image(std::string_view camera) const {
    for (const auto& named : images)
      if (named.camera == camera) return &named.image;
    return nullptr;
  }
};

}  // namespace spotter
