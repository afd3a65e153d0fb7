#pragma once
// The supervisor: beside the policy loop, it takes every completed, unchecked chunk z_{j+1..i} (a check starts
// once min(W, K) are waiting, and takes all that are there: none is discarded), screens the window, and calls the
// judge by the rules (rules/judge_trigger.hpp) while the policy keeps running. An accepted "intervene" parks the
// policy loop at its next chunk boundary and runs the repair (repair_session.hpp); the window after a repair is
// always judged, observation only. Each policy chunk is checked exactly once; chunks the episode ended before
// checking are listed in the result. When the episode ends (or is cancelled) the policy loop cancels the call in
// flight here: a reply that had arrived is still used, no new call starts, and the supervisor returns.
#include <fmt/format.h>

#include <asio/this_coro.hpp>
#include <asio/use_awaitable.hpp>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "judge_calls.hpp"
#include "repair_session.hpp"
#include "screening.hpp"
#include "spotter/rules/judge_trigger.hpp"
#include "spotter/rules/repair_rules.hpp"

namespace spotter::runtime {

/// Why an intervene verdict cannot be acted upon, or empty if it can.
inline std::string refuse_repair(const EpisodeState& s, const Decision& decision) {
  if (!rules::may_intervene(s.interventions, s.config.repair))
    return fmt::format("intervention budget spent ({} of {})", s.interventions, s.config.repair.max_interventions);
  if (decision.expectation.empty()) return "an intervention must state an expectation for the next window";
  if (auto ok = rules::check_segment(decision.plan, 0, 0, s.config.repair); !ok) return ok.error().message;
  if (!s.failed_repair_kind.empty())  // (the kind is computed only when a failed one must be compared)
    if (auto ok = rules::check_repair_kind(repair_kind(decision.plan), s.failed_repair_kind); !ok)
      return ok.error().message;
  return {};
}

/// The verification's answer: whether the previous repair's expectation held.
inline void record_verification(EpisodeState& s, const std::optional<Decision>& decision, const Window& window) {
  s.verification_pending = false;
  s.before_repair = {};
  ExpectationOutcome outcome = ExpectationOutcome::cannot_tell;
  std::string detail;
  if (!decision) {
    detail = "cannot_tell: the verification call failed";
  } else if (!decision->expectation_check) {
    detail = "cannot_tell: the judge did not say whether the expectation held";
  } else {
    outcome = *decision->expectation_check;
    detail = std::string(to_string(outcome));
  }
  s.instant(EventKind::expectation, detail + " (expected: " + s.expectation + ")", window.first_index(),
            window.last_index());
  s.last_outcome = outcome;
  s.failed_repair_kind = outcome == ExpectationOutcome::failed ? s.last_repair_kind : RepairKind{};
}

/// One check of a window: screen, flag, maybe judge, maybe repair. A verification window is screened together
/// with the chunks taken in at the takeover (they ran before the repair and were not screened yet).
inline task<void> check(EpisodeState& s, const Window& window) {
  // A verification window's screening takes in the chunks of the takeover: its check is theirs too.
  const std::vector<ChunkPtr> stale = s.verification_pending ? s.before_repair.chunks : std::vector<ChunkPtr>{};
  ScreenOutcome screened;
  if (s.uses_screener()) {
    if (s.verification_pending && !s.before_repair.empty()) {
      Window with_stale = s.before_repair;
      with_stale.chunks.insert(with_stale.chunks.end(), window.chunks.begin(), window.chunks.end());
      screened = co_await screen(s, with_stale);
    } else {
      screened = co_await screen(s, window);
    }
    if (screened.cancelled) co_return;  // the episode is over: these chunks stay unchecked
  }

  rules::CheckRecord current{screened.flag.flagged, screened.flag.empty_grasp, false, false};
  if (screened.flag.flagged) {
    s.streak.chunks.insert(s.streak.chunks.end(), window.chunks.begin(), window.chunks.end());
    if (screened.screening) s.streak_screenings.push_back(*screened.screening);
  } else {
    s.streak = {};
    s.streak_screenings.clear();
  }
  const rules::Trigger trigger = rules::judge_trigger(s.checks, current, s.config.trigger, s.verification_pending);

  std::optional<Decision> decision;
  if (trigger.call_judge) {
    if (s.supervision_over) co_return;  // no new call: unchecked
    current.judge_called = true;
    s.instant(EventKind::judge_trigger, std::string(trigger.reason), window.first_index(), window.last_index());
    JudgeInput input;
    input.mode = trigger.verification ? JudgeMode::verification : JudgeMode::decision;
    // The streak is consumed by this call: moved into the input, not copied.
    if (trigger.verification || s.streak.empty())
      input.window = window;
    else
      input.window = std::move(s.streak);
    if (screened.screening && s.streak_screenings.empty())
      input.screenings.push_back(std::move(*screened.screening));
    else
      input.screenings = std::move(s.streak_screenings);
    input.trigger = trigger.reason;
    input.episode = s.view();
    if (trigger.verification) {
      input.expectation = s.expectation;
      input.before_repair = s.before_repair;
    }
    input.previous_outcome = s.last_outcome;
    input.failed_repair_kind = s.failed_repair_kind;
    s.streak = {};  // (moved-from: emptied for the next streak)
    s.streak_screenings.clear();
    decision = co_await decide(s, input);
    if (!decision && s.supervision_over) co_return;  // cancelled: unchecked
    if (decision)
      s.instant(EventKind::verdict, std::string(to_string(decision->verdict)) + ": " + decision->diagnosis,
                input.window.first_index(), input.window.last_index())
          .steps = s.steps_used - input.window.end_step();  // stale: run beyond what the judge saw
    if (trigger.verification) record_verification(s, decision, window);
  }

  bool repair = decision && decision->verdict == Verdict::intervene;
  if (repair && trigger.verification) {
    s.instant(EventKind::repair_suppressed, "verification window: the judge may only observe", window.first_index(),
              window.last_index());
    repair = false;
  }
  if (repair)
    if (std::string why = refuse_repair(s, *decision); !why.empty()) {
      s.instant(EventKind::plan_rejected, why, window.first_index(), window.last_index());
      repair = false;
    }
  if (repair && s.supervision_over) {  // the verdict came, the episode did not wait for it
    s.instant(EventKind::repair_abandoned, "the episode ended before the repair could start", window.first_index(),
              window.last_index());
    repair = false;
  }
  current.intervened = repair;
  s.checks.push_back(current);
  if (repair) s.repair_requested = true;  // before permits return: the policy loop must park, not start a chunk
  // The policy loop waiting at the lead limit is at a chunk boundary already: the repair takes over at once.
  const bool at_gate = repair && s.gate_pause.has_value();
  s.mark_checked(window.chunks,
                 !s.uses_screener()   ? "judged"
                 : trigger.call_judge ? "screened, judged"
                                      : "screened",
                 at_gate);
  s.note_checked(window.chunks);
  s.note_checked(stale);
  if (repair) co_await repair_session(s, std::move(*decision), at_gate);
}

inline task<void> supervisor(EpisodeState& s) {
  // Cancellation is handled at each await (its error code, then the state), not by throwing at the next one.
  co_await asio::this_coro::throw_if_cancelled(false);
  const auto needed = static_cast<std::size_t>(std::min(s.config.screening_period_chunks, s.config.lead_limit_chunks));
  Window pending;
  while (!s.supervision_over) {
    while (!s.supervision_over && pending.chunks.size() < needed) {
      auto [cancelled, record] = co_await s.records.async_receive(no_throw);
      if (cancelled || s.supervision_over) co_return;  // what is not checked yet is listed
      s.history.push_back(record);
      pending.chunks.push_back(std::move(record));
    }
    if (s.supervision_over) co_return;
    s.drain(pending.chunks);
    co_await check(s, pending);
    pending.chunks.clear();  // the buffer is reused: no allocation per check
  }
}

}  // namespace spotter::runtime
