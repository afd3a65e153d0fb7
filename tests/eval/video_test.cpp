// spotter run --video: every episode filmed (the embedded world's left camera), named by its outcome, decoded here
// with FFmpeg's own libraries: the frame count and the duration the steps imply.
#include <fmt/format.h>

#include <catch2/catch.hpp>
#include <filesystem>
#include <fstream>

extern "C" {
#include <libavcodec/avcodec.h>
#include <libavformat/avformat.h>
}

#include "spotter/codec/json.hpp"
#include "spotter/eval/run.hpp"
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
};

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
    while ((rc = avcodec_receive_frame(context, frame)) == 0) ++d.frames;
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
    CHECK(d.width == 128);  // world.image_px's default
    CHECK(d.height == 128);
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
