#pragma once
// Colour perception for the no-network supervisor: the colour words an instruction uses, mapped to the hue,
// saturation and value ranges anyone would give those words (nothing taken from a scene file), and the image's
// connected regions of one colour. It is as fallible as that sounds: a distractor of a similar colour, a shadow
// or an occluding arm changes which region is largest.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <optional>
#include <string_view>
#include <vector>

#include "spotter/core/image.hpp"

namespace spotter::heuristic {

/// A colour word and the HSV box it stands for: hue in [hue_from, hue_to) degrees (wrapping past 360).
struct ColourWord {
  std::string_view word;
  double hue_from_deg = 0, hue_to_deg = 360;
  double min_saturation = 0, max_saturation = 1;
  double min_value = 0;
};

inline constexpr std::array<ColourWord, 8> colour_words{{
    {"red", 345, 15, 0.45, 1, 0.25},
    {"orange", 15, 40, 0.5, 1, 0.35},
    {"yellow", 40, 70, 0.5, 1, 0.2},
    {"green", 70, 165, 0.35, 1, 0.2},
    {"blue", 195, 255, 0.4, 1, 0.2},
    {"purple", 255, 300, 0.35, 1, 0.2},
    {"pink", 300, 345, 0.3, 1, 0.4},
    {"white", 0, 360, 0, 0.15, 0.7},
}};

struct Hsv {
  double hue_deg = 0, saturation = 0, value = 0;
};

inline Hsv to_hsv(std::uint8_t r8, std::uint8_t g8, std::uint8_t b8) {
  const double r = r8 / 255.0, g = g8 / 255.0, b = b8 / 255.0;
  const double max = std::max({r, g, b}), min = std::min({r, g, b}), span = max - min;
  Hsv out;
  out.value = max;
  out.saturation = max > 0 ? span / max : 0;
  if (span <= 0) return out;
  double h = max == r ? (g - b) / span : max == g ? 2 + (b - r) / span : 4 + (r - g) / span;
  out.hue_deg = std::fmod(60 * h + 360, 360);
  return out;
}

inline bool matches(const ColourWord& c, const Hsv& p) {
  if (p.saturation < c.min_saturation || p.saturation > c.max_saturation || p.value < c.min_value) return false;
  if (c.hue_from_deg <= c.hue_to_deg) return p.hue_deg >= c.hue_from_deg && p.hue_deg < c.hue_to_deg;
  return p.hue_deg >= c.hue_from_deg || p.hue_deg < c.hue_to_deg;  // wraps past 360
}

/// The colour words of an instruction, in the order it says them ("the green lime ... the white plate").
inline std::vector<ColourWord> colours_in(std::string_view instruction) {
  std::vector<std::pair<std::size_t, ColourWord>> found;
  for (const auto& c : colour_words) {
    for (std::size_t at = instruction.find(c.word); at != std::string_view::npos;
         at = instruction.find(c.word, at + 1)) {
      const bool starts = at == 0 || instruction[at - 1] == ' ';
      const std::size_t end = at + c.word.size();
      const bool ends = end == instruction.size() || instruction[end] == ' ' || instruction[end] == ',';
      if (starts && ends) found.emplace_back(at, c);
    }
  }
  std::sort(found.begin(), found.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
  std::vector<ColourWord> out;
  for (const auto& f : found) out.push_back(f.second);
  return out;
}

/// One connected (4-neighbour) region of a colour's pixels.
struct Blob {
  int pixels = 0;
  double row = 0, col = 0;  // centroid
  int top = 0, bottom = 0, left = 0, right = 0;
};

/// The colour's regions of at least `min_pixels`, largest first.
inline std::vector<Blob> segment(const Image& im, const ColourWord& colour, int min_pixels = 4) {
  std::vector<Blob> blobs;
  if (im.empty()) return blobs;
  const auto n = static_cast<std::size_t>(im.width) * static_cast<std::size_t>(im.height);
  std::vector<std::uint8_t> mask(n, 0);
  for (std::size_t i = 0; i < n; ++i)
    mask[i] = matches(colour, to_hsv(im.rgb[3 * i], im.rgb[3 * i + 1], im.rgb[3 * i + 2])) ? 1 : 0;
  std::vector<std::size_t> stack;
  for (std::size_t start = 0; start < n; ++start) {
    if (mask[start] != 1) continue;
    Blob b;
    b.top = im.height, b.left = im.width;
    double rows = 0, cols = 0;
    stack.assign(1, start);
    mask[start] = 2;
    while (!stack.empty()) {
      const std::size_t i = stack.back();
      stack.pop_back();
      const int y = static_cast<int>(i / static_cast<std::size_t>(im.width));
      const int x = static_cast<int>(i % static_cast<std::size_t>(im.width));
      ++b.pixels;
      rows += y, cols += x;
      b.top = std::min(b.top, y), b.bottom = std::max(b.bottom, y);
      b.left = std::min(b.left, x), b.right = std::max(b.right, x);
      const auto visit = [&](int yy, int xx) {
        if (yy < 0 || xx < 0 || yy >= im.height || xx >= im.width) return;
        const std::size_t j =
            static_cast<std::size_t>(yy) * static_cast<std::size_t>(im.width) + static_cast<std::size_t>(xx);
        if (mask[j] == 1) {
          mask[j] = 2;
          stack.push_back(j);
        }
      };
      visit(y - 1, x), visit(y + 1, x), visit(y, x - 1), visit(y, x + 1);
    }
    if (b.pixels < min_pixels) continue;
    b.row = rows / b.pixels, b.col = cols / b.pixels;
    blobs.push_back(b);
  }
  std::stable_sort(blobs.begin(), blobs.end(), [](const Blob& a, const Blob& b) { return a.pixels > b.pixels; });
  return blobs;
}

/// Where to aim at the largest region of a colour, as (row, col). From a side view (near_top), just below the
/// region's top edge: that ray meets the object near its top, while the centroid's ray would meet the side facing
/// the camera.
inline std::optional<std::pair<int, int>> locate(const Image& im, const ColourWord& colour, bool near_top) {
  const auto blobs = segment(im, colour);
  if (blobs.empty()) return std::nullopt;
  const Blob& b = blobs.front();
  const int centre = static_cast<int>(b.row);
  return std::pair<int, int>{near_top ? std::min(b.top + 2, centre) : centre, static_cast<int>(b.col)};
}

/// What a wrist camera that looks down between the fingers sees of the held object: the bottom middle of its
/// image. The share of it of the colour asked about, and the colour word covering most of it, if any covers a fifth.
struct HeldLook {
  double target_share = 0;          // of the colour asked about
  std::optional<ColourWord> looks;  // the dominant colour there
};
inline HeldLook held_look(const Image& wrist, const ColourWord& target) {
  HeldLook out;
  if (wrist.empty()) return out;
  const int r0 = static_cast<int>(0.6 * wrist.height), c0 = static_cast<int>(0.35 * wrist.width),
            c1 = static_cast<int>(0.65 * wrist.width);
  std::array<int, colour_words.size()> hits{};
  int target_hits = 0, all = 0;
  for (int y = r0; y < wrist.height; ++y)  // one HSV conversion per pixel, every word counted from it
    for (int x = c0; x < c1; ++x) {
      const std::size_t i =
          (static_cast<std::size_t>(y) * static_cast<std::size_t>(wrist.width) + static_cast<std::size_t>(x)) * 3;
      const Hsv p = to_hsv(wrist.rgb[i], wrist.rgb[i + 1], wrist.rgb[i + 2]);
      target_hits += matches(target, p) ? 1 : 0;
      for (std::size_t w = 0; w < colour_words.size(); ++w) hits[w] += matches(colour_words[w], p) ? 1 : 0;
      ++all;
    }
  if (all == 0) return out;
  out.target_share = static_cast<double>(target_hits) / all;
  double best = 0.2;
  for (std::size_t w = 0; w < colour_words.size(); ++w)
    if (static_cast<double>(hits[w]) / all > best)
      best = static_cast<double>(hits[w]) / all, out.looks = colour_words[w];
  return out;
}

}  // namespace spotter::heuristic
