// spotter run --video: every episode filmed (the embedded world's left camera), named by its outcome, decoded here
// with FFmpeg's own libraries: the frame count and the duration the steps imply.
#include <fmt/format.h>

#include <array>
#include <catch2/catch.hpp>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>

extern "C" {
#include <libavcodec/avcodec.h>
#include <libavformat/avformat.h>
}

#include "spotter/codec/json.hpp"
#include "spotter/eval/report.hpp"
#include "spotter/eval/run.hpp"
#include "spotter/eval/video.hpp"
#include "spotter/io/read_file.hpp"
#include "temp_dir.hpp"

using namespace spotter;
using namespace spotter::eval;

namespace {

struct Decoded {
  int frames = 0;
  int packets = 0;
  int discarded = 0;  // packets the container marks as past its end
  int width = 0, height = 0;
  double duration_s = 0;
  std::string codec;
  std::vector<std::uint8_t> last_luma;  // the last frame's Y plane, width x height
};

/// The spread of the luma in rows [y0, y1) of a decoded frame: 0 for a flat colour.
double luma_spread(const Decoded& d, int y0, int y1) {
  double sum = 0, squares = 0;
  const double n = static_cast<double>(y1 - y0) * d.width;
  for (int y = y0; y < y1; ++y)
    for (int x = 0; x < d.width; ++x) {
      const double v = d.last_luma[static_cast<std::size_t>(y) * d.width + x];
      sum += v;
      squares += v * v;
    }
  return std::sqrt(std::max(0.0, squares / n - (sum / n) * (sum / n)));
}

/// Every frame of the file's video stream, decoded.
Decoded decode_video(const std::string& path) {
  Decoded d;
  AVFormatContext* format = nullptr;
  REQUIRE(avformat_open_input(&format, path.c_str(), nullptr, nullptr) == 0);
  REQUIRE(avformat_find_stream_info(format, nullptr) >= 0);
  const int index = av_find_best_stream(format, AVMEDIA_TYPE_VIDEO, -1, -1, nullptr, 0);
  REQUIRE(index >= 0);
  AVStream* stream = format->streams[index];
  const AVCodec* codec = avcodec_find_decoder(stream->codecpar->codec_id);
  REQUIRE(codec != nullptr);
  d.codec = codec->name;
  AVCodecContext* context = avcodec_alloc_context3(codec);
  REQUIRE(avcodec_parameters_to_context(context, stream->codecpar) >= 0);
  REQUIRE(avcodec_open2(context, codec, nullptr) == 0);
  d.width = context->width;
  d.height = context->height;
  d.duration_s = static_cast<double>(stream->duration) * av_q2d(stream->time_base);
  AVPacket* packet = av_packet_alloc();
  AVFrame* frame = av_frame_alloc();
  const auto drain = [&] {  // every frame the decoder has ready; its answer when it has no more
    int rc = 0;
    while ((rc = avcodec_receive_frame(context, frame)) == 0) {
      ++d.frames;
      d.last_luma.resize(static_cast<std::size_t>(d.width) * d.height);
      for (int y = 0; y < d.height; ++y)
        std::memcpy(d.last_luma.data() + static_cast<std::size_t>(y) * d.width,
                    frame->data[0] + static_cast<std::ptrdiff_t>(y) * frame->linesize[0], d.width);
    }
    return rc;
  };
  while (av_read_frame(format, packet) >= 0) {
    if (packet->stream_index == index) {
      ++d.packets;
      d.discarded += (packet->flags & AV_PKT_FLAG_DISCARD) != 0 ? 1 : 0;
      REQUIRE(avcodec_send_packet(context, packet) == 0);
      drain();
    }
    av_packet_unref(packet);
  }
  REQUIRE(avcodec_send_packet(context, nullptr) == 0);  // the end: the decoder gives back what it held
  CHECK(drain() == AVERROR_EOF);
  av_frame_free(&frame);
  av_packet_free(&packet);
  avcodec_free_context(&context);
  avformat_close_input(&format);
  return d;
}

/// The caption line on top of a slideshow still has letters in it.
bool caption_px_ok(const Decoded& d) { return luma_spread(d, 0, caption_px(d.width)) > 10; }

}  // namespace

TEST_CASE("videos: each episode filmed, named by its outcome, with a frame every 2 steps at 10 fps", "[eval][video]") {
  const std::string dir = test::fresh_temp_dir("video", "run");
  EvalConfig c;
  c.run.arms = {Arm::alone, Arm::spotter};
  c.run.out = dir;
  RunOptions options;
  options.videos = true;
  // PutCubeInDrawer:500:0 fails alone and is repaired by Spotter (the demo's figures).
  auto report = run_evaluation(c, std::vector<EpisodeId>{{"PutCubeInDrawer", 500, 0}}, options);
  REQUIRE(report);
  if (report->failure) FAIL(report->failure->message);
  auto file = read_results(report->results_path);
  REQUIRE(file);
  REQUIRE(file->lines.size() == 2);
  for (const auto& l : file->lines) {
    CAPTURE(to_string(l.arm), l.success, l.steps, l.video);
    REQUIRE_FALSE(l.video.empty());
    CHECK(l.video ==
          fmt::format("videos/PutCubeInDrawer_500_0_{}_{}.mp4", to_string(l.arm), l.success ? "success" : "failure"));
    const Decoded d = decode_video(dir + "/" + l.video);
    CAPTURE(d.packets, d.duration_s);
    CHECK(d.discarded == 0);
    CHECK(d.packets == d.frames);
    CHECK(d.codec == "h264");
    CHECK(d.width == 256);  // world.image_px's default (128), twice
    CHECK(d.height == 256 + video_caption_px + 128);
    // Under the camera, the montage the judge was shown last: the repaired arm's strip shows one; the policy
    // alone's is flat, with nothing in it.
    const double strip = luma_spread(d, 256 + video_caption_px, d.height);
    const double caption = luma_spread(d, 256, 256 + video_caption_px);
    CAPTURE(strip, caption);
    CHECK(caption > 10);  // every arm says what runs: white letters on the dark line
    if (l.arm == Arm::spotter)
      CHECK(strip > 10);
    else
      CHECK(strip < 2);
    CHECK(d.frames == l.steps / 2);  // every step the robot took, repairs included, filmed every second one
    CHECK(d.duration_s == Approx(d.frames / 10.0).margin(0.11));
  }
  CHECK(file->lines[0].success != file->lines[1].success);  // one of each name
  CHECK(std::filesystem::is_empty(dir + "/videos") == false);
  for (const auto& entry : std::filesystem::directory_iterator(dir + "/videos"))
    CHECK(entry.path().string().find(".partial") == std::string::npos);  // every video was finished and named
  // eval_info.json lists them, in LeRobot's places.
  auto info = io::read_text(dir + "/eval_info.json");
  REQUIRE(info);
  auto parsed = json::parse(*info);
  REQUIRE(parsed);
  const auto& paths = parsed->find("spotter")->find("arms")->find("alone")->find("overall")->find("video_paths");
  REQUIRE(paths->array().size() == 1);
  CHECK(paths->array()[0].string().rfind("videos/PutCubeInDrawer_500_0_alone_", 0) == 0);
  std::filesystem::remove_all(dir);
}

TEST_CASE("videos: a frame is the camera at twice its size, the caption, and the montage fitted under it",
          "[eval][video]") {
  auto solid = [](int w, int h, std::uint8_t r, std::uint8_t g, std::uint8_t b) {
    auto px = std::shared_ptr<std::uint8_t[]>(new std::uint8_t[static_cast<std::size_t>(w) * h * 3]);
    for (int i = 0; i < w * h; ++i) px[i * 3] = r, px[i * 3 + 1] = g, px[i * 3 + 2] = b;
    return Image{w, h, std::move(px)};
  };
  const Image camera = solid(20, 10, 200, 0, 0);
  const Image montage = solid(80, 10, 0, 0, 250);  // wide: fits the strip's 40 px width at half its size
  const Image frame = compose_frame(camera, montage, "");
  REQUIRE(frame.width == 40);
  REQUIRE(frame.height == 20 + video_caption_px + 10);
  const auto at = [&](int x, int y) {
    const std::uint8_t* p = frame.rgb.get() + (static_cast<std::size_t>(y) * frame.width + x) * 3;
    return std::array<int, 3>{p[0], p[1], p[2]};
  };
  CHECK(at(0, 0) == std::array<int, 3>{200, 0, 0});
  CHECK(at(39, 19) == std::array<int, 3>{200, 0, 0});
  CHECK(at(20, 20) == std::array<int, 3>{24, 24, 24});  // the caption line, empty
  const int strip = 20 + video_caption_px;
  CHECK(at(20, strip) == std::array<int, 3>{24, 24, 24});  // 80x10 at half size is 40x5, centred: rows 2..6
  CHECK(at(20, strip + 3) == std::array<int, 3>{0, 0, 250});
  CHECK(at(0, strip + 6) == std::array<int, 3>{0, 0, 250});
  CHECK(at(0, strip + 8) == std::array<int, 3>{24, 24, 24});
  // A caption is drawn white, ASCII only (each other byte a '?'), and cut with an ellipsis to the width.
  const Image wide = solid(100, 10, 0, 0, 0);  // 200 px: (200 - 8) / 6 = 32 characters
  const auto same = [](const Image& a, const Image& b) {
    return a.size_bytes() == b.size_bytes() && std::memcmp(a.rgb.get(), b.rgb.get(), a.size_bytes()) == 0;
  };
  const Image captioned = compose_frame(wide, {}, "judge 1: ok \xc3\xa9");
  CHECK(same(captioned, compose_frame(wide, {}, "judge 1: ok ??")));
  CHECK_FALSE(same(captioned, compose_frame(wide, {}, "judge 1: ok")));
  int white = 0;
  for (std::size_t i = 0; i < captioned.size_bytes(); i += 3) white += captioned.rgb[i] == 255 ? 1 : 0;
  CHECK(white > 20);
  const std::string long_caption(40, 'x');
  CHECK(same(compose_frame(wide, {}, long_caption), compose_frame(wide, {}, std::string(29, 'x') + "...")));
  CHECK(compose_frame(Image{}, montage, "x").empty());
}

TEST_CASE("videos: spotter report --video shows the judge's montages of an episode no camera filmed", "[eval][video]") {
  const std::string dir = test::fresh_temp_dir("video", "report");
  EvalConfig c;
  c.run.arms = {Arm::spotter};
  c.run.out = dir;
  auto run = run_evaluation(c, std::vector<EpisodeId>{{"PutCubeInDrawer", 500, 0}}, RunOptions{});
  REQUIRE(run);
  if (run->failure) FAIL(run->failure->message);
  auto file = read_results(run->results_path);
  REQUIRE(file);
  REQUIRE(file->lines.size() == 1);
  const ResultLine& line = file->lines[0];
  REQUIRE(line.video.empty());  // not filmed
  REQUIRE(line.judge_calls > 0);
  int kept = 0;
  for (const auto& entry : std::filesystem::directory_iterator(dir + "/traces"))
    kept += entry.path().string().find(".judge-") != std::string::npos ? 1 : 0;
  REQUIRE(kept == line.judge_calls);

  ReportOptions options;
  options.videos = true;
  auto report = make_report({run->results_path}, options);
  REQUIRE(report);
  CHECK(report->videos == 1);
  const std::string name = "videos/PutCubeInDrawer_500_0_spotter_success.judge.mp4";
  REQUIRE(line.success);
  const Decoded d = decode_video(dir + "/" + name);
  CHECK(d.codec == "h264");
  CHECK(d.frames == 4 * kept);  // each montage 2 s at 2 frames a second
  CHECK(d.duration_s == Approx(2.0 * kept).margin(0.51));
  CHECK(caption_px_ok(d));
  CHECK_THAT(report->html, Catch::Contains(name) && Catch::Contains("the judge&#39;s montages"));
  // Without the option nothing is written.
  std::filesystem::remove(dir + "/" + name);
  auto plain = make_report({run->results_path}, ReportOptions{});
  REQUIRE(plain);
  CHECK(plain->videos == 0);
  CHECK_FALSE(std::filesystem::exists(dir + "/" + name));
  // A video that cannot be written is named among the report's problems; the report is written all the same.
  std::filesystem::remove_all(dir + "/videos");
  std::ofstream(dir + "/videos") << "a file where the directory would be";
  auto blocked = make_report({run->results_path}, options);
  REQUIRE(blocked);
  CHECK(blocked->videos == 0);
  REQUIRE(blocked->problems.size() == 1);
  CHECK_THAT(blocked->problems[0], Catch::Contains("PutCubeInDrawer:500:0 spotter: no video: video "));
  CHECK(blocked->episodes == 1);
  std::filesystem::remove_all(dir);
}

TEST_CASE("videos: a run on a simulator service asked to film is refused before it starts", "[eval][video]") {
  EvalConfig c;
  c.world.kind = WorldKind::remote;
  c.world.url = "http://127.0.0.1:9";
  c.run.out = test::fresh_temp_dir("video", "remote");
  RunOptions options;
  options.videos = true;
  auto report = run_evaluation(c, std::vector<EpisodeId>{{"PickLimeToPlate", 500, 0}}, options);
  REQUIRE_FALSE(report.has_value());
  CHECK_THAT(report.error().message, Catch::Contains("--video films the embedded world only"));
  std::filesystem::remove_all(c.run.out);
}
