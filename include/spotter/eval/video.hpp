#pragma once
// An episode's video: RGB frames encoded as H.264 (libx264, through FFmpeg's libraries from Debian) in an MP4 file.
// Compiled in spotter::eval (FFmpeg stays out of users' headers). One thread uses a writer at a time.
#include <algorithm>
#include <memory>
#include <mutex>
#include <string>
#include <string_view>

#include "spotter/core/error.hpp"
#include "spotter/core/image.hpp"

namespace spotter::eval {

/// What a video shows under the camera: the montage the judge was last shown and a caption saying what it made of
/// it. Written by the judge's side (the io thread), read by the filming one (the world's thread).
class JudgeView {
 public:
  void show(Image montage, std::string caption) {
    const std::scoped_lock lock(mutex_);
    montage_ = std::move(montage);
    caption_ = std::move(caption);
  }
  void caption(std::string caption) {
    const std::scoped_lock lock(mutex_);
    caption_ = std::move(caption);
  }
  std::pair<Image, std::string> now() const {
    const std::scoped_lock lock(mutex_);
    return {montage_, caption_};
  }

 private:
  mutable std::mutex mutex_;
  Image montage_;
  std::string caption_;
};

/// Rows of a composed video frame [px]: the caption line between the camera and the montage strip.
inline constexpr int video_caption_px = 16;

/// One video frame: the camera at twice its size; a caption line; the montage scaled (nearest neighbour, aspect
/// kept, centred) into a strip as tall as the camera, dark where there is none. 2W x (2H + 16 + H) pixels.
Image compose_frame(const Image& camera, const Image& montage, std::string_view caption);

/// The caption line of a slideshow `width` px wide [px]: 16, and 16 more for every 640 px, so that it stays legible.
constexpr int caption_px(int width) noexcept { return video_caption_px * std::max(1, width / 640); }

/// A still of a slideshow: the caption line, then `picture` centred in a `width` x `height` area under it (cut
/// if larger). width x (caption_px(width) + height) pixels.
Image caption_frame(const Image& picture, int width, int height, std::string_view caption);

class VideoWriter {
 public:
  /// A new MP4 at `path`, `width` x `height` (even numbers) at `fps` frames per second.
  static result<std::unique_ptr<VideoWriter>> open(const std::string& path, int width, int height, int fps);
  ~VideoWriter();
  VideoWriter(const VideoWriter&) = delete;
  VideoWriter& operator=(const VideoWriter&) = delete;

  /// One frame of the size the file was opened with.
  result<void> add(const Image& rgb);
  /// Flushes the encoder and writes the file's index; the file is complete once this returns ok.
  result<void> finish();
  int frames() const noexcept;

 private:
  struct Impl;
  explicit VideoWriter(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace spotter::eval
