#pragma once
// Retries in the manner of the official OpenAI SDK: 408, 409, 429 and 5xx and connection errors are retried
// (`x-should-retry` overrides), the server's `retry-after-ms` / `retry-after` is honoured when 0 < d <= 120 s,
// otherwise min(0.5 s * 2^n, 8 s) * (1 - 0.25 * jitter); 2 retries by default. Sleeps on the episode's clock.
#include <fmt/format.h>
#include <algorithm>
#include <charconv>
#include <cmath>
#include <random>
#include <string>

#include "spotter/transport/http.hpp"

namespace spotter::transport {

struct RetryOptions {
  int max_retries = 2;
  duration max_server_delay = std::chrono::seconds(120);  // a longer retry-after is ignored
  duration initial_backoff = std::chrono::milliseconds(500);
  duration max_backoff = std::chrono::seconds(8);
};

/// Whether an outcome is worth another attempt.
inline bool should_retry(const result<HttpResponse>& outcome) {
  if (!outcome) return outcome.error().code == errc::unavailable || outcome.error().code == errc::timeout;
  if (const auto forced = outcome->header("x-should-retry")) return *forced == "true";
  const long s = outcome->status;
  return s == 408 || s == 409 || s == 429 || s >= 500;
}

namespace detail {
inline std::optional<double> number(std::string_view text) {
  double v = 0;
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), v);
  if (ec != std::errc{} || end != text.data() + text.size() || !std::isfinite(v)) return std::nullopt;
  return v;
}
}  // namespace detail

/// The delay before retry number `retry` (0-based); `jitter` in [0, 1).
inline duration retry_delay(const HttpResponse* response, int retry, const RetryOptions& o, double jitter) {
  if (response != nullptr) {
    std::optional<double> seconds;
    if (const auto ms = response->header("retry-after-ms"))
      if (const auto v = detail::number(*ms)) seconds = *v / 1000.0;
    if (!seconds)
      if (const auto s = response->header("retry-after")) seconds = detail::number(*s);  // an HTTP date: backoff
    if (seconds && *seconds > 0 && from_seconds(*seconds) <= o.max_server_delay) return from_seconds(*seconds);
  }
  const double backoff_s = std::min(to_seconds(o.initial_backoff) * std::pow(2.0, retry), to_seconds(o.max_backoff));
  return from_seconds(backoff_s * (1.0 - 0.25 * jitter));
}

struct Attempts {
  int count = 0;
  std::vector<duration> delays;  // slept before each retry
};

/// Called after every attempt with its outcome and the delay before the next one (zero: none follows).
struct IgnoreAttempts {
  void operator()(const result<HttpResponse>&, duration) const noexcept {}
};

/// Sends with retries; the last outcome is returned when the retries are spent or not worth it. `deadline` (clock
/// time) bounds the whole call, retries included: each attempt's timeout is cut to what is left, no retry sleeps
/// past it, and an attempt that would start after it fails with `timeout`.
template <class Clock, class OnAttempt = IgnoreAttempts>
task<result<HttpResponse>> send_with_retries(HttpClient& client, const HttpRequest& request, Clock& clock,
                                             const RetryOptions& options, std::mt19937_64& rng,
                                             Attempts* attempts = nullptr, duration deadline = duration::max(),
                                             OnAttempt on_attempt = {}) {
  for (int retry = 0;; ++retry) {
    const duration left = deadline == duration::max() ? duration::max() : deadline - clock.now();
    if (left <= duration::zero())
      co_return fail(errc::timeout, fmt::format("the call's overall deadline passed after {} attempt{}", retry,
                                                retry == 1 ? "" : "s"));
    HttpRequest attempt = request;
    attempt.timeout = std::min(request.timeout, left);
    auto outcome = co_await client.send(std::move(attempt));
    if (attempts != nullptr) ++attempts->count;
    bool again = retry < options.max_retries && should_retry(outcome);
    duration delay{};
    if (again) {
      const double jitter = std::uniform_real_distribution<double>(0.0, 1.0)(rng);
      delay = retry_delay(outcome ? &*outcome : nullptr, retry, options, jitter);
      again = deadline == duration::max() || clock.now() + delay < deadline;  // no retry past the deadline
    }
    on_attempt(outcome, again ? delay : duration::zero());
    if (!again) co_return outcome;
    if (attempts != nullptr) attempts->delays.push_back(delay);
    co_await clock.sleep_for(delay);
  }
}

}  // namespace spotter::transport
