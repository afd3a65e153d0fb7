#pragma once
// A pool of replicas of one model server (the paper runs one vLLM replica per GPU). Routing is session-affine:
// every call of one session (an episode's judge conversation) goes to the same home replica, so its prefix
// cache hits; a replica that fails is marked down for a cool-down and the session fails over to the next one,
// and comes home when the cool-down is over.
#include <fmt/format.h>

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/codec/fnv1a.hpp"
#include "spotter/core/error.hpp"
#include "spotter/core/time.hpp"
#include "spotter/transport/url.hpp"

namespace spotter::vlm {

struct ReplicaStats {
  std::string base_url;  // redacted (fit to print)
  std::int64_t requests = 0;
  std::int64_t failures = 0;       // failed attempts: server faults and client errors
  std::int64_t client_errors = 0;  // of which the request's fault (a 4xx other than 408 and 429): not a down replica
  std::int64_t failovers_to = 0;   // attempts it took over from a failed replica
  bool healthy = true;
};

class ReplicaPool {
 public:
  /// From a comma-separated list of base URLs (the same format everywhere: config files, environment).
  static result<ReplicaPool> parse(std::string_view list, duration cooldown = std::chrono::seconds(30)) {
    std::vector<std::string> urls;
    while (!list.empty()) {
      const auto comma = list.find(',');
      auto url = transport::check_base_url(list.substr(0, comma));
      if (!url) return fail(errc::invalid_input, "replica " + url.error().message);
      urls.push_back(std::move(*url));
      list = comma == std::string_view::npos ? std::string_view() : list.substr(comma + 1);
    }
    if (urls.empty()) return fail(errc::invalid_input, "the replica list is empty");
    return ReplicaPool(std::move(urls), cooldown);
  }

  ReplicaPool(std::vector<std::string> base_urls, duration cooldown) : cooldown_(cooldown) {
    for (auto& url : base_urls)
      replicas_.push_back(Replica{url, ReplicaStats{transport::redact_url(url)}, duration::min()});
  }

  /// The replicas to try for a session, in order: its home replica, then the others in ring order; replicas
  /// that are down (failed within the cool-down) go last.
  std::vector<std::size_t> route(std::string_view session, duration now) {  // non-const: round-robin for ""
    const std::size_t n = replicas_.size();
    const std::size_t home = session.empty() ? next_++ % n : static_cast<std::size_t>(fnv1a(session) % n);
    std::vector<std::size_t> up, down;
    for (std::size_t k = 0; k < n; ++k) {
      const std::size_t i = (home + k) % n;
      (replicas_[i].healthy(now) ? up : down).push_back(i);
    }
    up.insert(up.end(), down.begin(), down.end());
    return up;
  }
  /// The URL requests go to (credentials and all: never print it).
  const std::string& base_url(std::size_t i) const { return replicas_.at(i).url; }
  /// The URL fit to print.
  const std::string& display_url(std::size_t i) const { return replicas_.at(i).stats.base_url; }
  /// One attempt's outcome: every failed attempt counts; a server fault marks the replica down for the cool-down,
  /// a client error (the request's fault, e.g. a prompt over the model's limit) does not: every replica would
  /// refuse it alike, and the session's prefix cache stays where it is.
  void report(std::size_t i, bool ok, duration now, bool took_over, bool client_error = false) {
    Replica& r = replicas_.at(i);
    ++r.stats.requests;
    if (took_over) ++r.stats.failovers_to;
    if (!ok) ++r.stats.failures;
    if (!ok && client_error) {
      ++r.stats.client_errors;
      return;
    }
    r.down_until = ok ? duration::min() : now + cooldown_;
  }
  /// Whether an HTTP status is the request's fault rather than the server's.
  static bool client_error(long status) noexcept {
    return status >= 400 && status < 500 && status != 408 && status != 429;
  }
  /// Counters, and whether each replica is healthy at `now` (not failed within the cool-down).
  std::vector<ReplicaStats> stats(duration now) const {
    std::vector<ReplicaStats> out;
    for (const auto& r : replicas_) {
      out.push_back(r.stats);
      out.back().healthy = r.healthy(now);
    }
    return out;
  }
  std::size_t size() const noexcept { return replicas_.size(); }

 private:
  struct Replica {
    std::string url;
    ReplicaStats stats;
    duration down_until;
    bool healthy(duration now) const { return now >= down_until; }
  };
  std::vector<Replica> replicas_;
  duration cooldown_;
  std::size_t next_ = 0;
};

}  // namespace spotter::vlm
