#include "spotter/core/montage.hpp"

#include <catch2/catch.hpp>

#include "spotter/codec/base64.hpp"

using namespace spotter;

namespace {
Image solid(int size, std::uint8_t value) {
  auto pixels = std::shared_ptr<std::uint8_t[]>(new std::uint8_t[static_cast<std::size_t>(size * size * 3)]);
  std::fill_n(pixels.get(), size * size * 3, value);
  return Image{size, size, pixels};
}
}  // namespace

TEST_CASE("spread indices keep the first and the last, evenly spread", "[core][montage]") {
  CHECK(spread_indices(5, 10) == std::vector<std::size_t>{0, 1, 2, 3, 4});
  CHECK(spread_indices(30, 10) == std::vector<std::size_t>{0, 3, 6, 10, 13, 16, 19, 23, 26, 29});
  CHECK(spread_indices(11, 2) == std::vector<std::size_t>{0, 10});
  CHECK(spread_indices(0, 10).empty());
}

TEST_CASE("the montage has one row per camera and one column per kept frame, in time order", "[core][montage]") {
  std::vector<ChunkPtr> chunks;
  for (int c = 0; c < 3; ++c) {
    auto chunk = std::make_shared<ChunkRecord>();
    for (int f = 0; f < 2; ++f) {
      Frame frame;
      frame.step = c * 16 + f * 8;
      frame.images.push_back(NamedImage{"left", solid(64, static_cast<std::uint8_t>(10 * (c * 2 + f) + 1))});
      frame.images.push_back(NamedImage{"wrist", solid(32, 200)});  // "right" is missing: its row stays black
      chunk->frames.push_back(std::move(frame));
    }
    chunks.push_back(chunk);
  }
  MontageLayout layout;
  layout.max_columns = 4;
  layout.tile_width = layout.tile_height = 16;
  const Montage m = build_montage(chunks, layout);
  REQUIRE(m.image.width == 4 * 16);
  REQUIRE(m.image.height == 3 * 16);
  CHECK(m.column_steps == std::vector<std::int64_t>{0, 16, 24, 40});  // frames 0, 2, 3, 5 of 6
  auto at = [&](int row, int col) { return m.image.rgb[static_cast<std::size_t>((row * m.image.width + col) * 3)]; };
  CHECK(at(5, 5) == 1);            // left row, first column: frame 0
  CHECK(at(5, 3 * 16 + 5) == 51);  // left row, last column: frame 5
  CHECK(at(16 + 5, 5) == 0);       // right row: no image
  CHECK(at(32 + 5, 20) == 200);    // wrist row, resampled from 32 px
}

TEST_CASE("base64 of RFC 4648's test vectors", "[core]") {
  auto b64 = [](std::string_view s) {
    return base64(std::span<const std::uint8_t>(reinterpret_cast<const std::uint8_t*>(s.data()), s.size()));
  };
  CHECK(b64("") == "");
  CHECK(b64("f") == "Zg==");
  CHECK(b64("fo") == "Zm8=");
  CHECK(b64("foo") == "Zm9v");
  CHECK(b64("foob") == "Zm9vYg==");
  CHECK(b64("fooba") == "Zm9vYmE=");
  CHECK(b64("foobar") == "Zm9vYmFy");
}

TEST_CASE("a labelled montage: strips, separators, crops, and a caption that names rows and steps", "[core][montage]") {
  auto chunk = std::make_shared<ChunkRecord>();
  for (int f = 0; f < 2; ++f) {
    Frame frame;
    frame.step = 8 * (f + 1);
    // Left: its right half is bright; cropping to that half shows only bright pixels.
    auto pixels = std::shared_ptr<std::uint8_t[]>(new std::uint8_t[64 * 64 * 3]);
    for (int y = 0; y < 64; ++y)
      for (int x = 0; x < 64; ++x) std::fill_n(pixels.get() + (y * 64 + x) * 3, 3, x < 32 ? 10 : 250);
    frame.images.push_back(NamedImage{"left", Image{64, 64, pixels}});
    frame.images.push_back(NamedImage{"wrist", solid(64, 120)});
    chunk->frames.push_back(std::move(frame));
  }
  std::vector<ChunkPtr> chunks{chunk};
  MontageLayout layout;
  layout.cameras = {"left", "wrist"};
  layout.tile_width = layout.tile_height = 32;
  layout.label_px = 10;
  layout.separator_px = 2;
  layout.crops = {CropBox{0.5, 0, 1, 1}};  // left: its right half; wrist: whole
  const Montage m = build_montage(chunks, layout);
  REQUIRE(m.image.width == 2 * 32 + 2);
  REQUIRE(m.image.height == 2 * (32 + 10) + 2);
  auto at = [&](int row, int col) { return m.image.rgb[static_cast<std::size_t>((row * m.image.width + col) * 3)]; };
  for (int x = 0; x < 32; ++x) CHECK(at(10 + 16, x) == 250);  // only the cropped half
  CHECK(at(10 + 16, 32) == 24);                               // a separator column
  CHECK(at(3, 5) == 24);                                      // the label strip, before labels are drawn
  CHECK(at(42 + 2 + 10 + 5, 34 + 5) == 120);                  // wrist, second column
  REQUIRE(m.labels.size() == 4);
  CHECK(m.labels[0].text == "left step 8");
  CHECK(m.labels[3].text == "wrist step 16");
  CHECK(m.labels[3].x == 34 + 3);
  CHECK(montage_caption(m) ==
        "The image is a grid of camera views: rows top to bottom are the left and wrist cameras; columns left to "
        "right are control steps 8, 16; each tile is labelled with its camera and step.");
}
