// stb_easy_font describes text as axis-aligned quads (4 vertices of x, y, z floats and 4 colour bytes each); the
// quads are filled straight into the montage's RGB buffer.
#include "spotter/backends/vlm/montage_labels.hpp"

#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-function"  // the header's helpers are static; only print is used
#include <stb/stb_easy_font.h>
#pragma GCC diagnostic pop

#include <algorithm>
#include <cstring>
#include <vector>

namespace spotter::vlm {

void draw_labels(Montage& montage) {
  Image& image = montage.image;
  if (image.empty() || montage.labels.empty()) return;
  const int scale = std::max(1, (montage.label_px - 3) / 10);  // letters 7 px tall, descenders to 10
  // Images are immutable once built (their pixels may be shared): draw into a copy.
  const std::size_t bytes = image.size_bytes();
  auto pixels = std::shared_ptr<std::uint8_t[]>(new std::uint8_t[bytes]);
  std::memcpy(pixels.get(), image.rgb.get(), bytes);
  struct Vertex {
    float x, y, z;
    unsigned char rgba[4];
  };
  std::vector<Vertex> quads(4 * 512);  // 512 quads: about 40 characters
  for (const auto& label : montage.labels) {
    std::string text = label.text;
    const int count =
        stb_easy_font_print(0, 0, text.data(), nullptr, quads.data(), static_cast<int>(quads.size() * sizeof(Vertex)));
    for (int q = 0; q < count; ++q) {
      const Vertex* v = &quads[static_cast<std::size_t>(q) * 4];
      const int x0 = label.x + static_cast<int>(v[0].x) * scale, y0 = label.y + static_cast<int>(v[0].y) * scale;
      const int x1 = label.x + static_cast<int>(v[2].x) * scale, y1 = label.y + static_cast<int>(v[2].y) * scale;
      for (int y = std::max(y0, 0); y < std::min(y1, image.height); ++y)
        for (int x = std::max(x0, 0); x < std::min(x1, image.width); ++x)
          std::fill_n(pixels.get() + (static_cast<std::size_t>(y) * static_cast<std::size_t>(image.width) +
                                      static_cast<std::size_t>(x)) *
                                         3,
                      3, std::uint8_t{255});
    }
  }
  image.rgb = std::move(pixels);
}

}  // namespace spotter::vlm
