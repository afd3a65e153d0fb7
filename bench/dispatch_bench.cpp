// Scenario 5, screening dispatch and judge request building: montage assembly and JPEG encoding of a window
// (3 cameras x 10 frames at 256 px), the request JSON of a judge call (briefing, telemetry, one image data
// URL) and parsing a chat-completions response carrying a decision.
#include <fmt/format.h>

#include <random>

#include "probes.hpp"
#include "spotter/backends/vlm/image_encoding.hpp"
#include "spotter/codec/json.hpp"
#include "spotter/codec/json_escape.hpp"
#include "spotter/core/montage.hpp"
#include "spotter/primitives/plan_parse.hpp"

namespace {
using namespace spotter;

// A window of 5 chunks x 2 frames x 3 cameras of 256 px with smooth, camera-like content (JPEG sizes realistic).
std::vector<ChunkPtr> window_of_frames(int size_px) {
  std::vector<ChunkPtr> chunks;
  std::mt19937 rng(1);
  for (int c = 0; c < 5; ++c) {
    auto chunk = std::make_shared<ChunkRecord>();
    for (int f = 0; f < 2; ++f) {
      Frame frame;
      frame.step = c * 16 + f * 8;
      for (const char* camera : {"left", "right", "wrist"}) {
        auto pixels =
            std::shared_ptr<std::uint8_t[]>(new std::uint8_t[static_cast<std::size_t>(size_px * size_px * 3)]);
        for (int y = 0; y < size_px; ++y)
          for (int x = 0; x < size_px; ++x)
            for (int k = 0; k < 3; ++k)
              pixels[static_cast<std::size_t>((y * size_px + x) * 3 + k)] =
                  static_cast<std::uint8_t>((x * (k + 1) + y * 2 + c * 9 + static_cast<int>(rng() % 8)) & 0xFF);
        frame.images.push_back(NamedImage{camera, Image{size_px, size_px, pixels}});
      }
      chunk->frames.push_back(std::move(frame));
    }
    chunks.push_back(chunk);
  }
  return chunks;
}

void BM_montage_assembly(benchmark::State& state) {
  const auto window = window_of_frames(256);
  MontageLayout layout;
  layout.tile_width = layout.tile_height = static_cast<int>(state.range(0));
  for (auto _ : state) {
    auto montage = build_montage(window, layout);
    benchmark::DoNotOptimize(montage.image.rgb.get());
  }
}

void BM_montage_jpeg(benchmark::State& state) {
  const auto window = window_of_frames(256);
  MontageLayout layout;
  layout.tile_width = layout.tile_height = static_cast<int>(state.range(0));
  const auto montage = build_montage(window, layout);
  std::size_t bytes = 0;
  for (auto _ : state) {
    auto url = vlm::data_url(montage.image, vlm::ImageFormat::jpeg, 85);
    bytes = url ? url->size() : 0;
    benchmark::DoNotOptimize(url);
  }
  state.counters["data_url_bytes"] = static_cast<double>(bytes);
}

std::string briefing_text() {
  PlanRules rules;
  rules.cameras = {{"left", 256, 256}, {"right", 256, 256}, {"wrist", 256, 256}};
  std::string text = "You supervise a robot policy. " + primitive_interface_text(rules);
  for (int row = 0; row < 40; ++row)
    text += fmt::format(
        "chunk {:>3} steps {:>4}-{:>4} cmd (+0.012, -0.003, -0.021) m grip -1.0 travel 0.031 m "
        "aperture 78.2 mm force 0.0 N\n",
        row + 1, row * 16, row * 16 + 16);
  return text;
}

void BM_judge_request_json(benchmark::State& state) {
  const auto window = window_of_frames(256);
  MontageLayout layout;
  const auto montage = build_montage(window, layout);
  const std::string url = *vlm::data_url(montage.image);
  const std::string text = briefing_text();
  std::size_t size = 0;
  for (auto _ : state) {
    std::string body =
        R"({"model":"qwen","temperature":0.2,"max_tokens":3000,"messages":[{"role":"user","content":[{"type":"text","text":)";
    append_json_string(body, text);
    body += R"(},{"type":"image_url","image_url":{"url":)";
    append_json_string(body, url);
    body += R"(}}]}],"chat_template_kwargs":{"enable_thinking":false}})";
    size = body.size();
    benchmark::DoNotOptimize(body.data());
  }
  state.counters["body_bytes"] = static_cast<double>(size);
}

// A chat-completions response with the judge's 7-step plan after `padding_bytes` of prose (a long reasoning),
// read the way the client reads it: the response JSON, then the plan found in the content and validated.
void BM_judge_response_parse(benchmark::State& state) {
  const auto padding_bytes = static_cast<std::size_t>(state.range(0));
  std::string prose;
  while (prose.size() < padding_bytes)
    prose += "The fingers closed to the left of the lime; the wrist camera shows it. ";
  const std::string content =
      R"({"verdict":"intervene","diagnosis":"the fingers closed beside the lime","expectation":"aperture above 20 mm after the lift","plan":[{"op":"retreat","to":"pregrasp_anchor"},{"op":"set_gripper","command":"open"},{"op":"move_to","target":{"camera":"left","pixel":[131,97],"dz_m":0.06}},{"op":"move_by","offset_m":[0,0,-0.06]},{"op":"set_gripper","command":"close"},{"op":"lift","height_m":0.1},{"op":"hand_back"}]})";
  std::string response =
      R"({"id":"chatcmpl-1","object":"chat.completion","model":"qwen","choices":[{"index":0,"message":{"role":"assistant","content":)";
  append_json_string(response, prose + "The fingers missed.\n```json\n" + content + "\n```");
  response +=
      R"(},"finish_reason":"stop"}],"usage":{"prompt_tokens":9120,"completion_tokens":181,"total_tokens":9301}})";
  PlanRules rules;
  rules.cameras = {{"left", 256, 256}, {"right", 256, 256}, {"wrist", 256, 256}};
  for (auto _ : state) {
    auto value = json::parse(response, json::Limits{16u << 20, 32});
    const auto* choices = value->find("choices");
    const auto* message = choices->array()[0].find("message");
    auto decision = parse_decision(message->find("content")->string(), JudgeMode::decision, rules);
    if (!decision) state.SkipWithError("the decision did not parse");
    benchmark::DoNotOptimize(decision);
  }
  state.counters["response_bytes"] = static_cast<double>(response.size());
}
}  // namespace

int main(int argc, char** argv) {
  benchmark::RegisterBenchmark("dispatch/montage_assembly", BM_montage_assembly)
      ->ArgName("tile_px")
      ->Arg(128)
      ->Arg(256)
      ->Unit(benchmark::kMicrosecond);
  benchmark::RegisterBenchmark("dispatch/montage_jpeg_data_url", BM_montage_jpeg)
      ->ArgName("tile_px")
      ->Arg(128)
      ->Arg(256)
      ->Unit(benchmark::kMillisecond);
  benchmark::RegisterBenchmark("dispatch/judge_request_json", BM_judge_request_json)->Unit(benchmark::kMicrosecond);
  benchmark::RegisterBenchmark("dispatch/judge_response_parse", BM_judge_response_parse)
      ->ArgName("prose_bytes")
      ->Arg(0)
      ->Arg(1 << 20)
      ->Unit(benchmark::kMicrosecond);
  return spotter::bench::run_benchmarks(argc, argv);
}
