#pragma once
// run_episode(): the policy leads, the supervisor runs beside it.
//
// Two coroutines share one io_context thread:
//   - the executor: observe -> infer -> execute, chunk after chunk; it pauses ONLY at the lead limit or
//     when parked for a confirmed error;
//   - the supervisor: takes every completed, unchecked chunk, screens, calls the judge by the rules in
//     rules/, and runs repairs while the executor is parked.
// The lead limit i - j <= K is backpressure: the executor sends one permit into a channel of capacity K
// before it starts a chunk, and the supervisor takes one back for every policy chunk it has checked.
// Records travel on a second channel; the end of the episode is an explicit end-of-stream message (Asio
// 1.22's close() drops buffered messages).
#include <algorithm>
#include <asio/experimental/awaitable_operators.hpp>
#include <asio/experimental/channel.hpp>
#include <asio/use_awaitable.hpp>
#include <exception>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include "spotter/concepts.hpp"
#include "spotter/core/trace.hpp"
#include "spotter/core/trace_summary.hpp"
#include "spotter/rules/judge_trigger.hpp"
#include "spotter/rules/repair_rules.hpp"
#include "spotter/rules/screening_rules.hpp"
#include "spotter/runtime/episode_config.hpp"
#include "spotter/runtime/episode_result.hpp"

namespace spotter {

/// The adapters of one episode, by reference. The termination predicate is passed separately.
template <class E, class P, class S, class J, class R, class C>
struct EpisodeParts {
  E& env;
  P& policy;
  S& screener;
  J& judge;
  R& repairer;
  C& clock;
};
template <class E, class P, class S, class J, class R, class C>
EpisodeParts(E&, P&, S&, J&, R&, C&) -> EpisodeParts<E, P, S, J, R, C>;

namespace detail {

/// Awaits an adapter's operation; an exception it throws becomes an error value here.
template <class T>
task<result<T>> guarded(task<result<T>> operation, const char* what) {
  try {
    co_return co_await std::move(operation);
  } catch (const std::exception& e) {
    co_return fail(errc::adapter_threw, std::string(what) + " threw: " + e.what());
  } catch (...) {
    co_return fail(errc::adapter_threw, std::string(what) + " threw a non-standard exception");
  }
}

inline const char* verdict_name(Verdict v) {
  return v == Verdict::ok ? "ok" : v == Verdict::intervene ? "intervene" : "giveup";
}
inline const char* outcome_name(ExpectationOutcome o) {
  return o == ExpectationOutcome::held ? "held" : o == ExpectationOutcome::failed ? "failed" : "cannot_tell";
}

template <class E, class P, class S, class J, class R, class C, class Done>
class EpisodeRunner final : public RepairContext {
  using Permits = asio::experimental::channel<void(asio::error_code, int)>;
  using Records = asio::experimental::channel<void(asio::error_code, ChunkPtr)>;  // nullptr: end of stream
  using Signal = asio::experimental::channel<void(asio::error_code, int)>;

 public:
  EpisodeRunner(EpisodeParts<E, P, S, J, R, C> parts, Done& done, const EpisodeConfig& config, Trace& trace)
      : parts_(parts),
        done_(done),
        config_(config),
        trace_(trace),
        permits_(parts.clock.context(), static_cast<std::size_t>(config.lead_limit_chunks)),
        records_(parts.clock.context(), static_cast<std::size_t>(config.lead_limit_chunks) + 2),
        parked_(parts.clock.context(), 1),
        resume_(parts.clock.context(), 1) {}

  task<void> run() {
    using namespace asio::experimental::awaitable_operators;
    if (config_.supervise)
      co_await (run_policy() && supervise());
    else
      co_await run_policy();
  }

  EpisodeResult outcome() const {
    EpisodeResult r;
    r.end_reason = end_reason_.value_or(EndReason::budget_spent);
    r.end_detail = end_detail_;
    r.steps_used = steps_used_;
    r.interventions = interventions_;
    r.summary = summarize(trace_);
    return r;
  }

  // RepairContext
  std::int64_t remaining_steps() const override { return std::max<std::int64_t>(config_.step_budget - steps_used_, 0); }
  void count_steps(std::int64_t steps) override { steps_used_ += std::max<std::int64_t>(steps, 0); }
  bool episode_should_end() override { return should_end(); }
  std::span<const Eigen::Isometry3d> takeover_pose() const override { return takeover_pose_; }
  int intervention_index() const override { return interventions_; }
  std::span<const ChunkPtr> history() const override { return history_; }
  task<result<ChunkPtr>> act_chunk() override {
    if (should_end()) co_return fail(errc::budget_exhausted, "the episode has ended; no act chunk was run");
    auto chunk = co_await run_one_chunk(0);
    if (!chunk) co_return fail(chunk.error_value().code, chunk.error_value().message);
    history_.push_back(*chunk);
    co_return *chunk;
  }

 private:
  duration now() const { return parts_.clock.now(); }

  TraceEvent& span_end(Trace::event_id id) { return trace_.end(id, now()); }
  Trace::event_id span_begin(EventKind kind, int first = 0, int last = 0) {
    const auto id = trace_.begin(kind, now(), first, last);
    trace_[id].in_repair = in_repair_;
    return id;
  }
  TraceEvent& instant(EventKind kind, std::string detail, int first = 0, int last = 0) {
    TraceEvent& e = trace_.instant(kind, now(), std::move(detail), first, last);
    e.in_repair = in_repair_;
    return e;
  }

  /// Latches why the episode ends: checked at every chunk boundary and after every repair step.
  bool should_end() {
    if (end_reason_) return true;
    if (done_()) {
      end_reason_ = EndReason::terminated;
      end_detail_ = "the termination predicate holds";
    } else if (steps_used_ >= config_.step_budget) {
      end_reason_ = EndReason::budget_spent;
      end_detail_ = fmt::format("step budget T = {} spent", config_.step_budget);
    }
    return end_reason_.has_value();
  }
  void end_with(EndReason reason, std::string detail) {
    if (end_reason_) return;
    end_reason_ = reason;
    end_detail_ = std::move(detail);
  }

  // ---- executor ------------------------------------------------------------------------------------

  /// observe -> infer -> execute one chunk; numbers the record. Used by the executor and by act steps.
  task<result<ChunkPtr>> run_one_chunk(int lead) {
    const int index = next_chunk_index_++;
    auto observation = co_await guarded(parts_.env.observe(), "environment observe()");
    if (!observation) {
      end_with(EndReason::env_failure, "observe() failed: " + observation.error_value().describe());
      instant(EventKind::env_failure, end_detail_, index, index);
      co_return fail(observation.error_value().code, observation.error_value().message);
    }
    const auto inference = span_begin(EventKind::inference, index, index);
    trace_[inference].lead = lead;
    auto chunk = co_await guarded(parts_.policy.infer(*observation, config_.instruction), "policy infer()");
    span_end(inference);
    if (chunk && (chunk->execute_steps < 1 || chunk->execute_steps > chunk->horizon()))
      chunk = fail(errc::invalid_reply, fmt::format("the policy returned execute_steps = {} for a horizon of {}",
                                                    chunk->execute_steps, chunk->horizon()));
    if (!chunk) {
      end_with(EndReason::policy_failure, "infer() failed: " + chunk.error_value().describe());
      instant(EventKind::policy_failure, end_detail_, index, index);
      co_return fail(chunk.error_value().code, chunk.error_value().message);
    }
    ActionChunk to_run = std::move(*chunk);
    to_run.execute_steps = to_run.steps_within(remaining_steps());
    const auto execution = span_begin(EventKind::execution, index, index);
    auto record = co_await guarded(parts_.env.execute(to_run), "environment execute()");
    if (record && (record->steps() < 0 || record->steps() > to_run.execute_steps))
      record = fail(errc::invalid_reply, fmt::format("execute() reported {} steps for a chunk of {}", record->steps(),
                                                     to_run.execute_steps));
    if (!record) {
      span_end(execution);
      end_with(EndReason::env_failure, "execute() failed: " + record.error_value().describe());
      instant(EventKind::env_failure, end_detail_, index, index);
      co_return fail(record.error_value().code, record.error_value().message);
    }
    const std::int64_t steps = record->steps();
    record->index = index;
    record->first_step = steps_used_;
    record->end_step = steps_used_ + steps;
    record->source = in_repair_ ? ChunkSource::repair_act : ChunkSource::policy;
    steps_used_ += steps;
    span_end(execution).steps = steps;
    co_return std::make_shared<const ChunkRecord>(std::move(*record));
  }

  task<void> park() {
    const auto pause = span_begin(EventKind::repair_pause);
    parked_.try_send(asio::error_code{}, 1);
    co_await resume_.async_receive(asio::use_awaitable);
    span_end(pause);
  }

  task<void> run_policy() {
    for (;;) {
      if (should_end()) break;
      if (repair_requested_) co_await park();
      if (should_end()) break;
      if (config_.supervise && !permits_.try_send(asio::error_code{}, 0)) {
        // At the lead limit: i - j would exceed K. Wait for the supervisor to take a permit back.
        const auto pause = span_begin(EventKind::lead_pause, next_chunk_index_, next_chunk_index_);
        co_await permits_.async_send(asio::error_code{}, 0, asio::use_awaitable);
        span_end(pause);
        if (repair_requested_) co_await park();
        if (should_end()) break;
      }
      auto chunk = co_await run_one_chunk(next_chunk_index_ - checked_through_);
      if (!chunk) break;
      // The channel holds K + 2 records and at most K chunks are unchecked, so try_send always has room; it
      // hands the record to a waiting supervisor without suspending the executor.
      if (config_.supervise && !records_.try_send(asio::error_code{}, *chunk))
        co_await records_.async_send(asio::error_code{}, *chunk, asio::use_awaitable);
    }
    instant(EventKind::episode_end, std::string(to_string(*end_reason_)) + ": " + end_detail_).steps = steps_used_;
    if (config_.supervise) {
      co_await records_.async_send(asio::error_code{}, ChunkPtr{}, asio::use_awaitable);
      parked_.try_send(asio::error_code{}, 0);  // a repair still waiting for a boundary will not get one
    }
  }

  // ---- supervisor ----------------------------------------------------------------------------------

  EpisodeView view() const {
    EpisodeView v;
    v.task_id = config_.task_id;
    v.instruction = config_.instruction;
    v.chunk_steps = config_.chunk_steps;
    v.steps_used = steps_used_;
    v.step_budget = config_.step_budget;
    v.interventions_used = interventions_;
    v.interventions_budget = config_.repair.max_interventions;
    v.history = history_;
    return v;
  }

  /// Takes records already buffered without waiting. Returns false once the end of stream is seen.
  bool drain_buffered(std::vector<ChunkPtr>& into) {
    bool open = true;
    while (open && records_.try_receive([&](asio::error_code, ChunkPtr record) {
      if (!record) {
        open = false;
        return;
      }
      history_.push_back(record);
      into.push_back(std::move(record));
    })) {
    }
    return open;
  }

  /// j advances to the window's last chunk; one permit comes back per policy chunk of the window.
  void mark_checked(const std::vector<ChunkPtr>& chunks, std::string detail) {
    if (chunks.empty()) return;
    checked_through_ = std::max(checked_through_, chunks.back()->index);
    instant(EventKind::window_checked, std::move(detail), chunks.front()->index, chunks.back()->index);
    for (const auto& chunk : chunks)
      if (chunk->source == ChunkSource::policy) permits_.try_receive([](asio::error_code, int) {});
  }

  task<void> supervise() {
    const auto needed = static_cast<std::size_t>(std::min(config_.screening_period_chunks, config_.lead_limit_chunks));
    std::vector<ChunkPtr> pending;
    for (;;) {
      while (pending.size() < needed) {
        ChunkPtr record = co_await records_.async_receive(asio::use_awaitable);
        if (!record) co_return;  // the episode ended; what was not checked stays unchecked
        history_.push_back(record);
        pending.push_back(std::move(record));
      }
      if (!drain_buffered(pending)) co_return;
      Window window{std::exchange(pending, {})};
      co_await check(std::move(window));
    }
  }

  struct ScreenOutcome {
    rules::Flag flag;
    std::optional<Screening> screening;
  };

  task<ScreenOutcome> screen(const Window& window) {
    const auto id = span_begin(EventKind::screening, window.first_index(), window.last_index());
    auto screening = co_await guarded(parts_.screener.screen(window, view()), "screener screen()");
    TraceEvent& e = span_end(id);
    ScreenOutcome out;
    out.flag = rules::flag_check(screening, window.chunks, config_.screening, config_.task_id);
    if (screening) {
      e.usage = screening->usage;
      e.detail = fmt::format("risk {}: {}", screening->risk, screening->reason);
      out.screening = *screening;
    } else {
      e.detail = "failed: " + screening.error_value().describe();
    }
    if (out.flag.screening_failed)
      instant(EventKind::screener_failure, out.flag.reason, window.first_index(), window.last_index());
    if (out.flag.flagged) instant(EventKind::flag, out.flag.reason, window.first_index(), window.last_index());
    co_return out;
  }

  /// One judge call with retries and backoff on the clock. nullopt: it failed every attempt (recorded).
  template <class Reply, class Input, class Call>
  task<std::optional<Reply>> with_retry(EventKind kind, const Input& input, int first, int last, Call call) {
    std::string last_error;
    for (int attempt = 1; attempt <= config_.judge_retry.max_attempts; ++attempt) {
      const auto id = span_begin(kind, first, last);
      trace_[id].attempt = attempt;
      auto reply = co_await guarded(call(input), kind == EventKind::judge_call ? "judge decide()" : "judge review()");
      TraceEvent& e = span_end(id);
      if (reply) {
        e.usage = reply->usage;
        co_return std::move(*reply);
      }
      last_error = reply.error_value().describe();
      e.detail = "failed: " + last_error;
      if (attempt < config_.judge_retry.max_attempts)
        co_await parts_.clock.sleep_for(config_.judge_retry.backoff(attempt));
    }
    instant(EventKind::judge_failure,
            fmt::format("{} failed {} times; treated as no intervention: {}", to_string(kind),
                        config_.judge_retry.max_attempts, last_error),
            first, last);
    co_return std::nullopt;
  }

  /// Why an intervene verdict cannot be acted upon, or empty if it can.
  std::string refuse_repair(const Decision& decision) const {
    if (!rules::may_intervene(interventions_, config_.repair))
      return fmt::format("intervention budget spent ({} of {})", interventions_, config_.repair.max_interventions);
    if (decision.expectation.empty()) return "an intervention must state an expectation for the next window";
    if (auto ok = rules::check_segment(decision.plan, 0, 0, config_.repair); !ok) return ok.error_value().message;
    if (auto ok = rules::check_repair_kind(repair_kind({decision.plan}), failed_repair_kind_); !ok)
      return ok.error_value().message;
    return {};
  }

  task<void> check(Window window) {
    ScreenOutcome screened;
    const bool use_screener = config_.trigger != rules::TriggerMode::every_window;
    if (use_screener) screened = co_await screen(window);

    rules::CheckRecord current{screened.flag.flagged, screened.flag.empty_grasp, false, false};
    if (screened.flag.flagged) {
      streak_.chunks.insert(streak_.chunks.end(), window.chunks.begin(), window.chunks.end());
      if (screened.screening) streak_screenings_.push_back(*screened.screening);
    } else {
      streak_ = {};
      streak_screenings_.clear();
    }
    const rules::Trigger trigger = rules::judge_trigger(checks_, current, config_.trigger, verification_pending_);

    std::optional<Decision> decision;
    if (trigger.call_judge) {
      current.judge_called = true;
      instant(EventKind::judge_trigger, trigger.reason, window.first_index(), window.last_index());
      JudgeInput input;
      input.mode = trigger.verification ? JudgeMode::verification : JudgeMode::decision;
      input.window = (trigger.verification || streak_.empty()) ? window : streak_;
      if (screened.screening && streak_screenings_.empty())
        input.screenings.push_back(*screened.screening);
      else
        input.screenings = streak_screenings_;
      input.trigger = trigger.reason;
      input.episode = view();
      if (trigger.verification) input.expectation = expectation_;
      input.previous_outcome = last_outcome_;
      input.failed_repair_kind = failed_repair_kind_;
      streak_ = {};
      streak_screenings_.clear();
      decision = co_await with_retry<Decision>(EventKind::judge_call, input, input.window.first_index(),
                                               input.window.last_index(),
                                               [this](const JudgeInput& in) { return parts_.judge.decide(in); });
      if (decision) {
        instant(EventKind::verdict, std::string(verdict_name(decision->verdict)) + ": " + decision->diagnosis,
                input.window.first_index(), input.window.last_index())
            .steps = steps_used_ - input.window.end_step();
      }
      if (trigger.verification) record_verification(decision, window);
    }

    bool repair = decision && decision->verdict == Verdict::intervene;
    if (repair && trigger.verification) {
      instant(EventKind::repair_suppressed, "verification window: the judge may only observe", window.first_index(),
              window.last_index());
      repair = false;
    }
    if (repair) {
      if (std::string why = refuse_repair(*decision); !why.empty()) {
        instant(EventKind::plan_rejected, why, window.first_index(), window.last_index());
        repair = false;
      }
    }
    current.intervened = repair;
    checks_.push_back(current);
    if (repair) repair_requested_ = true;  // before permits return: the executor must park, not start a chunk
    mark_checked(window.chunks, trigger.call_judge ? "screened and judged" : "screened");
    if (repair) co_await run_repair(std::move(*decision));
  }

  void record_verification(const std::optional<Decision>& decision, const Window& window) {
    verification_pending_ = false;
    ExpectationOutcome outcome = ExpectationOutcome::cannot_tell;
    std::string detail;
    if (!decision) {
      detail = "cannot_tell: the verification call failed";
    } else if (!decision->expectation_check) {
      detail = "cannot_tell: the judge did not say whether the expectation held";
    } else {
      outcome = *decision->expectation_check;
      detail = outcome_name(outcome);
    }
    instant(EventKind::expectation, detail + " (expected: " + expectation_ + ")", window.first_index(),
            window.last_index());
    last_outcome_ = outcome;
    if (outcome == ExpectationOutcome::failed)
      failed_repair_kind_ = last_repair_kind_;
    else
      failed_repair_kind_.clear();
  }

  task<void> run_repair(Decision decision) {
    const int state = co_await parked_.async_receive(asio::use_awaitable);
    if (state == 0) {
      repair_requested_ = false;
      instant(EventKind::repair_abandoned, "the episode ended before the policy reached a chunk boundary");
      co_return;
    }
    in_repair_ = true;
    ++interventions_;
    // Chunks that completed between the verdict and the boundary ran before the repair; it supersedes them.
    std::vector<ChunkPtr> superseded;
    drain_buffered(superseded);
    mark_checked(superseded, "completed before the repair; superseded by it");
    takeover_pose_ = history_.empty() ? std::vector<Eigen::Isometry3d>{} : history_.back()->end_pose;

    std::vector<Segment> executed;
    Segment segment = std::move(decision.plan);
    int primitives_used = 0;
    for (int index = 0;; ++index) {
      if (auto ok = rules::check_segment(segment, index, primitives_used, config_.repair); !ok) {
        instant(EventKind::plan_rejected, ok.error_value().message);
        break;
      }
      const auto id = span_begin(EventKind::repair_segment);
      auto report = co_await guarded(parts_.repairer.execute(segment, *this), "repair executor execute()");
      TraceEvent& e = span_end(id);
      // The budget counts the primitives that ran; steps after a stop never moved the arm.
      primitives_used += report ? std::min(report->primitives_executed, static_cast<int>(segment.steps.size()))
                                : static_cast<int>(segment.steps.size());
      executed.push_back(std::move(segment));
      if (!report) {
        e.detail = "failed: " + report.error_value().describe();
        break;
      }
      e.steps = report->control_steps;
      e.detail = std::string(to_string(report->stop));
      if (!report->stop_detail.empty()) e.detail += ": " + report->stop_detail;
      if (should_end()) break;
      // Act chunks are screened like any other chunk, before anything else is decided.
      std::optional<Screening> act_screening;
      if (!report->act_chunks.empty()) {
        Window acted{report->act_chunks};
        if (config_.trigger != rules::TriggerMode::every_window) {
          ScreenOutcome screened = co_await screen(acted);
          act_screening = std::move(screened.screening);
        }
        mark_checked(acted.chunks, "act chunks of the repair");
      }
      if (report->stop == StopReason::hand_back) break;
      if (index + 1 >= config_.repair.max_segments) break;  // segment budget spent: hand back
      auto checkpoint = co_await guarded(parts_.env.observe(), "environment observe()");
      if (!checkpoint) {
        end_with(EndReason::env_failure, "observe() failed: " + checkpoint.error_value().describe());
        instant(EventKind::env_failure, end_detail_);
        break;
      }
      ReviewInput input;
      input.segment_index = index;
      input.report = &*report;
      input.checkpoint = std::move(*checkpoint);
      input.act_screening = act_screening;
      input.diagnosis = decision.diagnosis;
      input.segments_left = config_.repair.max_segments - index - 1;
      input.primitives_left = config_.repair.max_primitives - primitives_used;
      input.episode = view();
      auto review = co_await with_retry<Review>(EventKind::review_call, input, 0, 0,
                                                [this](const ReviewInput& in) { return parts_.judge.review(in); });
      if (!review || review->verdict != ReviewVerdict::continue_repair) break;
      segment = std::move(review->next);
    }
    last_repair_kind_ = repair_kind(executed);
    expectation_ = std::move(decision.expectation);
    verification_pending_ = true;
    in_repair_ = false;
    repair_requested_ = false;
    resume_.try_send(asio::error_code{}, 1);
  }

  EpisodeParts<E, P, S, J, R, C> parts_;
  Done& done_;
  const EpisodeConfig& config_;
  Trace& trace_;
  Permits permits_;
  Records records_;
  Signal parked_;  // executor -> supervisor: 1 parked at a boundary, 0 the episode ended
  Signal resume_;  // supervisor -> executor: the repair is over

  // Shared by both coroutines (one thread): the episode's progress.
  int next_chunk_index_ = 1;
  int checked_through_ = 0;  // j
  std::int64_t steps_used_ = 0;
  bool repair_requested_ = false;
  bool in_repair_ = false;
  int interventions_ = 0;
  std::optional<EndReason> end_reason_;
  std::string end_detail_;

  // Supervisor state.
  std::vector<ChunkPtr> history_;
  std::vector<rules::CheckRecord> checks_;
  Window streak_;  // chunks of the consecutive flagged checks not yet judged
  std::vector<Screening> streak_screenings_;
  bool verification_pending_ = false;
  std::string expectation_;
  std::optional<ExpectationOutcome> last_outcome_;
  std::vector<std::string> last_repair_kind_;
  std::vector<std::string> failed_repair_kind_;
  std::vector<Eigen::Isometry3d> takeover_pose_;
};

}  // namespace detail

/// Runs one episode: the policy leads, supervision (screener, judge, repairs) runs beside it.
/// `is_done` is the caller's termination predicate (a simulator's success oracle, a human's button); it is
/// checked at every chunk boundary and after every repair step, and never reaches the supervisor.
/// Every span and decision is appended to `trace`; the result's figures are derived from it.
template <class E, class P, class S, class J, class R, class C, class Done>
task<EpisodeResult> run_episode(EpisodeParts<E, P, S, J, R, C> parts, Done is_done, const EpisodeConfig& config,
                                Trace& trace) {
  static_assert(diagnose::environment<E>() && diagnose::policy<P>() && diagnose::screener<S>() &&
                diagnose::judge<J>() && diagnose::repair_executor<R>() && diagnose::clock<C>());
  static_assert(std::predicate<Done&>, "spotter: is_done must be callable as bool() (the termination predicate)");
  if (auto valid = validate(config); !valid) {
    EpisodeResult rejected;
    rejected.end_reason = EndReason::invalid_config;
    rejected.end_detail = valid.error_value().message;
    co_return rejected;
  }
  detail::EpisodeRunner<E, P, S, J, R, C, Done> runner(parts, is_done, config, trace);
  co_await runner.run();
  co_return runner.outcome();
}

}  // namespace spotter
