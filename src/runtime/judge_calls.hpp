#pragma once
// Calls to the judge with retries: each attempt is a span in the trace; a failed attempt is retried after a
// backoff on the episode's clock (0.5 s, 1 s, ... up to 8 s); when every attempt failed, the failure is recorded
// (judge_failure) and the caller treats it as no intervention — never as "ok" in disguise. No attempt starts once
// supervision is over (the episode ended or was cancelled): an attempt in flight is cancelled (its span marked
// so; a reply that had arrived is used), the backoff is cut, and nullopt comes back without a judge_failure.
#include <fmt/format.h>

#include <asio/system_error.hpp>
#include <optional>
#include <string>

#include "episode_state.hpp"

namespace spotter::runtime {

namespace detail {
/// `own`: the call in a coroutine of its own these attempts make (its own stop: cancelled, none is retried).
template <class Reply, class Input, class Call>
task<std::optional<Reply>> with_retries(EpisodeState& s, EventKind kind, const Input& input, int first, int last,
                                        const char* what, Call call, const JudgeInFlight* own = nullptr) {
  std::string last_error;
  const auto stopped = [&] { return s.supervision_over || (own != nullptr && own->stop); };
  for (int attempt = 1; attempt <= s.config.judge_retry.max_attempts; ++attempt) {
    if (stopped()) co_return std::nullopt;
    const auto id = s.begin(kind, first, last);
    s.trace[id].attempt = attempt;
    s.trace[id].speculative = own == &s.speculative;
    auto ask = [&] { return call(input); };
    auto reply = co_await as_value(what, ask);
    TraceEvent& e = s.end(id);
    if (reply) {
      e.usage = reply->usage;
      co_return std::move(*reply);
    }
    if (stopped()) {
      s.mark_cancelled(e);
      if (!s.supervision_over) e.detail = "cancelled: " + own->stop_reason;
      co_return std::nullopt;
    }
    last_error = reply.error().describe();
    e.detail = "failed: " + last_error;
    if (attempt < s.config.judge_retry.max_attempts) {
      try {
        co_await s.parts.clock.sleep_for(s.config.judge_retry.backoff(attempt));
      } catch (const asio::system_error&) {  // the backoff was cancelled: the episode is over (or the speculation)
      }
      if (stopped()) co_return std::nullopt;
    }
  }
  s.instant(EventKind::judge_failure,
            fmt::format("{} failed {} times; treated as no intervention: {}", to_string(kind),
                        s.config.judge_retry.max_attempts, last_error),
            first, last);
  co_return std::nullopt;
}
}  // namespace detail

/// A decision or verification call. nullopt: every attempt failed (recorded), or supervision is over.
inline task<std::optional<Decision>> decide(EpisodeState& s, const JudgeInput& input) {
  AnyJudge& judge = *s.parts.judge;
  return detail::with_retries<Decision>(s, EventKind::judge_call, input, input.window.first_index(),
                                        input.window.last_index(), "judge decide()",
                                        [&judge](const JudgeInput& in) { return judge.decide(in); });
}

/// A decision call on `call.input`, in a coroutine of its own (supervisor.hpp: spawn_judge()).
inline task<void> decide_in_flight(EpisodeState& s, JudgeInFlight& call) {
  AnyJudge& judge = *s.parts.judge;
  call.decision = co_await detail::with_retries<Decision>(
      s, EventKind::judge_call, call.input, call.input.window.first_index(), call.input.window.last_index(),
      "judge decide()", [&judge](const JudgeInput& in) { return judge.decide(in); }, &call);
}

/// A review of the segment just executed. nullopt: every attempt failed (recorded), or supervision is over; the
/// repair hands back.
inline task<std::optional<Review>> review(EpisodeState& s, const ReviewInput& input) {
  AnyJudge& judge = *s.parts.judge;
  return detail::with_retries<Review>(s, EventKind::review_call, input, 0, 0, "judge review()",
                                      [&judge](const ReviewInput& in) { return judge.review(in); });
}

}  // namespace spotter::runtime
