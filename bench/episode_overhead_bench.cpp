// Scenario 4, framework overhead per chunk: a whole run_episode with zero-cost adapters, as time per chunk and
// chunks per second; the same with a realistic window of frames attached (3 cameras x 2 frames per chunk), at
// 64 px and at 256 px, counting heap allocations and bytes per chunk: they must not grow with the pixels.
#include <atomic>
#include <cstdlib>
#include <new>

#include "probes.hpp"

namespace {
std::atomic<std::int64_t> allocations{0};
std::atomic<std::int64_t> allocated_bytes{0};
}  // namespace

// Counting replacements of the global allocation functions (malloc/free underneath, on purpose).
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
void* operator new(std::size_t size) {
  allocations.fetch_add(1, std::memory_order_relaxed);
  allocated_bytes.fetch_add(static_cast<std::int64_t>(size), std::memory_order_relaxed);
  if (void* p = std::malloc(size ? size : 1)) return p;
  throw std::bad_alloc();
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }

namespace {
using namespace spotter;

std::vector<Frame> frames_of(int size_px, int frames_per_chunk) {
  std::vector<Frame> frames;
  for (int f = 0; f < frames_per_chunk; ++f) {
    Frame frame;
    for (const char* camera : {"left", "right", "wrist"}) {
      auto pixels =
          std::shared_ptr<std::uint8_t[]>(new std::uint8_t[static_cast<std::size_t>(size_px * size_px * 3)]());
      frame.images.push_back(NamedImage{camera, Image{size_px, size_px, pixels}});
    }
    frames.push_back(std::move(frame));
  }
  return frames;
}

// Args: supervised (0/1), frame size in px (0 = no frames).
void BM_episode_overhead(benchmark::State& state) {
  const bool supervised = state.range(0) != 0;
  const int size_px = static_cast<int>(state.range(1));
  constexpr int chunks = 2000;
  std::int64_t allocs = 0, bytes = 0, total_chunks = 0;
  for (auto _ : state) {
    state.PauseTiming();
    asio::io_context context;
    RealClock clock(context);
    bench::ProbeRig rig;
    if (size_px > 0) rig.env.frames = frames_of(size_px, 2);
    rig.config.step_budget = 16 * chunks;
    Trace trace;
    const Robot robot{rig.env, rig.policy};
    auto never = [] { return false; };
    const auto allocs_before = allocations.load();
    const auto bytes_before = allocated_bytes.load();
    state.ResumeTiming();
    auto result = run_to_completion(
        clock, supervised ? run_episode(clock, robot, Supervision{rig.screener, rig.judge, rig.repairer}, never,
                                        rig.config, trace)
                          : run_episode(clock, robot, never, rig.config, trace));
    state.PauseTiming();
    allocs += allocations.load() - allocs_before;
    bytes += allocated_bytes.load() - bytes_before;
    total_chunks += chunks;
    if (!result || result->summary.policy_chunks != chunks) state.SkipWithError("the episode did not run");
    state.ResumeTiming();
  }
  state.counters["chunks_per_s"] = benchmark::Counter(static_cast<double>(total_chunks), benchmark::Counter::kIsRate);
  state.counters["ns_per_chunk"] =
      benchmark::Counter(static_cast<double>(total_chunks), benchmark::Counter::kIsRate | benchmark::Counter::kInvert);
  state.counters["allocs_per_chunk"] = static_cast<double>(allocs) / static_cast<double>(total_chunks);
  state.counters["bytes_per_chunk"] = static_cast<double>(bytes) / static_cast<double>(total_chunks);
}
}  // namespace

int main(int argc, char** argv) {
  benchmark::RegisterBenchmark("framework/episode_overhead", BM_episode_overhead)
      ->ArgNames({"supervised", "frame_px"})
      ->Args({0, 0})
      ->Args({1, 0})
      ->Args({1, 64})
      ->Args({1, 256})
      ->Unit(benchmark::kMillisecond);
  return spotter::bench::run_benchmarks(argc, argv);
}
