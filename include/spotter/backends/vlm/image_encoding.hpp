#pragma once
// JPEG and PNG encoding of images for VLM requests, with Debian's stb (link pkg-config "stb"; the library
// already holds the implementation, so STB_IMAGE_WRITE_IMPLEMENTATION must not be defined).
#include <stb/stb_image_write.h>

#include <cstdint>
#include <string>
#include <vector>

#include "spotter/codec/base64.hpp"
#include "spotter/core/error.hpp"
#include "spotter/core/image.hpp"

namespace spotter::vlm {

namespace detail {
inline void append_bytes(void* context, void* data, int size) {
  auto* out = static_cast<std::vector<std::uint8_t>*>(context);
  const auto* bytes = static_cast<const std::uint8_t*>(data);
  out->insert(out->end(), bytes, bytes + size);
}
}  // namespace detail

enum class ImageFormat { jpeg, png };
}  // namespace spotter::vlm
template <>
struct spotter::enum_names<spotter::vlm::ImageFormat> {
  static constexpr std::array<std::string_view, 2> names{"jpeg", "png"};
};
static_assert(spotter::names_every_enumerator(spotter::vlm::ImageFormat::png));
namespace spotter::vlm {

/// Encodes an RGB image; quality 1..100 for JPEG.
inline result<std::vector<std::uint8_t>> encode(const Image& image, ImageFormat format, int jpeg_quality = 85) {
  if (image.empty()) return fail(errc::invalid_input, "cannot encode an empty image");
  std::vector<std::uint8_t> out;
  out.reserve(image.size_bytes() / 8);
  const int ok = format == ImageFormat::jpeg
                     ? stbi_write_jpg_to_func(detail::append_bytes, &out, image.width, image.height, 3, image.rgb.get(),
                                              jpeg_quality)
                     : stbi_write_png_to_func(detail::append_bytes, &out, image.width, image.height, 3, image.rgb.get(),
                                              image.width * 3);
  if (ok == 0) return fail(errc::adapter_failure, "image encoding failed");
  return out;
}

/// A data URL ("data:image/jpeg;base64,...") of an image.
inline result<std::string> data_url(const Image& image, ImageFormat format = ImageFormat::jpeg, int jpeg_quality = 85) {
  auto bytes = encode(image, format, jpeg_quality);
  if (!bytes) return unexpected{bytes.error()};
  std::string url = format == ImageFormat::jpeg ? "data:image/jpeg;base64," : "data:image/png;base64,";
  append_base64(url, *bytes);
  return url;
}

}  // namespace spotter::vlm
