#pragma once
// Runs CPU-heavy adapter work (physics, rendering, encoding) on a thread pool and resumes the awaiting
// coroutine on its own executor. The clock is told, so a virtual clock never jumps while the job runs.
#include <asio/associated_executor.hpp>
#include <asio/async_result.hpp>
#include <asio/executor_work_guard.hpp>
#include <asio/post.hpp>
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
            asio::post(pool, [handler = std::move(handler), work = std::move(work), &fn]() mutable {
              std::exception_ptr failure;
              std::optional<V> value;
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
              // The completion runs on the awaiting executor, and only once this thread has left post(): the
              // resumed coroutine may end the episode and its io_context be destroyed right after it, so nothing
              // here may still be inside the io_context then. The work guard travels with the completion too.
              auto posted = std::make_shared<std::atomic<bool>>(false);
              auto executor = work.get_executor();
              asio::post(executor, [handler = std::move(handler), work = std::move(work), failure,
                                    value = std::move(value), posted]() mutable {
                posted->wait(false);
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
