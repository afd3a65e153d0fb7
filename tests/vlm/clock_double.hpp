#pragma once
// A clock test double for the VLM tests: time moves only when a test sets it, sleeps return at once and are
// recorded. It drives the io_context like RealClock, so real sockets work under it.
#include <asio/io_context.hpp>
#include <vector>

#include "spotter/core/task.hpp"
#include "spotter/core/time.hpp"

namespace spotter::testing {

struct ManualClockDouble {
  explicit ManualClockDouble(asio::io_context& context) : io(context) {}
  asio::io_context& io;
  duration t{};
  bool sleeps_advance = false;  // a sleep moves the time on by its length (deadline tests)
  std::vector<duration> slept;
  duration now() const { return t; }
  task<void> sleep_for(duration d) {
    slept.push_back(d);
    if (sleeps_advance) t += d;
    co_return;
  }
  void job_started() noexcept {}
  void job_finished() noexcept {}
  void run() {
    io.restart();
    io.run();
  }
  asio::io_context& context() { return io; }
};

}  // namespace spotter::testing
