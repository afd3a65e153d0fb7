#pragma once
// A time-ordered montage of a window's frames: one row per camera, one column per sampled frame time, at
// most `max_columns` columns with the first and the last always kept. Pending windows are combined simply by
// passing all their chunks. Frames are resampled (nearest neighbour) into fixed tiles; the montage is the
// only pixel buffer allocated.
#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "spotter/core/chunk_record.hpp"
#include "spotter/core/image.hpp"

namespace spotter {

struct MontageLayout {
  std::vector<std::string> cameras{"left", "right", "wrist"};  // rows, top to bottom
  int max_columns = 10;
  int tile_width = 128;   // [px]
  int tile_height = 128;  // [px]
};

/// Indices of `count` items to keep: evenly spread, the first and the last always among them.
inline std::vector<std::size_t> spread_indices(std::size_t count, std::size_t keep) {
  std::vector<std::size_t> out;
  if (count == 0 || keep == 0) return out;
  if (count <= keep) {
    for (std::size_t i = 0; i < count; ++i) out.push_back(i);
    return out;
  }
  if (keep == 1) return {count - 1};
  for (std::size_t k = 0; k < keep; ++k) out.push_back((k * (count - 1) + (keep - 1) / 2) / (keep - 1));
  out.front() = 0;
  out.back() = count - 1;
  return out;
}

struct Montage {
  Image image;
  std::vector<std::int64_t> column_steps;  // the episode step of each column
};

/// Builds the montage of every frame in `chunks` (time order). A camera missing from a frame leaves its
/// tile black.
inline Montage build_montage(std::span<const ChunkPtr> chunks, const MontageLayout& layout) {
  std::vector<const Frame*> frames;
  for (const auto& chunk : chunks)
    for (const auto& frame : chunk->frames) frames.push_back(&frame);
  const auto columns = spread_indices(frames.size(), static_cast<std::size_t>(std::max(layout.max_columns, 0)));
  Montage montage;
  const int width = layout.tile_width * static_cast<int>(columns.size());
  const int height = layout.tile_height * static_cast<int>(layout.cameras.size());
  if (width == 0 || height == 0) return montage;
  const std::size_t row_bytes = static_cast<std::size_t>(width) * 3;
  auto pixels = std::shared_ptr<std::uint8_t[]>(new std::uint8_t[row_bytes * static_cast<std::size_t>(height)]());
  std::vector<std::size_t> source_offset(static_cast<std::size_t>(layout.tile_width));  // byte offset per tile column
  int mapped_width = -1;
  for (std::size_t c = 0; c < columns.size(); ++c) {
    const Frame& frame = *frames[columns[c]];
    montage.column_steps.push_back(frame.step);
    for (std::size_t r = 0; r < layout.cameras.size(); ++r) {
      const Image* source = nullptr;
      for (const auto& named : frame.images)
        if (named.camera == layout.cameras[r] && !named.image.empty()) source = &named.image;
      if (source == nullptr) continue;
      if (source->width != mapped_width) {
        mapped_width = source->width;
        for (int x = 0; x < layout.tile_width; ++x)
          source_offset[static_cast<std::size_t>(x)] =
              static_cast<std::size_t>(x * source->width / layout.tile_width) * 3;
      }
      for (int y = 0; y < layout.tile_height; ++y) {
        const int sy = y * source->height / layout.tile_height;
        const std::uint8_t* src_row =
            source->rgb.get() + static_cast<std::size_t>(sy) * static_cast<std::size_t>(source->width) * 3;
        std::uint8_t* dst =
            pixels.get() +
            (r * static_cast<std::size_t>(layout.tile_height) + static_cast<std::size_t>(y)) * row_bytes +
            c * static_cast<std::size_t>(layout.tile_width) * 3;
        for (int x = 0; x < layout.tile_width; ++x) {
          const std::uint8_t* px = src_row + source_offset[static_cast<std::size_t>(x)];
          dst[0] = px[0];
          dst[1] = px[1];
          dst[2] = px[2];
          dst += 3;
        }
      }
    }
  }
  montage.image = Image{width, height, std::move(pixels)};
  return montage;
}

}  // namespace spotter
