// H.264 in MP4 with FFmpeg's libraries (libavformat, libavcodec's libx264 encoder).
#include "spotter/eval/video.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cstring>

#include "spotter/backends/vlm/montage_labels.hpp"

extern "C" {
#include <libavcodec/avcodec.h>
#include <libavformat/avformat.h>
#include <libavutil/opt.h>
}

namespace spotter::eval {

namespace {
std::string av_message(int code) {
  char text[AV_ERROR_MAX_STRING_SIZE] = {};
  av_strerror(code, text, sizeof text);
  return text;
}
}  // namespace

namespace {

/// Writes `caption` (ASCII, cut with an ellipsis to the width) in white on the caption line of `line_px` rows
/// starting at row `top`.
void draw_caption(Image& image, int top, int line_px, std::string_view caption) {
  // stb_easy_font's letters are about 6 px wide at the scale of a 16 px line.
  const int scale = std::max(1, (line_px - 3) / 10);  // as draw_labels scales its letters
  const std::size_t fits = static_cast<std::size_t>(std::max(4, (image.width - 8) / (6 * scale)));
  std::string line;
  for (char ch : caption) line += (ch >= 32 && ch < 127) ? ch : '?';  // the font has ASCII only
  if (line.size() > fits) line = line.substr(0, fits - 3) + "...";
  if (line.empty()) return;
  Montage text;  // the caption, in the montages' own letters
  text.image = image;
  text.label_px = line_px;
  text.labels.push_back({4, top + 4 * scale, std::move(line)});
  vlm::draw_labels(text);
  image = text.image;
}

/// A dark canvas.
std::shared_ptr<std::uint8_t[]> blank(int width, int height) {
  auto pixels = std::shared_ptr<std::uint8_t[]>(new std::uint8_t[static_cast<std::size_t>(width) * height * 3]);
  std::memset(pixels.get(), 24, static_cast<std::size_t>(width) * height * 3);
  return pixels;
}

/// Copies `picture` scaled by `scale` (nearest neighbour) centred into the box (x, y, w, h) of `canvas`, cut to it.
void paste(const Image& picture, double scale, std::uint8_t* canvas, int canvas_width, int x, int y, int w, int h) {
  const int pw = std::max(1, static_cast<int>(picture.width * scale));
  const int ph = std::max(1, static_cast<int>(picture.height * scale));
  const int x0 = x + (w - pw) / 2, y0 = y + (h - ph) / 2;
  for (int py = std::max(0, y - y0); py < ph && y0 + py < y + h; ++py) {
    const int sy = std::min(picture.height - 1, static_cast<int>(py / scale));
    for (int px = std::max(0, x - x0); px < pw && x0 + px < x + w; ++px) {
      const int sx = std::min(picture.width - 1, static_cast<int>(px / scale));
      std::memcpy(canvas + (static_cast<std::size_t>(y0 + py) * canvas_width + x0 + px) * 3,
                  picture.rgb.get() + (static_cast<std::size_t>(sy) * picture.width + sx) * 3, 3);
    }
  }
}

}  // namespace

Image compose_frame(const Image& camera, const Image& montage, std::string_view caption) {
  if (camera.empty()) return {};
  const int width = 2 * camera.width, strip_top = 2 * camera.height + video_caption_px;
  auto out = blank(width, strip_top + camera.height);
  paste(camera, 2.0, out.get(), width, 0, 0, width, 2 * camera.height);
  if (!montage.empty())  // the largest scale that fits
    paste(montage,
          std::min(static_cast<double>(width) / montage.width, static_cast<double>(camera.height) / montage.height),
          out.get(), width, 0, strip_top, width, camera.height);
  Image frame{width, strip_top + camera.height, std::move(out)};
  draw_caption(frame, 2 * camera.height, video_caption_px, caption);
  return frame;
}

Image caption_frame(const Image& picture, int width, int height, std::string_view caption) {
  if (width < 1 || height < 1) return {};
  const int line_px = caption_px(width);
  auto out = blank(width, line_px + height);
  if (!picture.empty()) paste(picture, 1.0, out.get(), width, 0, line_px, width, height);
  Image frame{width, line_px + height, std::move(out)};
  draw_caption(frame, 0, line_px, caption);
  return frame;
}

struct VideoWriter::Impl {
  std::string path;
  int width = 0, height = 0;
  AVFormatContext* format = nullptr;
  AVCodecContext* codec = nullptr;
  AVStream* stream = nullptr;
  AVFrame* frame = nullptr;
  AVPacket* packet = nullptr;
  std::int64_t next_pts = 0;
  bool finished = false;

  ~Impl() {
    av_packet_free(&packet);
    av_frame_free(&frame);
    avcodec_free_context(&codec);
    if (format != nullptr && format->pb != nullptr) avio_closep(&format->pb);
    avformat_free_context(format);
  }

  unexpected failed(std::string_view what, int code) const {
    return fail(errc::invalid_input, fmt::format("video {}: {}: {}", path, what, av_message(code)));
  }

  /// Sends a frame (null: the end) and writes every packet the encoder gives back.
  result<void> encode(const AVFrame* f) {
    if (int rc = avcodec_send_frame(codec, f); rc < 0) return failed("encoding a frame", rc);
    for (;;) {
      const int rc = avcodec_receive_packet(codec, packet);
      if (rc == AVERROR(EAGAIN) || rc == AVERROR_EOF) return ok();
      if (rc < 0) return failed("encoding a frame", rc);
      // One frame long: without it the container's duration ends at the last frame's start, and a reader
      // discards that frame as past the end.
      if (packet->duration == 0) packet->duration = 1;
      av_packet_rescale_ts(packet, codec->time_base, stream->time_base);
      packet->stream_index = stream->index;
      if (int w = av_interleaved_write_frame(format, packet); w < 0) return failed("writing a frame", w);
    }
  }
};

VideoWriter::VideoWriter(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
VideoWriter::~VideoWriter() = default;
int VideoWriter::frames() const noexcept { return static_cast<int>(impl_->next_pts); }

result<std::unique_ptr<VideoWriter>> VideoWriter::open(const std::string& path, int width, int height, int fps) {
  if (width < 16 || height < 16 || width % 2 != 0 || height % 2 != 0 || fps < 1 || fps > 240)
    return fail(errc::invalid_input,
                fmt::format("video {}: {}x{} at {} fps (even sizes of 16 px or more)", path, width, height, fps));
  av_log_set_level(AV_LOG_ERROR);  // libx264's banner on every file is not news; its errors are
  auto impl = std::make_unique<Impl>();
  Impl& v = *impl;
  v.path = path;
  v.width = width;
  v.height = height;
  if (int rc = avformat_alloc_output_context2(&v.format, nullptr, "mp4", path.c_str()); rc < 0 || !v.format)
    return v.failed("an MP4 container", rc);
  const AVCodec* h264 = avcodec_find_encoder_by_name("libx264");
  if (h264 == nullptr) return fail(errc::invalid_input, "video: FFmpeg has no libx264 encoder (libavcodec59)");
  v.stream = avformat_new_stream(v.format, nullptr);
  v.codec = avcodec_alloc_context3(h264);
  v.frame = av_frame_alloc();
  v.packet = av_packet_alloc();
  if (!v.stream || !v.codec || !v.frame || !v.packet) return v.failed("allocating", AVERROR(ENOMEM));
  v.codec->width = width;
  v.codec->height = height;
  v.codec->pix_fmt = AV_PIX_FMT_YUV420P;  // what every player decodes
  v.codec->time_base = AVRational{1, fps};
  v.codec->framerate = AVRational{fps, 1};
  v.codec->gop_size = 2 * fps;
  v.codec->thread_count = 1;  // the lanes are the parallelism
  v.codec->max_b_frames = 0;  // decode order = display order: no negative first timestamp for MP4 to edit away
  if ((v.format->oformat->flags & AVFMT_GLOBALHEADER) != 0) v.codec->flags |= AV_CODEC_FLAG_GLOBAL_HEADER;
  av_opt_set(v.codec->priv_data, "preset", "veryfast", 0);
  av_opt_set(v.codec->priv_data, "crf", "23", 0);
  if (int rc = avcodec_open2(v.codec, h264, nullptr); rc < 0) return v.failed("opening libx264", rc);
  if (int rc = avcodec_parameters_from_context(v.stream->codecpar, v.codec); rc < 0) return v.failed("the stream", rc);
  v.stream->time_base = v.codec->time_base;
  if (int rc = avio_open(&v.format->pb, path.c_str(), AVIO_FLAG_WRITE); rc < 0) return v.failed("opening", rc);
  if (int rc = avformat_write_header(v.format, nullptr); rc < 0) return v.failed("writing the header", rc);
  v.frame->format = AV_PIX_FMT_YUV420P;
  v.frame->width = width;
  v.frame->height = height;
  if (int rc = av_frame_get_buffer(v.frame, 0); rc < 0) return v.failed("a frame buffer", rc);
  return std::unique_ptr<VideoWriter>(new VideoWriter(std::move(impl)));
}

result<void> VideoWriter::add(const Image& rgb) {
  Impl& v = *impl_;
  if (v.finished) return fail(errc::invalid_input, fmt::format("video {}: a frame after the end", v.path));
  if (rgb.width != v.width || rgb.height != v.height || rgb.empty())
    return fail(errc::invalid_input, fmt::format("video {}: a {}x{} frame in a {}x{} video", v.path, rgb.width,
                                                 rgb.height, v.width, v.height));
  if (int rc = av_frame_make_writable(v.frame); rc < 0) return v.failed("a frame buffer", rc);
  // RGB to YUV 4:2:0, BT.601 limited range, by hand: libswscale's converter crashed under ThreadSanitizer (6.7,
  // reading a near-null address inside its SIMD code), and these are a few lines.
  const std::uint8_t* px = rgb.rgb.get();
  const auto at = [&](int x, int y, int c) {
    return static_cast<int>(px[(static_cast<std::size_t>(y) * v.width + x) * 3 + c]);
  };
  for (int y = 0; y < v.height; ++y)
    for (int x = 0; x < v.width; ++x) {
      const int r = at(x, y, 0), g = at(x, y, 1), b = at(x, y, 2);
      v.frame->data[0][y * v.frame->linesize[0] + x] =
          static_cast<std::uint8_t>(((66 * r + 129 * g + 25 * b + 128) >> 8) + 16);
    }
  for (int y = 0; y < v.height / 2; ++y)
    for (int x = 0; x < v.width / 2; ++x) {
      int r = 0, g = 0, b = 0;
      for (int dy = 0; dy < 2; ++dy)
        for (int dx = 0; dx < 2; ++dx) {
          r += at(2 * x + dx, 2 * y + dy, 0);
          g += at(2 * x + dx, 2 * y + dy, 1);
          b += at(2 * x + dx, 2 * y + dy, 2);
        }
      r = (r + 2) / 4, g = (g + 2) / 4, b = (b + 2) / 4;
      v.frame->data[1][y * v.frame->linesize[1] + x] =
          static_cast<std::uint8_t>(((-38 * r - 74 * g + 112 * b + 128) >> 8) + 128);
      v.frame->data[2][y * v.frame->linesize[2] + x] =
          static_cast<std::uint8_t>(((112 * r - 94 * g - 18 * b + 128) >> 8) + 128);
    }
  v.frame->pts = v.next_pts++;
  return v.encode(v.frame);
}

result<void> VideoWriter::finish() {
  Impl& v = *impl_;
  if (v.finished) return ok();
  v.finished = true;
  if (auto flushed = v.encode(nullptr); !flushed) return flushed;
  if (int rc = av_write_trailer(v.format); rc < 0) return v.failed("writing the index", rc);
  if (int rc = avio_closep(&v.format->pb); rc < 0) return v.failed("closing", rc);
  return ok();
}

}  // namespace spotter::eval
