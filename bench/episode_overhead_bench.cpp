// Scenario 4, framework overhead per chunk: a whole run_episode with zero-cost adapters, as time and heap
// allocations per chunk; the same with a realistic window of frames attached (3 cameras x 2 frames per chunk), at
// 64 px and at 256 px (the allocations must not grow with the pixels). The adapters' own cost — the same
// observe / infer / execute / screen calls made back to back by a bare loop — is measured in the same iteration and
// subtracted: framework_ns_per_chunk and framework_allocs_per_chunk are what spotter adds.
//
// Every heap allocation counts, at the C library's level (malloc, calloc, realloc and the aligned allocations Asio
// uses for coroutine frames), not only operator new.
#include <atomic>
#include <cstdlib>
#include <new>

#include "probes.hpp"

namespace {
std::atomic<std::int64_t> allocations{0};
}  // namespace

// Interposed C allocation functions, forwarding to glibc's own.
extern "C" {
void* __libc_malloc(std::size_t);
void* __libc_calloc(std::size_t, std::size_t);
void* __libc_realloc(void*, std::size_t);
void* __libc_memalign(std::size_t, std::size_t);
void* malloc(std::size_t size) {
  allocations.fetch_add(1, std::memory_order_relaxed);
  return __libc_malloc(size);
}
void* calloc(std::size_t n, std::size_t size) {
  allocations.fetch_add(1, std::memory_order_relaxed);
  return __libc_calloc(n, size);
}
void* realloc(void* p, std::size_t size) {
  allocations.fetch_add(1, std::memory_order_relaxed);
  return __libc_realloc(p, size);
}
void* aligned_alloc(std::size_t align, std::size_t size) {
  allocations.fetch_add(1, std::memory_order_relaxed);
  return __libc_memalign(align, size);
}
void* memalign(std::size_t align, std::size_t size) {
  allocations.fetch_add(1, std::memory_order_relaxed);
  return __libc_memalign(align, size);
}
int posix_memalign(void** out, std::size_t align, std::size_t size) {
  allocations.fetch_add(1, std::memory_order_relaxed);
  *out = __libc_memalign(align, size);
  return *out == nullptr ? ENOMEM : 0;
}
}

namespace {
using namespace spotter;
using steady = std::chrono::steady_clock;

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

// The adapters alone: the calls an episode makes, back to back, with nothing of spotter between them.
task<void> bare_loop(bench::ProbeRig& rig, int chunks, bool supervised, int period) {
  const Window window;
  const EpisodeView view;
  for (int i = 0; i < chunks; ++i) {
    auto observation = co_await rig.env.observe();
    auto chunk = co_await rig.policy.infer(*observation, "bench");
    auto record = co_await rig.env.execute(*chunk);
    if (supervised && (i + 1) % period == 0) (void)co_await rig.screener.screen(window, view);
  }
}

struct Cost {
  double ns = 0;
  std::int64_t allocations = 0;
};
template <class F>
Cost measure(F run) {
  const auto allocations_before = allocations.load();
  const auto t0 = steady::now();
  run();
  return {std::chrono::duration<double, std::nano>(steady::now() - t0).count(),
          allocations.load() - allocations_before};
}

// Args: supervised (0/1), frame size in px (0 = no frames).
void BM_episode_overhead(benchmark::State& state) {
  const bool supervised = state.range(0) != 0;
  const int size_px = static_cast<int>(state.range(1));
  constexpr int chunks = 2000;
  Cost episode_total, bare_total;
  std::int64_t total_chunks = 0;
  for (auto _ : state) {
    asio::io_context context;
    RealClock clock(context);
    bench::ProbeRig rig;
    if (size_px > 0) rig.env.frames = frames_of(size_px, 2);
    rig.config.step_budget = 16 * chunks;
    const Cost bare = measure([&] { (void)run_to_completion(clock, bare_loop(rig, chunks, supervised, 2)); });
    rig.env.steps = 0;
    Trace trace;
    const Robot robot{rig.env, rig.policy};
    auto never = [] { return false; };
    result<EpisodeResult> outcome = fail(errc::adapter_failure, "not run");
    const Cost episode = measure([&] {
      outcome = run_to_completion(
          clock, supervised ? run_episode(clock, robot, Supervision{rig.screener, rig.judge, rig.repairer}, never,
                                          rig.config, trace)
                            : run_episode(clock, robot, never, rig.config, trace));
    });
    if (!outcome || outcome->summary.policy_chunks != chunks) state.SkipWithError("the episode did not run");
    state.SetIterationTime(episode.ns * 1e-9);
    episode_total.ns += episode.ns;
    episode_total.allocations += episode.allocations;
    bare_total.ns += bare.ns;
    bare_total.allocations += bare.allocations;
    total_chunks += chunks;
  }
  const auto per_chunk = [&](double v) { return v / static_cast<double>(total_chunks); };
  state.counters["ns_per_chunk"] = per_chunk(episode_total.ns);
  state.counters["allocs_per_chunk"] = per_chunk(static_cast<double>(episode_total.allocations));
  state.counters["framework_ns_per_chunk"] = per_chunk(episode_total.ns - bare_total.ns);
  state.counters["framework_allocs_per_chunk"] =
      per_chunk(static_cast<double>(episode_total.allocations - bare_total.allocations));
}
}  // namespace

int main(int argc, char** argv) {
  benchmark::RegisterBenchmark("framework/episode_overhead", BM_episode_overhead)
      ->ArgNames({"supervised", "frame_px"})
      ->Args({0, 0})
      ->Args({1, 0})
      ->Args({1, 64})
      ->Args({1, 256})
      ->UseManualTime()
      ->Unit(benchmark::kMillisecond);
  return spotter::bench::run_benchmarks(argc, argv);
}
