#pragma once
// Clocks. Both give now() and an awaitable sleep_for() on one io_context, and run() drives that context.
//
// RealClock: steady time and asio::steady_timer.
// VirtualClock: time stands still while anything is runnable and jumps to the earliest wake-up when
// nothing is. Work offloaded to a thread pool (offload.hpp) counts as runnable: the clock never jumps while
// such a job is in flight. Schedules with seconds of modelled latency run in microseconds, and the same
// program always produces the same interleaving. Real sockets are not modelled: use RealClock for them.
//
// Both sleeps honour Asio's per-operation cancellation (the awaiting coroutine's cancellation slot): a cancelled
// sleep completes at once with asio::error::operation_aborted (thrown by use_awaitable), and a cancelled virtual
// sleep is no longer a wake-up the clock jumps to.
//
// Construct a clock after its io_context and destroy it before (pending sleeps die with the clock). Their
// non-template members are compiled in spotter::spotter (src/runtime/clock.cpp).
#include <algorithm>
#include <asio/associated_cancellation_slot.hpp>
#include <asio/associated_executor.hpp>
#include <asio/async_result.hpp>
#include <asio/error.hpp>
#include <asio/io_context.hpp>
#include <asio/post.hpp>
#include <asio/use_awaitable.hpp>
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <queue>
#include <utility>
#include <vector>

#include "spotter/core/task.hpp"
#include "spotter/core/time.hpp"

namespace spotter {

class RealClock {
 public:
  explicit RealClock(asio::io_context& context) : context_(context), epoch_(std::chrono::steady_clock::now()) {}

  duration now() const { return std::chrono::duration_cast<duration>(std::chrono::steady_clock::now() - epoch_); }
  task<void> sleep_for(duration d);  // on an asio::steady_timer (src/runtime/clock.cpp)
  void job_started() noexcept {}
  void job_finished() noexcept {}
  /// Runs the io_context until it has no more work.
  void run();
  asio::io_context& context() noexcept { return context_; }
  /// now() is steady time since this point.
  std::chrono::steady_clock::time_point steady_epoch() const noexcept { return epoch_; }

 private:
  asio::io_context& context_;
  std::chrono::steady_clock::time_point epoch_;
};

class VirtualClock {
 public:
  explicit VirtualClock(asio::io_context& context) : context_(context) {}
  VirtualClock(const VirtualClock&) = delete;
  VirtualClock& operator=(const VirtualClock&) = delete;

  duration now() const noexcept { return now_; }

  /// Completes once virtual time has advanced by `d` (at once, but after a yield, for d <= 0), with an error_code:
  /// operation_aborted if the operation's cancellation slot fired first (any cancellation type: nothing happened).
  template <class CompletionToken>
  auto async_sleep(duration d, CompletionToken&& token) {
    return asio::async_initiate<CompletionToken, void(asio::error_code)>(
        [this, d](auto handler) {
          using handler_type = decltype(handler);
          auto slot = asio::get_associated_cancellation_slot(handler);
          auto wakeup = std::make_shared<Wakeup<handler_type>>(std::move(handler), context_, live_sleeps_);
          if (slot.is_connected()) {
            wakeup->slot = slot;
            // A weak reference: the wake-up may be gone (woken, or the clock destroyed) when a signal comes.
            slot.assign([w = std::weak_ptr<WakeupBase>(wakeup)](asio::cancellation_type type) {
              if (auto live = w.lock(); live && type != asio::cancellation_type::none)
                live->fire(asio::error::operation_aborted);
            });
          }
          ++live_sleeps_;
          waiters_.push(Waiter{now_ + std::max(d, duration::zero()), next_sequence_++, std::move(wakeup)});
        },
        token);
  }
  task<void> sleep_for(duration d);  // async_sleep as a coroutine (src/runtime/clock.cpp)

  /// A job was offloaded (call on the io_context thread) / its completion was delivered back.
  void job_started() noexcept { ++jobs_in_flight_; }
  void job_finished() noexcept { --jobs_in_flight_; }
  /// Sleeps not yet woken or cancelled.
  std::size_t pending_sleeps() const noexcept { return live_sleeps_; }

  /// Runs the context: everything runnable first, then the earliest wake-up, until nothing is left.
  void run();
  /// One step of run(): one handler, after jumping to the earliest wake-up if nothing is runnable. 0 when nothing
  /// is left (a test that interrupts a schedule after every step drives it with this).
  std::size_t run_one();
  asio::io_context& context() noexcept { return context_; }

 private:
  struct WakeupBase {
    virtual ~WakeupBase() = default;
    /// Posts the completion (a wake-up, or its cancellation) unless it was posted already.
    virtual void fire(asio::error_code ec) = 0;
    bool pending() const noexcept { return !fired; }
    bool fired = false;
  };
  template <class Handler>
  struct Wakeup final : WakeupBase {
    Wakeup(Handler h, asio::io_context& context, std::size_t& live)
        : handler(std::move(h)), context_ref(context), live_sleeps(live) {}
    ~Wakeup() override {
      if (!fired && slot.is_connected()) slot.clear();  // a sleep that dies with the clock
    }
    void fire(asio::error_code ec) override {
      if (fired) return;
      fired = true;
      --live_sleeps;
      auto executor = asio::get_associated_executor(handler, context_ref.get_executor());
      // The slot is cleared by the completion, not here: fire() may run inside the slot's own handler.
      asio::post(executor, [h = std::move(handler), ec, s = slot]() mutable {
        if (s.is_connected()) s.clear();
        std::move(h)(ec);
      });
    }
    Handler handler;
    asio::io_context& context_ref;
    std::size_t& live_sleeps;
    asio::cancellation_slot slot;
  };
  struct Waiter {
    duration at;
    std::uint64_t sequence;  // FIFO among equal wake-up times: deterministic order
    std::shared_ptr<WakeupBase> wakeup;
  };
  struct Later {
    bool operator()(const Waiter& a, const Waiter& b) const noexcept {
      return a.at != b.at ? a.at > b.at : a.sequence > b.sequence;
    }
  };

  asio::io_context& context_;
  duration now_{};
  std::uint64_t next_sequence_ = 0;
  std::size_t jobs_in_flight_ = 0;
  std::size_t live_sleeps_ = 0;
  std::priority_queue<Waiter, std::vector<Waiter>, Later> waiters_;
};

}  // namespace spotter
