#pragma once
// What a remote policy client reports about each call: for the episode's trace and the run's summary.
#include <functional>
#include <optional>
#include <string>

#include "spotter/core/time.hpp"

namespace spotter::policy {

/// One attempt at one inference (a retry is a second attempt of the same call).
struct PolicyAttempt {
  std::string url;                      // redacted
  long status = 0;                      // HTTP status; 0 for a WebSocket exchange or a transport error
  std::string error;                    // empty: the attempt gave actions that were executed
  duration round_trip{};                // request sent -> reply decoded, on the client's clock
  std::optional<duration> server_time;  // the server's own inference time, when it reports one
  bool retried = false;                 // another attempt follows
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

}  // namespace spotter::policy
