#pragma once
// One screening of a window of chunks, and its flag f = [r >= τ] ∨ E ∨ F (rules/screening_rules.hpp): the
// screener's call is a span in the trace with its risk and reason; a failed call or an invalid score is a flag
// (fail closed) and a screener_failure event; a flag is a flag event. No call starts once supervision is over
// (the episode ended or was cancelled); a call in flight then is cancelled (a span marked so) unless its reply
// had arrived, which is used.
#include <optional>
#include <string>

#include "episode_state.hpp"
#include "spotter/rules/screening_rules.hpp"

namespace spotter::runtime {

struct ScreenOutcome {
  rules::Flag flag;
  std::optional<Screening> screening;  // when the call succeeded
  bool cancelled = false;              // no reply: the episode ended or was cancelled (nothing else is set)
};

inline task<ScreenOutcome> screen(EpisodeState& s, const Window& window) {
  ScreenOutcome out;
  if (s.supervision_over) {
    out.cancelled = true;
    co_return out;
  }
  const auto id = s.begin(EventKind::screening, window.first_index(), window.last_index());
  const EpisodeView view = s.view();  // outlives the screening (the call keeps a reference)
  auto screen_window = [&] { return s.parts.screener->screen(window, view); };
  auto screening = co_await as_value("screener screen()", screen_window);
  TraceEvent& e = s.end(id);
  if (!screening && s.supervision_over) {
    s.mark_cancelled(e);
    out.cancelled = true;
    co_return out;
  }
  const ChunkRecord* before = window.empty() ? nullptr : s.previous_of(window.chunks.front());
  out.flag = rules::flag_check(screening, window.chunks, before, s.config.screening, s.config.task_id);
  if (screening) {
    e.usage = screening->usage;
    e.risk = screening->risk;
    e.detail = screening->reason;
    out.screening = std::move(*screening);
  } else {
    e.detail = "failed: " + screening.error().describe();
  }
  if (out.flag.screening_failed)
    s.instant(EventKind::screener_failure, out.flag.reason, window.first_index(), window.last_index());
  if (out.flag.flagged) s.instant(EventKind::flag, out.flag.reason, window.first_index(), window.last_index());
  co_return out;
}

}  // namespace spotter::runtime
