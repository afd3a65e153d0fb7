#pragma once
// Tile labels drawn into a montage (camera and step above each tile), so that a model can read which view and
// which moment each tile is. The text is rasterized from stb_easy_font's rectangles (Debian's stb), compiled in
// spotter::vlm.
#include "spotter/core/montage.hpp"

namespace spotter::vlm {

/// Draws every label of `montage` in white, scaled to fill its label strip (stb_easy_font's letters are 7 px tall
/// at scale 1, descenders to 10), clipped to the image, into a copy of the pixels (images are immutable once built).
void draw_labels(Montage& montage);

}  // namespace spotter::vlm
