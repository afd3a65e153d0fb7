#pragma once
// Runs CPU-heavy adapter work (physics, rendering, encoding) on a thread pool and resumes the awaiting
// coroutine on its own executor. The clock is told, so a virtual clock never jumps while the job runs.
//
// Cancellation (the awaiting coroutine's cancellation slot, any type): a job that has not started when the pool
// reaches it is skipped; a job already running cannot be interrupted, so it completes and its result is dropped.
// Either way the awaiting coroutine resumes only once the pool is done with the job (the job may refer to the
// coroutine's frame), and then sees asio::error::operation_aborted (thrown).
#include <asio/associated_cancellation_slot.hpp>
#include <asio/associated_executor.hpp>
#include <asio/async_result.hpp>
#include <asio/error.hpp>
#include <asio/executor_work_guard.hpp>
#include <asio/post.hpp>
#include <asio/system_error.hpp>
#include <asio/thread_pool.hpp>
#include <asio/use_awaitable.hpp>
#include <atomic>
#include <exception>
#include <functional>
#include <memory>
#include <optional>
#include <type_traits>
#include <utility>
#include <variant>

#include "spotter/core/task.hpp"

namespace spotter {

namespace detail {
template <class R>
using offload_value = std::conditional_t<std::is_void_v<R>, std::monostate, R>;
}

template <class Clock, class F>
task<std::invoke_result_t<F&>> offload(asio::thread_pool& pool, Clock& clock, F fn) {
  using R = std::invoke_result_t<F&>;
  using V = detail::offload_value<R>;
  struct InFlight {  // keeps the clock's count right even when the job throws
    Clock& clock;
    explicit InFlight(Clock& c) : clock(c) { clock.job_started(); }
    ~InFlight() { clock.job_finished(); }
    InFlight(const InFlight&) = delete;
    InFlight& operator=(const InFlight&) = delete;
  } in_flight(clock);
  // Asio rethrows the exception_ptr of the completion in the awaiting coroutine.
  std::optional<V> value =
      co_await asio::async_initiate<decltype(asio::use_awaitable), void(std::exception_ptr, std::optional<V>)>(
          [&pool, &fn](auto handler) {
            auto work = asio::make_work_guard(asio::get_associated_executor(handler));
            // Set on the io_context thread by a cancellation, read by the pool thread.
            auto abandoned = std::make_shared<std::atomic<bool>>(false);
            auto slot = asio::get_associated_cancellation_slot(handler);
            if (slot.is_connected())
              slot.assign([abandoned](asio::cancellation_type type) {
                if (type != asio::cancellation_type::none) abandoned->store(true);
              });
            asio::post(pool, [handler = std::move(handler), work = std::move(work), &fn, abandoned, slot]() mutable {
              std::exception_ptr failure;
              std::optional<V> value;
              if (!abandoned->load()) {
                try {
                  if constexpr (std::is_void_v<R>) {
                    std::invoke(fn);
                    value.emplace();
                  } else {
                    value.emplace(std::invoke(fn));
                  }
                } catch (...) {
                  failure = std::current_exception();
                }
              }
              // The completion runs on the awaiting executor, and only once this thread has left post(): the
              // resumed coroutine may end the episode and its io_context be destroyed right after it, so nothing
              // here may still be inside the io_context then. The work guard travels with the completion too.
              auto posted = std::make_shared<std::atomic<bool>>(false);
              auto executor = work.get_executor();
              asio::post(executor, [handler = std::move(handler), work = std::move(work), failure,
                                    value = std::move(value), posted, abandoned, slot]() mutable {
                posted->wait(false);
                if (slot.is_connected()) slot.clear();  // on the io_context thread, where the signal lives
                if (abandoned->load()) {                // cancelled: whatever the job produced is dropped
                  failure = std::make_exception_ptr(asio::system_error(asio::error::operation_aborted));
                  value.reset();
                }
                std::move(handler)(failure, std::move(value));
                work.reset();
              });
              posted->store(true);
              posted->notify_one();
            });
          },
          asio::use_awaitable);
  if constexpr (!std::is_void_v<R>) co_return std::move(*value);
}

}  // namespace spotter
