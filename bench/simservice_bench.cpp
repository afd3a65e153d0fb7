// What the simulator-service protocol costs: one 16-step chunk (with the frames a supervised arm records: 3 cameras
// at the middle and the end) executed in-process and through `spotter serve-world`'s server on loopback, and one
// 3-camera RGB + depth observation at 256 px through the protocol. The codec alone, NPZ against base64 in JSON (the
// encoding the authors' reference service used), shows why arrays travel binary.
#include <benchmark/benchmark.h>

#include <asio/thread_pool.hpp>
#include <cstring>

#include "spotter/backends/sim/tabletop_env.hpp"
#include "spotter/backends/simservice/remote_env.hpp"
#include "spotter/backends/simservice/world_server.hpp"
#include "spotter/codec/base64.hpp"
#include "spotter/runtime/run.hpp"

using namespace spotter;
using namespace spotter::simservice;

namespace {

ActionChunk wiggle(int steps) {  // keeps the arm near where it is, the gripper open
  ActionChunk c;
  c.actions = Eigen::MatrixXd::Zero(steps, 7);
  for (int i = 0; i < steps; ++i) c.actions(i, 0) = (i % 2 == 0) ? 0.2 : -0.2;
  c.actions.col(6).setConstant(-1.0);
  c.execute_steps = steps;
  return c;
}

struct Served {
  std::unique_ptr<WorldServer> server;
  asio::io_context context;
  RealClock clock{context};
  transport::HttpClient http{context.get_executor()};
  std::unique_ptr<RemoteEnv<RealClock>> env;

  explicit Served(int image_px, bool frames, std::vector<std::string> depth = {}) {
    WorldServerOptions o;
    o.image_px = image_px;
    auto started = WorldServer::start(o);
    server = std::move(*started);
    auto info = run_to_completion(clock, fetch_info(http, clock, server->url(), std::chrono::seconds(10)));
    RemoteOptions r;
    r.url = server->url();
    r.pace_robot_time = false;
    r.record_frames = frames;
    r.depth_cameras = std::move(depth);
    env = std::make_unique<RemoteEnv<RealClock>>(http, clock, r, **info);
    (void)run_to_completion(clock, env->open("PickLimeToPlate", 500, 0, frames || !r.depth_cameras.empty()));
  }
};

void inprocess_chunk(benchmark::State& state) {
  const bool frames = state.range(1) != 0;
  sim::WorldOptions wo;
  wo.image_px = static_cast<int>(state.range(0));
  wo.render = frames;
  auto world = sim::TabletopWorld::create(*sim::find_task("PickLimeToPlate"), sim::environment_seed(500, 0), wo);
  asio::io_context context;
  RealClock clock(context);
  asio::thread_pool pool(1);
  sim::EnvOptions eo;
  eo.record_frames = frames;
  eo.pace_robot_time = false;
  sim::TabletopEnv<RealClock> env(**world, clock, pool, eo);
  const ActionChunk chunk = wiggle(16);
  for (auto _ : state) {
    auto record = run_to_completion(clock, env.execute(chunk));
    benchmark::DoNotOptimize(record);
  }
}

void protocol_chunk(benchmark::State& state) {
  const bool frames = state.range(1) != 0;
  Served s(static_cast<int>(state.range(0)), frames);
  const ActionChunk chunk = wiggle(16);
  for (auto _ : state) {
    auto record = run_to_completion(s.clock, s.env->execute(chunk));
    if (!record || !*record) state.SkipWithError("step failed");
    benchmark::DoNotOptimize(record);
  }
  state.counters["bytes_per_chunk"] =
      static_cast<double>(s.env->stats().bytes_received + s.env->stats().bytes_sent) / s.env->stats().requests;
}

void inprocess_observation_rgbd(benchmark::State& state) {
  sim::WorldOptions wo;
  wo.image_px = static_cast<int>(state.range(0));
  auto world = sim::TabletopWorld::create(*sim::find_task("PickLimeToPlate"), sim::environment_seed(500, 0), wo);
  for (auto _ : state)
    for (const char* camera : sim::TabletopWorld::cameras) {
      auto view = (*world)->render(camera);
      benchmark::DoNotOptimize(view);
    }
}

void protocol_observation_rgbd(benchmark::State& state) {
  Served s(static_cast<int>(state.range(0)), true, {"left", "right", "wrist"});
  for (auto _ : state) {
    auto o = run_to_completion(s.clock, s.env->observe());
    if (!o || !*o || (**o).depths.size() != 3) state.SkipWithError("observe failed");
    benchmark::DoNotOptimize(o);
  }
  state.counters["reply_bytes"] = static_cast<double>(s.env->stats().bytes_received) / s.env->stats().requests;
}

// ---- the codec alone: one 3-camera RGB + depth observation at 256 px ---------------------------------------------

std::vector<npz::NamedArray> observation_arrays(int side) {
  std::vector<npz::NamedArray> a;
  std::uint32_t x = 7;
  for (const char* camera : {"left", "right", "wrist"}) {
    std::string rgb(static_cast<std::size_t>(side * side * 3), '\0');
    for (auto& c : rgb) c = static_cast<char>((x = x * 1664525u + 1013904223u) >> 24);
    std::string depth(static_cast<std::size_t>(side * side) * sizeof(float), '\0');
    for (std::size_t i = 0; i < depth.size() / 4; ++i) {
      const float d = 0.5f + static_cast<float>(i % 997) * 1e-3f;
      std::memcpy(depth.data() + 4 * i, &d, 4);
    }
    a.push_back({std::string("image/") + camera, npz::Array::from_bytes(npz::DType::u1, {side, side, 3}, rgb)});
    a.push_back({std::string("depth/") + camera, npz::Array::from_bytes(npz::DType::f4, {side, side}, depth)});
  }
  return a;
}

void codec_npz(benchmark::State& state) {
  const auto arrays = observation_arrays(static_cast<int>(state.range(0)));
  std::size_t bytes = 0;
  for (auto _ : state) {
    const std::string body = encode_message(R"("step":1)", arrays);
    auto back = decode_message("observe", body);
    bytes = body.size();
    benchmark::DoNotOptimize(back);
  }
  state.counters["body_bytes"] = static_cast<double>(bytes);
}

int b64_value(char c) {
  if (c >= 'A' && c <= 'Z') return c - 'A';
  if (c >= 'a' && c <= 'z') return c - 'a' + 26;
  if (c >= '0' && c <= '9') return c - '0' + 52;
  return c == '+' ? 62 : c == '/' ? 63 : -1;
}
std::string unbase64(std::string_view text) {  // the bench's own decoder (the library only encodes)
  std::string out;
  out.reserve(text.size() / 4 * 3);
  std::uint32_t acc = 0;
  int bits = 0;
  for (char c : text) {
    const int v = b64_value(c);
    if (v < 0) continue;
    acc = (acc << 6) | static_cast<std::uint32_t>(v);
    bits += 6;
    if (bits >= 8) {
      bits -= 8;
      out.push_back(static_cast<char>((acc >> bits) & 0xff));
    }
  }
  return out;
}

void codec_base64_json(benchmark::State& state) {
  const auto arrays = observation_arrays(static_cast<int>(state.range(0)));
  std::size_t bytes = 0;
  for (auto _ : state) {
    std::string body = "{";
    for (const auto& a : arrays) {
      body += fmt::format("{}\"{}\":{{\"dtype\":\"{}\",\"shape\":[{}],\"__ndarray__\":\"", body.size() > 1 ? "," : "",
                          a.name, npz::descr(a.array.dtype), fmt::join(a.array.shape, ","));
      append_base64(body, std::span(reinterpret_cast<const std::uint8_t*>(a.array.bytes.data()), a.array.bytes.size()));
      body += "\"}";
    }
    body += "}";
    json::Limits limits;
    limits.max_bytes = 64u << 20;
    auto parsed = json::parse(body, limits);
    std::size_t decoded = 0;
    for (const auto& [name, value] : parsed->object()) decoded += unbase64(value.find("__ndarray__")->string()).size();
    bytes = body.size();
    benchmark::DoNotOptimize(decoded);
  }
  state.counters["body_bytes"] = static_cast<double>(bytes);
}

}  // namespace

BENCHMARK(inprocess_chunk)->ArgNames({"px", "frames"})->Args({128, 1})->Args({128, 0})->Unit(benchmark::kMillisecond);
BENCHMARK(protocol_chunk)->ArgNames({"px", "frames"})->Args({128, 1})->Args({128, 0})->Unit(benchmark::kMillisecond);
BENCHMARK(inprocess_observation_rgbd)->ArgName("px")->Arg(256)->Unit(benchmark::kMillisecond);
BENCHMARK(protocol_observation_rgbd)->ArgName("px")->Arg(256)->Unit(benchmark::kMillisecond);
BENCHMARK(codec_npz)->ArgName("px")->Arg(256)->Unit(benchmark::kMillisecond);
BENCHMARK(codec_base64_json)->ArgName("px")->Arg(256)->Unit(benchmark::kMillisecond);
BENCHMARK_MAIN();
