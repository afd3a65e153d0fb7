#pragma once
// The trace: every span and decision of an episode, with virtual (clock) and real timestamps.
// All figures of an episode (async time, sync-equivalent time, hidden supervision, stale steps, the lead)
// are derived from it by summarize() (trace_summary.hpp).
#include <array>
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/core/names.hpp"
#include "spotter/core/time.hpp"
#include "spotter/core/usage.hpp"

namespace spotter {

enum class EventKind {
  // spans (start < end possible)
  inference,       // policy loop: policy.infer
  execution,       // policy loop: env.execute of one chunk
  lead_pause,      // policy loop: blocked at the lead limit i - j = K
  repair_pause,    // policy loop: parked at a chunk boundary while a repair runs
  screening,       // supervisor: one screener call
  judge_call,      // supervisor: one decision or verification call (one attempt)
  review_call,     // supervisor: one segment review call (one attempt)
  repair_segment,  // supervisor: one plan segment executed by the repair executor
  hold,            // the environment's hold() after a cancellation (an instant when it has none: detail says so)
  seam_wait,       // policy loop: overlapped inference — the robot stands at the end of a frozen prefix until the
                   // next chunk's reply arrives
  // instants
  window_checked,     // chunks [chunk_first, chunk_last] are checked: j = chunk_last
  flag,               // a check was flagged (detail says why)
  judge_trigger,      // the judge is called (detail says why)
  verdict,            // the judge's verdict (detail), with stale steps
  expectation,        // a verification's outcome (detail: held / failed / cannot_tell)
  screener_failure,   // failed call or invalid score: counted as a flag
  judge_failure,      // a judge call failed after its retries: treated as no intervention
  plan_rejected,      // a plan was refused (detail says why); no motion
  chunk_discarded,    // overlapped inference: a reply too late for its frozen prefix (or all frozen) is not executed
  repair_suppressed,  // an intervene verdict in a verification window (observe only)
  repair_abandoned,   // the episode ended before the repair could start
  speculation,        // a speculative judge call's fate (detail: used by the next check, or cancelled and why)
  policy_failure,     // ends the episode
  env_failure,        // ends the episode
  http_attempt,       // one HTTP attempt to a model server (status, error, retry delay in detail; its tokens)
  cancellation,       // the awaiting coroutine cancelled the episode (detail: terminal or partial, and what it did)
  episode_end,        // the last event. detail: the end reason; start: when the episode ended, end: when
                      // run_episode() returned (the supervisor's calls in flight cancelled and awaited)
};

template <>
struct enum_names<EventKind> {
  static constexpr std::array<std::string_view, 27> names{"inference",        "execution",         "lead_pause",
                                                          "repair_pause",     "screening",         "judge_call",
                                                          "review_call",      "repair_segment",    "hold",
                                                          "seam_wait",        "window_checked",    "flag",
                                                          "judge_trigger",    "verdict",           "expectation",
                                                          "screener_failure", "judge_failure",     "plan_rejected",
                                                          "chunk_discarded",  "repair_suppressed", "repair_abandoned",
                                                          "speculation",      "policy_failure",    "env_failure",
                                                          "http_attempt",     "cancellation",      "episode_end"};
};
static_assert(names_every_enumerator(EventKind::episode_end));

struct TraceEvent {
  EventKind kind = EventKind::episode_end;
  duration start{};  // clock time (virtual or real) since the episode's clock epoch
  duration end{};
  duration wall_start{};  // real steady time since the trace was created
  duration wall_end{};
  int chunk_first = 0;  // chunk range the event concerns (0 = none)
  int chunk_last = 0;
  std::int64_t steps = 0;    // execution: steps run; verdict: stale steps; repair_segment: control steps;
                             // overlapped inference: the frozen actions its chunk skipped (d)
  int lead = -1;             // inference: i - j when chunk i started
  bool in_repair = false;    // happened while the policy was parked for a repair
  int attempt = 0;           // judge_call / review_call: 1-based attempt
  int risk = -1;             // screening: the screener's score (-1: none, e.g. the call failed)
  int http_status = 0;       // http_attempt: the status (0: a transport error)
  bool failed = false;       // http_attempt: the attempt failed (status, transport, or an unreadable reply);
                             // inference: the call gave no chunk (its deadline, a refused reply)
  bool open = false;         // a span not ended yet
  bool cancelled = false;    // a span cut short by a cancellation or by the episode's end (detail says so too)
  double server_s = -1;      // inference: the policy server's own time for it (-1: not reported)
  bool overlapped = false;   // inference: asked for while the previous chunk executed (OverlapOptions)
  bool speculative = false;  // judge_call: made on a first flag, beside the next screening (speculative_judge)
  Usage usage;
  std::string detail;

  duration length() const noexcept { return end - start; }
};

class Trace {
 public:
  using event_id = std::size_t;

  Trace() : wall_epoch_(std::chrono::steady_clock::now()) {}

  /// The clock's own time is steady real time since `clock_epoch` (a RealClock): wall timestamps are then derived
  /// from the clock time they are recorded with, instead of reading the clock a second time. Reset by
  /// use_own_wall_clock().
  void use_clock_as_wall(std::chrono::steady_clock::time_point clock_epoch) {
    wall_from_clock_ = true;
    wall_offset_ = std::chrono::duration_cast<duration>(clock_epoch - wall_epoch_);
  }
  void use_own_wall_clock() noexcept { wall_from_clock_ = false; }

  /// Opens a span at clock time `now`; close it with end().
  event_id begin(EventKind kind, duration now, int chunk_first = 0, int chunk_last = 0) {
    if (on_record_) on_record_(*this);           // the events before this one are filled in by now
    TraceEvent& event = events_.emplace_back();  // built in place: no temporary to move
    event.kind = kind;
    event.start = event.end = now;
    event.wall_start = event.wall_end = wall_at(now);
    event.chunk_first = chunk_first;
    event.chunk_last = chunk_last;
    event.open = true;
    return events_.size() - 1;
  }
  TraceEvent& end(event_id id, duration now) {
    TraceEvent& event = events_[id];
    event.open = false;
    event.end = now;
    event.wall_end = wall_at(now);
    return event;
  }
  /// Records an instant event and returns it for the caller to fill in.
  TraceEvent& instant(EventKind kind, duration now, std::string detail = {}, int chunk_first = 0, int chunk_last = 0) {
    TraceEvent& event = events_[begin(kind, now, chunk_first, chunk_last)];
    event.open = false;
    event.detail = std::move(detail);
    return event;
  }
  TraceEvent& operator[](event_id id) { return events_[id]; }

  /// In the order recorded. A reference to an event is valid until the next one is recorded.
  const std::vector<TraceEvent>& events() const noexcept { return events_; }
  /// Room for `events` events, so that recording does not reallocate in the middle of an episode.
  void reserve(std::size_t events) { events_.reserve(events); }
  /// Called before each event is recorded, when the earlier ones are complete (e.g. to stream them to a file as
  /// the episode runs). The callback must not record events.
  void on_record(std::function<void(const Trace&)> callback) { on_record_ = std::move(callback); }
  std::size_t count(EventKind kind) const noexcept {
    std::size_t n = 0;
    for (const auto& event : events_) n += event.kind == kind ? 1 : 0;
    return n;
  }

 private:
  duration wall_at(duration clock_now) const {
    if (wall_from_clock_) return clock_now + wall_offset_;
    return std::chrono::duration_cast<duration>(std::chrono::steady_clock::now() - wall_epoch_);
  }
  std::chrono::steady_clock::time_point wall_epoch_;
  bool wall_from_clock_ = false;
  duration wall_offset_{};
  std::vector<TraceEvent> events_;
  std::function<void(const Trace&)> on_record_;
};

}  // namespace spotter
