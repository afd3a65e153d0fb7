#pragma once
// Images as cheap-to-copy shared buffers: a frame is shared by the record, the trace and a montage.
#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>

namespace spotter {

/// 8-bit RGB, row-major, row 0 at the TOP (OpenCV convention; flip OpenGL read-backs first).
struct Image {
  int width = 0;
  int height = 0;
  std::shared_ptr<const std::uint8_t[]> rgb;  // width * height * 3 bytes

  bool empty() const noexcept { return width <= 0 || height <= 0 || !rgb; }
  std::size_t size_bytes() const noexcept {
    return empty() ? 0 : static_cast<std::size_t>(width) * static_cast<std::size_t>(height) * 3;
  }
};

/// Linear depth along the optical axis [m], row 0 at the top; 0, NaN or inf mean "no reading".
struct DepthImage {
  int width = 0;
  int height = 0;
  std::shared_ptr<const float[]> metres;

  bool empty() const noexcept { return width <= 0 || height <= 0 || !metres; }
  /// Depth at (row, col) [m]; the caller checks bounds and validity.
  float at(int row, int col) const noexcept {
    return metres[static_cast<std::size_t>(row) * static_cast<std::size_t>(width) + static_cast<std::size_t>(col)];
  }
};

struct NamedImage {
  std::string camera;  // e.g. "left", "right", "wrist"
  Image image;
};

}  // namespace spotter
