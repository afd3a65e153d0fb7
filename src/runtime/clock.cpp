// The clocks' members that need no template: compiled once, so that a user's translation unit does not generate
// the timer and the run loop again.
#include "spotter/runtime/clock.hpp"

#include <asio/steady_timer.hpp>

#include "spotter/runtime/run.hpp"

namespace spotter {

task<void> RealClock::sleep_for(duration d) {
  asio::steady_timer timer(context_, d);
  co_await timer.async_wait(asio::use_awaitable);
}

void RealClock::run() {
  context_.restart();
  context_.run();
}

task<void> VirtualClock::sleep_for(duration d) { co_await async_sleep(d, asio::use_awaitable); }

void VirtualClock::run() {
  for (;;) {
    context_.restart();
    context_.poll();
    if (jobs_in_flight_ > 0) {
      context_.restart();
      if (context_.run_one() == 0 && jobs_in_flight_ > 0) return;  // a job lost its completion: give up
      continue;
    }
    // A cancelled sleep has completed already: it is dropped without moving time.
    while (!waiters_.empty() && !waiters_.top().wakeup->pending()) waiters_.pop();
    if (waiters_.empty()) return;
    Waiter next = std::move(const_cast<Waiter&>(waiters_.top()));
    waiters_.pop();
    now_ = next.at;
    next.wakeup->fire(asio::error_code{});
  }
}

std::size_t VirtualClock::run_one() {
  context_.restart();
  if (context_.poll_one() > 0) return 1;
  if (jobs_in_flight_ > 0) {
    context_.restart();
    return context_.run_one();  // (0: a job lost its completion, as in run())
  }
  while (!waiters_.empty() && !waiters_.top().wakeup->pending()) waiters_.pop();
  if (waiters_.empty()) return 0;
  Waiter next = std::move(const_cast<Waiter&>(waiters_.top()));
  waiters_.pop();
  now_ = next.at;
  next.wakeup->fire(asio::error_code{});
  context_.restart();
  return context_.poll_one();
}

result<EpisodeResult> run_to_completion(VirtualClock& clock, task<EpisodeResult> work) {
  return run_to_completion<VirtualClock, EpisodeResult>(clock, std::move(work));
}
result<EpisodeResult> run_to_completion(RealClock& clock, task<EpisodeResult> work) {
  return run_to_completion<RealClock, EpisodeResult>(clock, std::move(work));
}

}  // namespace spotter
