#pragma once
// A camera image of one brightness: its mean is the same at any size, so a fixture server's echo of the mean
// shows that the image it read is the one sent (after resizing).
#include <algorithm>
#include <cstdint>
#include <memory>

#include "spotter/core/image.hpp"

namespace spotter::test {

inline Image constant_image(int side, std::uint8_t value) {
  auto rgb = std::make_shared<std::uint8_t[]>(static_cast<std::size_t>(side * side * 3));
  std::fill(rgb.get(), rgb.get() + side * side * 3, value);
  return Image{side, side, std::move(rgb)};
}

}  // namespace spotter::test
