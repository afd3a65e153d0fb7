#pragma once
// The supervisor: beside the policy loop, it takes every completed, unchecked chunk z_{j+1..i} (a check starts
// once min(W, K) are waiting, and takes all that are there: none is discarded), screens the window, and calls the
// judge by the rules (rules/judge_trigger.hpp) while the policy keeps running. An accepted "intervene" parks the
// policy loop at its next chunk boundary and runs the repair (repair_session.hpp); the window after a repair is
// always judged, observation only. Each policy chunk is checked exactly once; chunks the episode ended before
// checking are listed in the result. When the episode ends (or is cancelled) the policy loop cancels the call in
// flight here: a reply that had arrived is still used, no new call starts, and the supervisor returns.
#include <fmt/format.h>

#include <asio/bind_cancellation_slot.hpp>
#include <asio/co_spawn.hpp>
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

/// What a decision or verification call is asked about.
inline JudgeInput judge_input(const EpisodeState& s, Window window, std::vector<Screening> screenings,
                              std::string_view trigger, bool verification) {
  JudgeInput input;
  input.mode = verification ? JudgeMode::verification : JudgeMode::decision;
  input.window = std::move(window);
  input.screenings = std::move(screenings);
  input.trigger = trigger;
  input.episode = s.view();
  if (verification) {
    input.expectation = s.expectation;
    input.before_repair = s.before_repair;
  }
  input.previous_outcome = s.last_outcome;
  input.failed_repair_kind = s.failed_repair_kind;
  return input;
}

/// Starts a decision call on `call.input` in a coroutine of its own. When it returns it wakes whoever waits for
/// it: a plain wait, or the screening lane (a null record: the lane waits for records and calls at once).
inline void spawn_judge(EpisodeState& s, JudgeInFlight& call) {
  call.active = call.running = true;
  call.stop = false;
  call.decision.reset();
  asio::co_spawn(s.parts.clock.context(), decide_in_flight(s, call),
                 asio::bind_cancellation_slot(call.signal.slot(), [&s, &call](std::exception_ptr) {
                   call.running = false;
                   s.judge_returned.try_send(asio::error_code{}, 0);
                   if (s.lane_waiting) s.records.try_send(asio::error_code{}, ChunkPtr{});
                 }));
}

/// Makes a speculative judge call on a first flagged check, beside the next screening (the streak is not consumed:
/// the next check still counts as the second flag).
inline void speculate(EpisodeState& s, const ScreenOutcome& screened) {
  std::vector<Screening> screenings = s.streak_screenings;
  if (screenings.empty() && screened.screening) screenings.push_back(*screened.screening);
  s.speculative.input =
      judge_input(s, s.streak, std::move(screenings),
                  "a first flagged check (speculative: the next check decides whether it is used)", false);
  spawn_judge(s, s.speculative);
}

/// The screening lane, while `call` deliberates: every window of new chunks is screened and checked (j advances, so
/// the lead gate opens); its checks are recorded after the one that called the judge, its flags join the streak
/// (the judge's next call), and chunks too few for a window are left for the next check. False: cancelled.
inline task<bool> screen_beside(EpisodeState& s, JudgeInFlight& call) {
  const auto needed = static_cast<std::size_t>(std::min(s.config.screening_period_chunks, s.config.lead_limit_chunks));
  Window pending{std::move(s.lane_leftover)};
  s.lane_leftover.clear();
  bool cancelled = false;
  while (call.running) {
    if (s.supervision_over) {
      cancelled = true;
      break;
    }
    s.lane_waiting = true;
    auto [aborted, record] = co_await s.records.async_receive(no_throw);
    s.lane_waiting = false;
    if (aborted || s.supervision_over) {
      cancelled = true;
      break;
    }
    if (!record) continue;  // the call returned
    s.history.push_back(record);
    pending.chunks.push_back(std::move(record));
    if (pending.chunks.size() < needed) continue;
    s.drain(pending.chunks);
    const ScreenOutcome screened = co_await screen(s, pending);
    if (screened.cancelled) {
      cancelled = true;
      break;
    }
    // The rules over the lane's own checks: one that would call the judge makes the next check call it (on the
    // streak, which from then on keeps what the lane flags).
    const rules::CheckRecord lane{screened.flag.flagged, screened.flag.empty_grasp, false, false};
    if (rules::judge_trigger(s.lane_checks, lane, s.config.trigger, false).call_judge) s.lane_wants_judge = true;
    s.lane_checks.push_back(lane);
    if (screened.flag.flagged) {  // (as check() keeps the streak)
      s.streak.chunks.insert(s.streak.chunks.end(), pending.chunks.begin(), pending.chunks.end());
      if (screened.screening) s.streak_screenings.push_back(*screened.screening);
    } else if (!s.lane_wants_judge) {
      s.clear_streak();
    }
    // Once the verdict is in, a permit would wake the policy loop before it is told of a repair: held back until
    // the verdict is acted upon.
    s.mark_checked(pending.chunks, "screened while the judge deliberated", !call.running);
    s.note_checked(pending.chunks);
    pending.chunks.clear();
  }
  s.lane_leftover = std::move(pending.chunks);
  co_return !cancelled;
}

/// Waits for `call` to return (with the screening lane beside it when configured); false: cancelled first.
inline task<bool> await_judge(EpisodeState& s, JudgeInFlight& call) {
  if (s.screens_while_judging()) {
    if (!co_await screen_beside(s, call)) co_return false;
  }
  while (call.running) {
    auto [cancelled, unused] = co_await s.judge_returned.async_receive(no_throw);
    (void)unused;
    if (cancelled && call.running) co_return false;
  }
  s.judge_returned.try_receive([](asio::error_code, int) {});
  co_return true;
}

/// Cancels `call` (no further attempt starts) and waits until it has returned; its verdict, if it came, is not
/// used. A speculative call's fate is recorded.
inline task<void> drop_judge(EpisodeState& s, JudgeInFlight& call, std::string why) {
  if (!call.active) co_return;
  const bool in_flight = call.running;
  call.stop_reason = why;
  call.interrupt();
  while (call.running) co_await s.judge_returned.async_receive(no_throw);
  s.judge_returned.try_receive([](asio::error_code, int) {});
  if (&call == &s.speculative)  // (cut by the end before this drop: cancelled too, it gave no verdict)
    s.instant(EventKind::speculation, (in_flight || !call.decision ? "cancelled: " : "not used: ") + why,
              call.input.window.first_index(), call.input.window.last_index());
  call.active = false;
  call.decision.reset();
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
  } else if (!s.lane_wants_judge) {  // (what the lane flagged waits for this check's judge call)
    s.clear_streak();
  }
  rules::Trigger trigger = rules::judge_trigger(s.checks, current, s.config.trigger, s.verification_pending);
  if (s.lane_wants_judge && !trigger.call_judge && !s.verification_pending)
    trigger = {true, false, "flags the screening lane raised while the judge deliberated"};
  s.lane_wants_judge = false;

  std::optional<Decision> decision;
  bool marked = false;  // the window was checked already (as the lane started)
  // A speculative call made at the previous check: this check's verdict if it calls the judge, else cancelled.
  // (Used only for the second flag it bet on: any other trigger concerns what it never saw.)
  static constexpr std::string_view second_flag = "two consecutive flagged checks";
  if (s.speculative.active && (!trigger.call_judge || trigger.reason != second_flag))
    co_await drop_judge(
        s, s.speculative,
        trigger.call_judge ? "the judge is called for another reason" : "the next check did not call the judge");
  const bool speculated = s.speculative.active;
  if (trigger.call_judge) {
    if (s.supervision_over) co_return;  // no new call: unchecked (a speculative one is dropped on the way out)
    current.judge_called = true;
    s.instant(EventKind::judge_trigger,
              std::string(trigger.reason) + (speculated ? "; the speculative call's verdict is used" : ""),
              window.first_index(), window.last_index());
    JudgeInFlight& call = speculated ? s.speculative : s.deliberation;
    if (!speculated) {  // the streak is consumed by this call: moved into the input, not copied
      const bool whole_streak = !trigger.verification && !s.streak.empty();
      std::vector<Screening> screenings;
      if (screened.screening && s.streak_screenings.empty())
        screenings.push_back(std::move(*screened.screening));
      else
        screenings = std::move(s.streak_screenings);
      call.input = judge_input(s, whole_streak ? std::move(s.streak) : window, std::move(screenings), trigger.reason,
                               trigger.verification);
    }
    s.clear_streak();
    const bool lane = s.screens_while_judging();
    if (lane) {  // the window is checked as the call starts (the gate opens), and the lane screens meanwhile
      s.mark_checked(window.chunks, "screened, judged (the lane goes on meanwhile)");
      s.note_checked(window.chunks);
      marked = true;
    }
    if (speculated || lane) {
      if (!speculated) spawn_judge(s, call);
      if (!co_await await_judge(s, call)) co_return;  // (the supervisor drops the call on its way out)
      decision = std::move(call.decision);
    } else {
      decision = co_await decide(s, call.input);
    }
    if (!decision && s.supervision_over) co_return;  // cancelled: unchecked
    call.active = false;
    const Window& judged = call.input.window;
    if (speculated)
      s.instant(EventKind::speculation, "used: the next check flagged too", judged.first_index(), judged.last_index());
    if (decision)
      s.instant(EventKind::verdict, std::string(to_string(decision->verdict)) + ": " + decision->diagnosis,
                judged.first_index(), judged.last_index())
          .steps = s.steps_used - judged.end_step();  // stale: run beyond what the judge saw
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
  s.checks.insert(s.checks.end(), s.lane_checks.begin(), s.lane_checks.end());  // (after the one that called)
  s.lane_checks.clear();
  if (repair) {  // what the lane flagged ran before the repair: the verification judges what follows it
    s.clear_streak();
    s.lane_wants_judge = false;
  }
  if (s.config.schedule.speculative_judge && s.config.trigger == rules::TriggerMode::two_consecutive_flags &&
      current.flagged && !current.judge_called && !s.verification_pending && !s.supervision_over)
    speculate(s, screened);
  if (repair) s.repair_requested = true;  // before permits return: the policy loop must park, not start a chunk
  // The policy loop waiting at the lead limit is at a chunk boundary already: the repair takes over at once.
  const bool at_gate = repair && s.gate_pause.has_value();
  if (!at_gate) s.release_permits();  // those the lane held back (a repair at the gate returns them at its end)
  if (!marked) {
    s.mark_checked(window.chunks,
                   !s.uses_screener()   ? "judged"
                   : trigger.call_judge ? "screened, judged"
                                        : "screened",
                   at_gate);
    s.note_checked(window.chunks);
  }
  s.note_checked(stale);
  if (repair) co_await repair_session(s, std::move(*decision), at_gate);
}

inline task<void> check_windows(EpisodeState& s) {
  const auto needed = static_cast<std::size_t>(std::min(s.config.screening_period_chunks, s.config.lead_limit_chunks));
  Window pending;
  while (!s.supervision_over) {
    while (!s.supervision_over && pending.chunks.size() < needed) {
      auto [cancelled, record] = co_await s.records.async_receive(no_throw);
      if (cancelled || s.supervision_over) co_return;  // what is not checked yet is listed
      if (!record) continue;                           // a judge call's wake-up for the lane, which had stopped waiting
      s.history.push_back(record);
      pending.chunks.push_back(std::move(record));
    }
    if (s.supervision_over) co_return;
    s.drain(pending.chunks);
    co_await check(s, pending);
    pending.chunks.clear();                // the buffer is reused: no allocation per check
    pending.chunks.swap(s.lane_leftover);  // what the lane received last, too few for a window
  }
}

inline task<void> supervisor(EpisodeState& s) {
  // Cancellation is handled at each await (its error code, then the state), not by throwing at the next one.
  co_await asio::this_coro::throw_if_cancelled(false);
  co_await check_windows(s);
  const std::string why = s.cancel_requested() ? "the episode was cancelled" : "the episode ended";
  co_await drop_judge(s, s.speculative, why);
  co_await drop_judge(s, s.deliberation, why);
}

}  // namespace spotter::runtime
