#pragma once
// What a remote policy client reports about each call: for the episode's trace and the run's summary.
#include <fmt/format.h>

#include <functional>
#include <optional>
#include <string>

#include "spotter/codec/utf8.hpp"
#include "spotter/core/time.hpp"
#include "spotter/core/trace.hpp"

namespace spotter::policy {

/// One attempt at one inference (a retry is a second attempt of the same call).
struct PolicyAttempt {
  std::string url;                      // redacted
  long status = 0;                      // HTTP status; 0 for a WebSocket exchange or a transport error
  std::string error;                    // empty: the attempt gave actions that were executed
  duration round_trip{};                // request sent -> reply decoded, on the client's clock
  std::optional<duration> server_time;  // the server's own inference time, when it reports one (may exceed
                                        // round_trip when the server's report is wrong: see server_time_exceeds())
  bool retried = false;                 // another attempt follows
  bool reconnected = false;             // a WebSocket client opened a new connection for this attempt

  bool server_time_exceeds() const noexcept { return server_time && *server_time > round_trip; }
};
using PolicyAttemptObserver = std::function<void(const PolicyAttempt&)>;

/// A client's counts so far.
struct PolicyCounters {
  int calls = 0;
  int attempts = 0;
  int failures = 0;    // calls that gave no chunk
  int refused = 0;     // replies that arrived but were refused: late, another request's, bad shape, not finite
  int reconnects = 0;  // WebSocket connections opened after the first
};

/// Every attempt into an episode's trace as an `http_attempt` event: status, error, round trip, the server's time.
template <class Clock>
PolicyAttemptObserver policy_attempts_into(Trace& trace, Clock& clock) {
  return [&trace, &clock](const PolicyAttempt& a) {
    std::string detail = fmt::format("policy {}: {}, round trip {:.1f} ms", a.url,
                                     a.status != 0 ? fmt::format("HTTP {}", a.status) : std::string("exchange"),
                                     to_seconds(a.round_trip) * 1e3);
    if (a.server_time && a.server_time_exceeds())
      detail +=
          fmt::format(", the server reports {:.1f} ms, more than the round trip", to_seconds(*a.server_time) * 1e3);
    else if (a.server_time)
      detail += fmt::format(", server {:.1f} ms", to_seconds(*a.server_time) * 1e3);
    if (a.reconnected) detail += ", on a new connection";
    if (!a.error.empty()) detail += " (" + printable_excerpt(a.error, 300) + ")";
    if (a.retried) detail += "; retried";
    TraceEvent& e = trace.instant(EventKind::http_attempt, clock.now(), std::move(detail));
    e.http_status = static_cast<int>(a.status);
    e.failed = !a.error.empty();
  };
}

}  // namespace spotter::policy
