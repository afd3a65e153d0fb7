#pragma once
// The baselines every scheduling benchmark is compared against, in the same executable run:
//   raw Asio channel hand-off between two coroutines on one io_context,
//   a std::mutex + std::condition_variable queue between two threads,
//   an atomic spin ping-pong between two threads (the floor on this machine).
// Each reports the one-way hand-off time per message as its iteration time.
#include <benchmark/benchmark.h>

#include <algorithm>
#include <asio/co_spawn.hpp>
#include <asio/detached.hpp>
#include <asio/experimental/channel.hpp>
#include <asio/io_context.hpp>
#include <asio/use_awaitable.hpp>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <mutex>
#include <thread>
#include <vector>
#ifdef SPOTTER_CALLGRIND_PROBE
#include <valgrind/callgrind.h>
#include <cstdio>
#endif

namespace spotter::bench {

/// Instruction counting (scripts/bench.sh --instructions): how many measured intervals callgrind collected, and of
/// which kind, printed at exit so that the script can divide.
struct CollectedIntervals {
  long framework = 0;
  long channel_round_trips = 0;
#ifdef SPOTTER_CALLGRIND_PROBE
  ~CollectedIntervals() {
    std::fprintf(stderr, "collected intervals: framework %ld, channel round trips %ld\n", framework,
                 channel_round_trips);
  }
#endif
};
inline CollectedIntervals collected;

inline double percentile_of(std::vector<double> samples, double p) {
  if (samples.empty()) return 0;
  const auto k = static_cast<std::size_t>(p / 100.0 * static_cast<double>(samples.size() - 1));
  std::nth_element(samples.begin(), samples.begin() + static_cast<std::ptrdiff_t>(k), samples.end());
  return samples[k];
}

/// Arg: the channels' capacity (0: a rendezvous, as Boost.Cobalt's published figures; 1: spotter's case).
inline void BM_baseline_asio_channel_handoff(benchmark::State& state) {
  constexpr int messages = 4096;
  const auto capacity = static_cast<std::size_t>(state.range(0));
  std::vector<double> one_way_ns;
  for (auto _ : state) {
    asio::io_context context;
    asio::experimental::channel<void(asio::error_code, int)> to(context, capacity), back(context, capacity);
    double total_ns = 0;
    auto consumer = [&]() -> asio::awaitable<void> {
      for (int i = 0; i < messages; ++i) {
        co_await to.async_receive(asio::use_awaitable);
        co_await back.async_send(asio::error_code{}, i, asio::use_awaitable);
      }
    };
    auto producer = [&]() -> asio::awaitable<void> {
      for (int i = 0; i < messages; ++i) {
#ifdef SPOTTER_CALLGRIND_PROBE
        CALLGRIND_TOGGLE_COLLECT;
#endif
        const auto t0 = std::chrono::steady_clock::now();
        co_await to.async_send(asio::error_code{}, i, asio::use_awaitable);
        co_await back.async_receive(asio::use_awaitable);
        const double round_trip_ns =
            std::chrono::duration<double, std::nano>(std::chrono::steady_clock::now() - t0).count();
        total_ns += round_trip_ns;
        one_way_ns.push_back(round_trip_ns / 2);
#ifdef SPOTTER_CALLGRIND_PROBE
        CALLGRIND_TOGGLE_COLLECT;
        ++collected.channel_round_trips;
#endif
      }
    };
    asio::co_spawn(context, consumer(), asio::detached);
    asio::co_spawn(context, producer(), asio::detached);
    context.run();
    state.SetIterationTime(total_ns / messages / 2 * 1e-9);  // one way
  }
  state.counters["p50_ns"] = percentile_of(one_way_ns, 50);
  state.counters["p99_ns"] = percentile_of(one_way_ns, 99);
}

inline void BM_baseline_mutex_condvar_handoff(benchmark::State& state) {
  constexpr int messages = 2048;
  for (auto _ : state) {
    std::mutex m;
    std::condition_variable cv;
    std::deque<int> to, back;
    std::thread consumer([&] {
      for (int i = 0; i < messages; ++i) {
        std::unique_lock lock(m);
        cv.wait(lock, [&] { return !to.empty(); });
        to.pop_front();
        back.push_back(i);
        cv.notify_all();
      }
    });
    const auto t0 = std::chrono::steady_clock::now();
    for (int i = 0; i < messages; ++i) {
      std::unique_lock lock(m);
      to.push_back(i);
      cv.notify_all();
      cv.wait(lock, [&] { return !back.empty(); });
      back.pop_front();
    }
    const double total_ns = std::chrono::duration<double, std::nano>(std::chrono::steady_clock::now() - t0).count();
    consumer.join();
    state.SetIterationTime(total_ns / messages / 2 * 1e-9);
  }
}

inline void BM_baseline_atomic_spin_pingpong(benchmark::State& state) {
  constexpr int messages = 100'000;
  for (auto _ : state) {
    std::atomic<int> ball{0};
    std::thread other([&] {
      for (int i = 0; i < messages; ++i) {
        while (ball.load(std::memory_order_acquire) != 2 * i + 1) {
        }
        ball.store(2 * i + 2, std::memory_order_release);
      }
    });
    const auto t0 = std::chrono::steady_clock::now();
    for (int i = 0; i < messages; ++i) {
      ball.store(2 * i + 1, std::memory_order_release);
      while (ball.load(std::memory_order_acquire) != 2 * i + 2) {
      }
    }
    const double total_ns = std::chrono::duration<double, std::nano>(std::chrono::steady_clock::now() - t0).count();
    other.join();
    state.SetIterationTime(total_ns / messages / 2 * 1e-9);
  }
}

inline void register_baselines() {
  benchmark::RegisterBenchmark("baseline/asio_channel_handoff", BM_baseline_asio_channel_handoff)
      ->ArgName("capacity")
      ->Arg(0)
      ->Arg(1)
      ->UseManualTime()
      ->Iterations(40)
      ->Unit(benchmark::kNanosecond);
  benchmark::RegisterBenchmark("baseline/mutex_condvar_handoff", BM_baseline_mutex_condvar_handoff)
      ->UseManualTime()
      ->Iterations(40)
      ->Unit(benchmark::kNanosecond);
  benchmark::RegisterBenchmark("baseline/atomic_spin_pingpong", BM_baseline_atomic_spin_pingpong)
      ->UseManualTime()
      ->Iterations(40)
      ->Unit(benchmark::kNanosecond);
}

}  // namespace spotter::bench
