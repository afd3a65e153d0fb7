#include "spotter/runtime/clock.hpp"

#include <asio/co_spawn.hpp>
#include <asio/detached.hpp>
#include <asio/experimental/channel.hpp>
#include <asio/thread_pool.hpp>
#include <stdexcept>
#include <string>
#include <vector>

#include "spotter/runtime/offload.hpp"
#include "support.hpp"

using namespace spotter;
using std::chrono::milliseconds;

TEST_CASE("the virtual clock wakes sleepers in time order, FIFO among equals, and jumps", "[clock]") {
  asio::io_context context;
  VirtualClock clock(context);
  std::vector<std::string> order;
  auto sleeper = [&](std::string name, duration d) -> task<void> {
    co_await clock.sleep_for(d);
    order.push_back(name + "@" + std::to_string(std::chrono::duration_cast<milliseconds>(clock.now()).count()));
  };
  asio::co_spawn(context, sleeper("c", seconds(3)), asio::detached);
  asio::co_spawn(context, sleeper("a", seconds(1)), asio::detached);
  asio::co_spawn(context, sleeper("b1", seconds(2)), asio::detached);
  asio::co_spawn(context, sleeper("b2", seconds(2)), asio::detached);
  asio::co_spawn(context, sleeper("zero", duration::zero()), asio::detached);
  clock.run();
  CHECK(order == std::vector<std::string>{"zero@0", "a@1000", "b1@2000", "b2@2000", "c@3000"});
  CHECK(clock.now() == seconds(3));
  CHECK(clock.pending_sleeps() == 0);
}

TEST_CASE("the virtual clock never jumps while offloaded work is in flight", "[clock][offload]") {
  asio::io_context context;
  VirtualClock clock(context);
  asio::thread_pool pool(2);
  duration seen_after_job{-1};
  duration sleeper_woke{-1};
  auto worker = [&]() -> task<void> {
    const long sum = co_await offload(pool, clock, [] {
      long s = 0;
      for (long i = 0; i < 2'000'000; ++i) s += i % 7;
      return s;
    });
    CHECK(sum > 0);
    seen_after_job = clock.now();
  };
  auto sleeper = [&]() -> task<void> {
    co_await clock.sleep_for(seconds(1));
    sleeper_woke = clock.now();
  };
  asio::co_spawn(context, worker(), asio::detached);
  asio::co_spawn(context, sleeper(), asio::detached);
  clock.run();
  CHECK(seen_after_job == duration::zero());
  CHECK(sleeper_woke == seconds(1));
}

TEST_CASE("offload returns values, runs void jobs, and rethrows a job's exception", "[clock][offload]") {
  asio::io_context context;
  VirtualClock clock(context);
  asio::thread_pool pool(1);
  auto work = [&]() -> task<std::string> {
    int side_effect = 0;
    co_await offload(pool, clock, [&] { side_effect = 7; });
    const int doubled = co_await offload(pool, clock, [] { return 21 * 2; });
    std::string message;
    try {
      co_await offload(pool, clock, []() -> int { throw std::runtime_error("job failed"); });
    } catch (const std::runtime_error& e) {
      message = e.what();
    }
    co_return std::to_string(side_effect) + "/" + std::to_string(doubled) + "/" + message;
  };
  auto outcome = run_to_completion(clock, work());
  REQUIRE(outcome);
  CHECK(*outcome == "7/42/job failed");
}

TEST_CASE("run_to_completion reports a deadlock instead of hanging", "[clock]") {
  asio::io_context context;
  VirtualClock clock(context);
  asio::experimental::channel<void(asio::error_code, int)> never(context, 1);
  auto stuck = [&]() -> task<int> { co_return co_await never.async_receive(asio::use_awaitable); };
  auto outcome = run_to_completion(clock, stuck());
  REQUIRE(!outcome);
  CHECK(outcome.error().code == errc::deadlock);
}

TEST_CASE("the real clock is monotonic and completes a zero sleep", "[clock]") {
  asio::io_context context;
  RealClock clock(context);
  const duration before = clock.now();
  auto work = [&]() -> task<int> {
    co_await clock.sleep_for(duration::zero());
    co_return 1;
  };
  auto outcome = run_to_completion(clock, work());
  REQUIRE(outcome);
  CHECK(clock.now() >= before);
}
