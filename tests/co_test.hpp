#pragma once
// One way to run coroutines in the tests (in the manner of Boost.Cobalt's CO_TEST_CASE):
//
//   CO_TEST_CASE("a POST gets the server's reply", "[vlm][http]") {
//     auto response = co_await client.send(...);   // `co` is this test's io_context and clocks
//     CHECK(response->status == 200);
//   }
//
// The body is a coroutine on a fresh io_context, driven to completion by a RealClock (sockets and timers are
// real); the test case fails if it throws or never completes. co_run() does the same for one task on any clock
// (the VirtualClock for timing logic) and hands back its value.
#include <asio/co_spawn.hpp>
#include <asio/io_context.hpp>
#include <catch2/catch.hpp>
#include <exception>
#include <optional>
#include <utility>

#include "spotter/runtime/clock.hpp"
#include "spotter/runtime/run.hpp"

// g++ 12 reports a false -Wmismatched-new-delete on some Catch assertions inside coroutine bodies (the frame's
// operator delete against its operator new): a compiler bug, not a mismatch. Test code only.
#if defined(__GNUC__) && !defined(__clang__) && __GNUC__ < 13
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
#endif

namespace spotter::test {

/// What a coroutine test body gets: its io_context and a real clock on it.
struct CoContext {
  asio::io_context context;
  RealClock clock{context};
};

/// Runs `work` on `clock` to completion and returns its value; the test fails if it never completes.
template <class Clock, class T>
T co_run(Clock& clock, task<T> work) {
  auto outcome = run_to_completion(clock, std::move(work));
  REQUIRE(outcome.has_value());
  if constexpr (!std::is_void_v<T>) return std::move(*outcome);
}

/// Runs a body `task<void>(CoContext&)` to completion on a fresh context (what CO_TEST_CASE expands to).
template <class Body>
void run_co_test(Body body) {
  CoContext co;
  bool finished = false;
  std::exception_ptr failure;
  auto main = [&]() -> task<void> { co_await body(co); };
  asio::co_spawn(co.context, main, [&](std::exception_ptr e) {
    failure = e;
    finished = true;
  });
  co.context.run();
  if (failure) std::rethrow_exception(failure);  // a failed REQUIRE inside the body lands here
  REQUIRE(finished);
}

}  // namespace spotter::test

#define SPOTTER_CO_TEST_JOIN2(a, b) a##b
#define SPOTTER_CO_TEST_JOIN(a, b) SPOTTER_CO_TEST_JOIN2(a, b)
#define SPOTTER_CO_TEST_CASE_IMPL(body, ...)                     \
  static spotter::task<void> body(spotter::test::CoContext& co); \
  TEST_CASE(__VA_ARGS__) { spotter::test::run_co_test(body); }   \
  static spotter::task<void> body([[maybe_unused]] spotter::test::CoContext& co)
/// A test case whose body is a coroutine (see above).
#define CO_TEST_CASE(...) SPOTTER_CO_TEST_CASE_IMPL(SPOTTER_CO_TEST_JOIN(spotter_co_test_body_, __LINE__), __VA_ARGS__)
