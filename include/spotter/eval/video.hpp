#pragma once
// An episode's video: RGB frames encoded as H.264 (libx264, through FFmpeg's libraries from Debian) in an MP4 file.
// Compiled in spotter::eval (FFmpeg stays out of users' headers). One thread uses a writer at a time.
#include <memory>
#include <string>

#include "spotter/core/error.hpp"
#include "spotter/core/image.hpp"

namespace spotter::eval {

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
