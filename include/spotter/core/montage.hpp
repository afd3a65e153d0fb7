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

/// The part of a camera image a tile shows, as fractions of its width and height (the whole image by default).
struct CropBox {
  double x0 = 0, y0 = 0, x1 = 1, y1 = 1;
  bool whole() const noexcept { return x0 <= 0 && y0 <= 0 && x1 >= 1 && y1 >= 1; }
};

struct MontageLayout {
  std::vector<std::string> cameras{"left", "right", "wrist"};  // rows, top to bottom
  int max_columns = 10;
  int tile_width = 128;        // [px]
  int tile_height = 128;       // [px]
  std::vector<CropBox> crops;  // per camera row (missing: the whole image), e.g. framed on the workspace
  int label_px = 0;            // a strip above each tile for its camera and step (0: none)
  int separator_px = 0;        // dark lines between tiles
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
  struct Label {
    int x = 0, y = 0;  // top-left of the text [px]
    std::string text;
  };
  Image image;
  std::vector<std::int64_t> column_steps;  // the episode step of each column
  std::vector<std::string> rows;           // the camera of each row, top to bottom
  std::vector<Label> labels;               // one per tile when the layout has a label strip (drawn by the caller)
  int label_px = 0;                        // the strip's height, which the text fills
};

/// What the prompt says about a montage, so that a model knows which row is which camera and when each column was.
inline std::string montage_caption(const Montage& m) {
  if (m.image.empty()) return "No images.";
  std::string out = "The image is a grid of camera views: rows top to bottom are the ";
  for (std::size_t r = 0; r < m.rows.size(); ++r)
    out += (r == 0 ? "" : r + 1 == m.rows.size() ? " and " : ", ") + m.rows[r];
  out += " cameras; columns left to right are control steps ";
  for (std::size_t c = 0; c < m.column_steps.size(); ++c)
    out += (c == 0 ? "" : ", ") + std::to_string(m.column_steps[c]);
  out += m.labels.empty() ? "." : "; each tile is labelled with its camera and step.";
  return out;
}

/// Builds the montage of every frame in `chunks` (time order). A camera missing from a frame leaves its
/// tile black.
inline Montage build_montage(std::span<const ChunkPtr> chunks, const MontageLayout& layout) {
  std::vector<const Frame*> frames;
  for (const auto& chunk : chunks)
    for (const auto& frame : chunk->frames) frames.push_back(&frame);
  const auto columns = spread_indices(frames.size(), static_cast<std::size_t>(std::max(layout.max_columns, 0)));
  Montage montage;
  montage.rows = layout.cameras;
  montage.label_px = std::max(layout.label_px, 0);
  const int sep = std::max(layout.separator_px, 0), label = std::max(layout.label_px, 0);
  const int cell_w = layout.tile_width + sep, cell_h = layout.tile_height + label + sep;
  const int width = columns.empty() ? 0 : cell_w * static_cast<int>(columns.size()) - sep;
  const int height = layout.cameras.empty() ? 0 : cell_h * static_cast<int>(layout.cameras.size()) - sep;
  if (width <= 0 || height <= 0 || layout.tile_width <= 0 || layout.tile_height <= 0) return montage;
  const std::size_t row_bytes = static_cast<std::size_t>(width) * 3;
  const std::uint8_t background = sep > 0 || label > 0 ? 24 : 0;  // separators and label strips: near black
  auto pixels = std::shared_ptr<std::uint8_t[]>(new std::uint8_t[row_bytes * static_cast<std::size_t>(height)]);
  std::fill_n(pixels.get(), row_bytes * static_cast<std::size_t>(height), background);
  std::vector<std::size_t> source_offset(static_cast<std::size_t>(layout.tile_width));  // byte offset per tile column
  for (std::size_t c = 0; c < columns.size(); ++c) {
    const Frame& frame = *frames[columns[c]];
    montage.column_steps.push_back(frame.step);
    for (std::size_t r = 0; r < layout.cameras.size(); ++r) {
      const int x0 = static_cast<int>(c) * cell_w, y0 = static_cast<int>(r) * cell_h + label;
      if (label > 0)
        montage.labels.push_back({x0 + 3, y0 - label + 2, layout.cameras[r] + " step " + std::to_string(frame.step)});
      const Image* source = nullptr;
      for (const auto& named : frame.images)
        if (named.camera == layout.cameras[r] && !named.image.empty()) source = &named.image;
      if (source == nullptr) continue;  // black (or the background)
      const CropBox crop = r < layout.crops.size() ? layout.crops[r] : CropBox{};
      const double cx0 = std::clamp(crop.x0, 0.0, 1.0) * source->width,
                   cx1 = std::clamp(crop.x1, 0.0, 1.0) * source->width;
      const double cy0 = std::clamp(crop.y0, 0.0, 1.0) * source->height,
                   cy1 = std::clamp(crop.y1, 0.0, 1.0) * source->height;
      const auto source_x = [&](int x) {
        return std::clamp(static_cast<int>(cx0 + (x + 0.5) * (cx1 - cx0) / layout.tile_width), 0, source->width - 1);
      };
      for (int x = 0; x < layout.tile_width; ++x)
        source_offset[static_cast<std::size_t>(x)] = static_cast<std::size_t>(source_x(x)) * 3;
      for (int y = 0; y < layout.tile_height; ++y) {
        const int sy =
            std::clamp(static_cast<int>(cy0 + (y + 0.5) * (cy1 - cy0) / layout.tile_height), 0, source->height - 1);
        const std::uint8_t* src_row =
            source->rgb.get() + static_cast<std::size_t>(sy) * static_cast<std::size_t>(source->width) * 3;
        std::uint8_t* dst =
            pixels.get() + static_cast<std::size_t>(y0 + y) * row_bytes + static_cast<std::size_t>(x0) * 3;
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
