// The client side of one policy-server round trip, without the network or the server: encoding a 3-camera
// observation (224x224 RGB each, resized from the embedded world's 128 px or already at 224) and decoding a
// 50-step x 12-D reply, for both protocols (HTTP + NPZ with libzip's deflate, openpi's msgpack). The server's own
// time is what the fixture servers report (the README puts the two side by side).
#include <benchmark/benchmark.h>

#include <cstdio>
#include <cstdlib>

#include <cstring>

#include "spotter/backends/policy/http_npz_policy.hpp"
#include "spotter/backends/policy/openpi_policy.hpp"
#include "spotter/codec/npz.hpp"

using namespace spotter;
using namespace spotter::policy;
using namespace spotter::npz;

namespace {

Image noise_image(int side, std::uint32_t seed) {  // camera-like content: deflate cannot squeeze noise to nothing
  auto rgb = std::make_shared<std::uint8_t[]>(static_cast<std::size_t>(side * side * 3));
  std::uint32_t x = seed;
  for (int i = 0; i < side * side * 3; ++i) {
    x = x * 1664525u + 1013904223u;
    rgb[static_cast<std::size_t>(i)] = static_cast<std::uint8_t>((i / 3 % side) + (x >> 29));  // a gradient + noise
  }
  return Image{side, side, std::move(rgb)};
}

Observation observation(int side) {
  Observation o;
  o.images.push_back({"left", noise_image(side, 1)});
  o.images.push_back({"right", noise_image(side, 2)});
  o.images.push_back({"wrist", noise_image(side, 3)});
  for (int a = 0; a < 2; ++a) {
    ArmState arm;
    arm.ee_pose.translation() = Eigen::Vector3d(0.3, 0.1 * a, 0.2);
    arm.aperture_mm = 30;
    arm.joints = Eigen::VectorXd::Constant(7, 0.1);
    o.arms.push_back(arm);
  }
  return o;
}

Eigen::MatrixXd reply_actions() { return Eigen::MatrixXd::Random(50, 12); }

void npz_encode(benchmark::State& state) {
  const Observation o = observation(static_cast<int>(state.range(0)));
  std::size_t bytes = 0;
  for (auto _ : state) {
    NpzInferRequest r;
    r.request_id = "bench-1";
    r.task_description = "pick up the lime and place it on the plate";
    r.primary = *camera_image(o, "left", 224);
    r.secondary = *camera_image(o, "right", 224);
    r.wrist = *camera_image(o, "wrist", 224);
    r.proprio = *robosuite_proprio(o);
    auto body = encode_infer_request(r, state.range(1) != 0);
    bytes = body->size();
    benchmark::DoNotOptimize(body);
  }
  state.counters["body_bytes"] = static_cast<double>(bytes);
}

void npz_decode(benchmark::State& state) {
  const Eigen::MatrixXd actions = reply_actions();
  std::vector<double> flat(actions.data(), actions.data() + actions.size());  // any order: the values do not matter
  std::vector<NamedArray> arrays;
  // A reply as the reference server writes it (every metadata field its validator requires).
  arrays.push_back({"__metadata__", Array::from_text(R"({"kind":"inference_response","protocol_version":2,)"
                                                     R"("request_id":"bench-1","selected_index":0,)"
                                                     R"("elapsed_seconds":0.04})")});
  arrays.push_back({"actions", Array::from_doubles(flat, {1, 50, 12})});
  arrays.push_back({"values", Array::from_doubles({0.5}, {1})});
  arrays.push_back({"seeds", Array::from_bytes(DType::i8, {1}, std::string(8, '\0'))});
  const std::string body = *write_npz(arrays, true);
  const NpzReplyCheck check{"bench-1", 1, 12, "bench"};
  if (auto refused = decode_infer_reply(body, check); !refused) {  // a bench of a refusal measures nothing
    std::fprintf(stderr, "npz_decode: %s\n", refused.error().message.c_str());
    std::exit(1);
  }
  for (auto _ : state) {
    auto reply = decode_infer_reply(body, check);
    auto chunk = checked_chunk(reply->actions, 12, 25, 7, "bench");
    benchmark::DoNotOptimize(chunk);
  }
  state.counters["body_bytes"] = static_cast<double>(body.size());
}

void openpi_encode(benchmark::State& state) {
  const Observation o = observation(static_cast<int>(state.range(0)));
  OpenpiOptions options;
  options.layout = OpenpiLayout::robotwin;  // three cameras and a 14-D state
  options.cameras = {"left", "right", "wrist"};
  std::size_t bytes = 0;
  for (auto _ : state) {
    auto message = encode_openpi_observation(o, "put the bowl on the plate", options, false);
    bytes = message->size();
    benchmark::DoNotOptimize(message);
  }
  state.counters["message_bytes"] = static_cast<double>(bytes);
}

void openpi_decode(benchmark::State& state) {
  // The reply as openpi's server packs it: {"actions": ndarray float32 [50, 12], "server_timing": {...}}.
  const Eigen::MatrixXd actions = reply_actions();
  std::string data(50 * 12 * sizeof(float), '\0');
  for (int i = 0; i < 50 * 12; ++i) {
    const auto f = static_cast<float>(actions.data()[i]);
    std::memcpy(data.data() + i * sizeof f, &f, sizeof f);
  }
  std::string message =
      "\x82\xa7"
      "actions\x84\xc4\x0b__ndarray__\xc3\xc4\x04"
      "data\xc5";
  message += static_cast<char>(data.size() >> 8);
  message += static_cast<char>(data.size() & 0xff);
  message += data;
  message +=
      "\xc4\x05"
      "dtype\xa3<f4\xc4\x05"
      "shape\x92\x32\x0c";
  message +=
      "\xad"
      "server_timing\x81\xa8"
      "infer_ms\xcb";
  message += std::string("\x40\x45\x00\x00\x00\x00\x00\x00", 8);  // 42.0
  OpenpiOptions options;
  options.action_dims = 12;
  options.execute_steps = 25;
  for (auto _ : state) {
    auto reply = decode_openpi_reply(message, options);
    if (!reply) state.SkipWithError(reply.error().message.c_str());
    benchmark::DoNotOptimize(reply);
  }
  state.counters["message_bytes"] = static_cast<double>(message.size());
}

}  // namespace

// World images of 128 px (resized) or 224 px; the body deflated (the protocol's default) or stored.
BENCHMARK(npz_encode)
    ->ArgNames({"px", "deflate"})
    ->Args({128, 1})
    ->Args({224, 1})
    ->Args({224, 0})
    ->Unit(benchmark::kMicrosecond);
BENCHMARK(npz_decode)->Unit(benchmark::kMicrosecond);
BENCHMARK(openpi_encode)->Arg(128)->Arg(224)->Unit(benchmark::kMicrosecond);
BENCHMARK(openpi_decode)->Unit(benchmark::kMicrosecond);
BENCHMARK_MAIN();
