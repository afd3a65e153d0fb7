#pragma once
// The one explicit state of an episode, shared by the scheduler's coroutines (policy_loop.hpp, supervisor.hpp,
// judge_calls.hpp, repair_session.hpp), which all run on one io_context thread: the adapters, the two channels
// that carry the lead limit and the chunk records, the episode's progress, what the supervisor knows, and the
// cancellation (docs/cancellation.md): each of the two coroutines has its own cancellation signal, which the
// runtime emits itself, and every await in them either honours it or is followed by a check of the state.
#include <fmt/format.h>

#include <asio/cancellation_signal.hpp>
#include <asio/cancellation_type.hpp>
#include <asio/experimental/as_tuple.hpp>
#include <asio/experimental/channel.hpp>
#include <asio/use_awaitable.hpp>
#include <exception>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "record_pool.hpp"
#include "seams.hpp"
#include "spotter/core/trace.hpp"
#include "spotter/rules/judge_trigger.hpp"
#include "spotter/runtime/adapters.hpp"
#include "spotter/runtime/episode_config.hpp"
#include "spotter/runtime/episode_result.hpp"

namespace spotter::runtime {

/// An adapter's exception as an error value (call inside a catch block).
inline unexpected caught(const char* what) {
  try {
    throw;
  } catch (const std::exception& e) {
    return fail(errc::adapter_threw, std::string(what) + " threw: " + e.what());
  } catch (...) {
    return fail(errc::adapter_threw, std::string(what) + " threw a non-standard exception");
  }
}

/// The token of the scheduler's own channel awaits: a cancelled wait is an error code, not an exception.
inline constexpr auto no_throw = asio::experimental::as_tuple(asio::use_awaitable);

/// One of the episode's two coroutines (the policy loop, the supervisor), as the cancellation sees it.
struct EpisodePart {
  asio::cancellation_signal signal;  // bound to the coroutine's own cancellation slot when it is spawned
  bool running = false;
  bool interruptible = true;  // false while the policy loop stops: its hold() is never cancelled
  int env_calls = 0;          // environment calls in flight: a partial cancellation lets them finish

  /// Cancels the await in flight (terminal): it completes with operation_aborted, or, if it does not honour the
  /// slot, the coroutine finds the episode stopping when it returns.
  void interrupt() {
    if (running && interruptible) signal.emit(asio::cancellation_type::terminal);
  }
};

/// Overlapped inference (OverlapOptions): the next chunk's call, in flight beside the current chunk's execution, in
/// a coroutine of its own (its own cancellation signal). The policy loop awaits it before it returns.
struct NextChunk {
  asio::cancellation_signal signal;
  bool active = false;   // a call was started and its reply not taken yet
  bool running = false;  // its coroutine has not returned
  std::optional<result<ActionChunk>> reply;
  Observation observation;   // what it was asked from (the call refers to it)
  ActionPrefix prefix;       // the actions executed while it runs, as the policy was told them
  bool conditioned = false;  // the policy conditions on the prefix (no seam rule then)
  Trace::event_id span = 0;  // its inference span
  duration arrived{};        // when its reply came
  int frozen_executed = 0;   // d: the prefix's steps the robot actually executed
  duration prefix_started{}, prefix_ended{};

  void interrupt() {
    if (running) signal.emit(asio::cancellation_type::terminal);
  }
};

/// A judge decision call in a coroutine of its own: a speculative one (SupervisionSchedule::speculative_judge),
/// made on a first flag beside the next screening, or one the screening lane checks chunks beside
/// (screen_while_judging). The supervisor uses its verdict or cancels it, and awaits it either way.
struct JudgeInFlight {
  asio::cancellation_signal signal;
  bool active = false;   // made, and its verdict not taken yet
  bool running = false;  // its coroutine has not returned
  bool stop = false;     // cancelled: no further attempt starts
  std::string stop_reason;
  JudgeInput input;
  std::optional<Decision> decision;  // its verdict (nullopt: failed, or cancelled)

  void interrupt() {
    stop = true;
    if (running) signal.emit(asio::cancellation_type::terminal);
  }
};

class EpisodeState {
 public:
  using Permits = asio::experimental::channel<void(asio::error_code, int)>;
  using Records = asio::experimental::channel<void(asio::error_code, ChunkPtr)>;
  using Signal = asio::experimental::channel<void(asio::error_code, int)>;

  EpisodeState(Adapters adapters, const EpisodeConfig& episode_config, Trace& episode_trace)
      : parts(adapters),
        config(episode_config),
        trace(episode_trace),
        permits(adapters.clock.context(), static_cast<std::size_t>(episode_config.lead_limit_chunks)),
        records(adapters.clock.context(), static_cast<std::size_t>(episode_config.lead_limit_chunks) + 2),
        parked(adapters.clock.context(), 1),
        resume(adapters.clock.context(), 1),
        next_ready(adapters.clock.context(), 1),
        judge_returned(adapters.clock.context(), 1),
        env_released(adapters.clock.context(), 1) {
    // About five events a chunk without repairs, a dozen with; reserving keeps recording free of reallocation.
    trace.reserve(
        trace.events().size() +
        static_cast<std::size_t>(8 * (episode_config.step_budget / std::max(1, episode_config.chunk_steps) + 8)));
    // A judge call in flight holds a view of the history: it must not reallocate (a chunk has at least one step).
    history.reserve(static_cast<std::size_t>(std::max<std::int64_t>(episode_config.step_budget, 0) + 64));
    if (auto epoch = adapters.clock.steady_epoch()) trace.use_clock_as_wall(*epoch);  // one clock read a stamp
  }
  ~EpisodeState() { trace.use_own_wall_clock(); }
  EpisodeState(const EpisodeState&) = delete;
  EpisodeState& operator=(const EpisodeState&) = delete;

  Adapters parts;
  const EpisodeConfig& config;
  Trace& trace;

  // The lead limit: the policy loop sends a permit before each policy chunk (capacity K); the supervisor takes
  // one back for every policy chunk it has checked.
  Permits permits;
  // The supervisor stops on its cancellation signal, never on a message: a stream ended by one could not be
  // told apart from a channel blocked by a cancelled receive (Asio 1.22).
  Records records;  // capacity K + 2: completed records never wait for room
  Signal parked;    // policy loop -> supervisor: parked at a chunk boundary
  Signal resume;    // supervisor -> policy loop: the repair is over

  // Overlapped inference.
  NextChunk next;
  Signal next_ready;  // the next chunk's call returned
  int discards_in_a_row = 0;
  SeamMeter seams;

  // Judge calls in coroutines of their own, and the screening lane beside them.
  JudgeInFlight speculative, deliberation;
  Signal judge_returned;                        // one of them returned
  bool lane_waiting = false;                    // the lane waits for records: a returning call wakes it (a null record)
  std::vector<ChunkPtr> lane_leftover;          // received by the lane, too few for a window: the next check's
  std::vector<rules::CheckRecord> lane_checks;  // the lane's checks, recorded after the one that called the judge
  bool lane_wants_judge = false;                // one of them would have called the judge: the next check calls it

  // The episode's progress.
  int next_chunk_index = 1;
  int checked_through = 0;  // j: the latest checked chunk
  std::int64_t steps_used = 0;
  bool repair_requested = false;  // the policy loop parks at its next chunk boundary
  bool in_repair = false;
  int interventions = 0;
  duration chunk_ended{};  // when the last chunk's execution ended (the lead pause that follows starts then)
  std::optional<Trace::event_id> gate_pause;  // open while the policy loop waits at the lead limit
  int held_permits = 0;  // permits of checked chunks held back while a repair that took over at the gate runs
  std::optional<EndReason> end_reason;
  std::string end_detail;

  // What the supervisor knows.
  std::vector<ChunkPtr> history;  // every record so far, in order
  std::vector<rules::CheckRecord> checks;
  Window streak;  // the chunks of consecutive flagged checks not yet judged
  std::vector<Screening> streak_screenings;
  bool verification_pending = false;
  std::string expectation;
  std::optional<ExpectationOutcome> last_outcome;
  RepairKind last_repair_kind;
  RepairKind failed_repair_kind;
  std::span<const Eigen::Isometry3d> takeover_pose;  // the boundary pose of the last record (records are immutable)
  RecordPool records_pool;                           // where the policy loop's records live
  Window before_repair;            // completed between the verdict and the takeover: screened with the verification
  std::vector<int> unchecked;      // policy chunks never screened (without a screener: never judged); the episode ended
  std::vector<int> policy_chunks;  // every completed policy chunk, in order
  std::vector<bool> checked_chunks;  // by chunk index: its check completed

  // Cancellation and the end.
  EpisodePart policy_part, supervisor_part;
  std::optional<asio::cancellation_type> cancellation;  // the strongest one requested (terminal or partial)
  bool supervision_over = false;     // no supervisor call starts from now on (the episode ended or was cancelled)
  bool hold_done = false;            // hold() was called (or the trace says there is none): exactly once
  bool hold_waiting = false;         // the hold waits for the environment calls in flight
  Signal env_released;               // -> the hold: the last environment call in flight returned
  std::optional<duration> ended_at;  // when the policy loop stopped (episode_end's time)
  bool finished = false;             // episode_end is recorded: nothing may follow it

  bool uses_screener() const noexcept { return config.trigger != rules::TriggerMode::every_window; }
  /// A screening lane goes on while the judge deliberates (SupervisionSchedule::screen_while_judging).
  bool screens_while_judging() const noexcept { return config.schedule.screen_while_judging && uses_screener(); }
  /// The streak of flagged checks is over (judged, or broken by a clean check).
  void clear_streak() {
    streak = {};
    streak_screenings.clear();
  }
  duration now() const { return parts.clock.now(); }

  Trace::event_id begin(EventKind kind, int first = 0, int last = 0) { return begin_at(now(), kind, first, last); }
  TraceEvent& end(Trace::event_id id) { return trace.end(id, now()); }
  /// The same at a time read just before: where one span ends as the next begins (no clock read between them).
  Trace::event_id begin_at(duration at, EventKind kind, int first = 0, int last = 0) {
    const auto id = trace.begin(kind, at, first, last);
    trace[id].in_repair = in_repair;
    return id;
  }
  TraceEvent& end_at(duration at, Trace::event_id id) { return trace.end(id, at); }
  TraceEvent& instant(EventKind kind, std::string detail, int first = 0, int last = 0) {
    TraceEvent& e = trace.instant(kind, now(), std::move(detail), first, last);
    e.in_repair = in_repair;
    return e;
  }

  std::int64_t remaining_steps() const { return std::max<std::int64_t>(config.step_budget - steps_used, 0); }

  /// Latches why the episode ends: checked at every chunk boundary and after every repair step.
  bool should_end() {
    if (end_reason) return true;
    if (parts.is_done()) {
      end_reason = EndReason::terminated;
      end_detail = "the termination predicate holds";
    } else if (steps_used >= config.step_budget) {
      end_reason = EndReason::budget_spent;
      end_detail = fmt::format("step budget T = {} spent", config.step_budget);
    }
    return end_reason.has_value();
  }
  void end_with(EndReason reason, std::string detail) {
    if (end_reason) return;
    end_reason = reason;
    end_detail = std::move(detail);
  }

  bool cancel_requested() const noexcept { return cancellation.has_value(); }
  bool terminal_cancel() const noexcept { return cancellation == asio::cancellation_type::terminal; }

  /// The awaiting coroutine was cancelled (called from its cancellation slot). Terminal: every await in flight is
  /// cancelled. Partial: the environment's calls in flight finish (a chunk, a repair's motion up to its next
  /// control step), everything else is cancelled, and the episode stops at that boundary. Either way the episode
  /// ends `cancelled` (unless it had ended already), no new call starts, and the environment is told to hold.
  /// A type with neither (total alone) is refused: an episode that has started cannot be undone.
  void cancel(asio::cancellation_type type) {
    using asio::cancellation_type;
    if (finished) return;
    const bool terminal = (type & cancellation_type::terminal) != cancellation_type::none;
    if (!terminal && (type & cancellation_type::partial) == cancellation_type::none) return;
    const bool first = !cancellation;
    const bool escalates = terminal && cancellation == cancellation_type::partial;
    if (first || escalates) cancellation = terminal ? cancellation_type::terminal : cancellation_type::partial;
    std::string detail = terminal ? "terminal" : "partial";
    if (!first)
      detail += escalates ? ", after a partial one: the environment's calls in flight are cancelled too"
                          : ", again: the episode is stopping already";
    else if (end_reason)
      detail += fmt::format(" after the episode ended ({}): the environment is told to hold", to_string(*end_reason));
    else
      detail += terminal ? ": every call in flight is cancelled, then the environment is told to hold"
                         : ": the environment's calls in flight finish, the rest is cancelled, then it holds";
    instant(EventKind::cancellation, std::move(detail));
    end_with(EndReason::cancelled,
             std::string(terminal ? "terminal" : "partial") + " cancellation of the coroutine awaiting run_episode()");
    supervision_over = true;
    for (EpisodePart* part : {&policy_part, &supervisor_part})
      if (terminal_cancel() || part->env_calls == 0) part->interrupt();
    next.interrupt();  // an inference is not an environment call: cancelled by a partial cancellation too
    for (JudgeInFlight* call : {&speculative, &deliberation})
      if (call->running) call->signal.emit(asio::cancellation_type::terminal);
  }

  /// The policy loop stopped (any end): the supervisor's calls in flight are cancelled; it returns once they have.
  void stop_supervision() {
    supervision_over = true;
    for (JudgeInFlight* call : {&speculative, &deliberation}) call->interrupt();
    if (terminal_cancel() || supervisor_part.env_calls == 0) supervisor_part.interrupt();  // (partial: see cancel())
  }

  /// Why a supervisor call was cut short (a span's detail).
  std::string stop_note() const {
    return cancel_requested() ? "cancelled: the episode was cancelled" : "cancelled: the episode ended";
  }
  /// Marks a span cut short by the end or a cancellation.
  void mark_cancelled(TraceEvent& e, std::string_view what = {}) const {
    e.cancelled = true;
    e.detail = stop_note();
    if (!what.empty()) e.detail += fmt::format(" ({})", what);
  }

  /// A completed policy chunk (the result lists those whose check never completed).
  void note_policy_chunk(const ChunkRecord& record) {
    if (record.source == ChunkSource::policy) policy_chunks.push_back(record.index);
  }
  /// These chunks' check completed: screened (or, without a screener, judged) and decided upon.
  void note_checked(std::span<const ChunkPtr> chunks) {
    for (const auto& chunk : chunks) {
      const auto i = static_cast<std::size_t>(std::max(chunk->index, 0));
      if (checked_chunks.size() <= i) checked_chunks.resize(i + 1, false);
      checked_chunks[i] = true;
    }
  }
  /// The result's unchecked chunks: completed policy chunks whose check never completed, in order (none when the
  /// policy ran alone: nothing was to check them).
  void list_unchecked() {
    unchecked.clear();
    if (!parts.supervised()) return;
    for (int index : policy_chunks) {
      const auto i = static_cast<std::size_t>(index);
      if (i >= checked_chunks.size() || !checked_chunks[i]) unchecked.push_back(index);
    }
  }

  EpisodeView view() const {
    EpisodeView v;
    v.task_id = config.task_id;
    v.instruction = config.instruction;
    v.chunk_steps = config.chunk_steps;
    v.steps_used = steps_used;
    v.step_budget = config.step_budget;
    v.interventions_used = interventions;
    v.interventions_budget = config.repair.max_interventions;
    v.history = history;
    return v;
  }

  /// The chunk recorded just before `chunk` (nullptr for the first).
  const ChunkRecord* previous_of(const ChunkPtr& chunk) const {
    for (std::size_t i = history.size(); i-- > 1;)
      if (history[i] == chunk) return history[i - 1].get();
    return nullptr;
  }

  /// Takes the records already buffered, without waiting.
  void drain(std::vector<ChunkPtr>& into) {
    while (records.try_receive([&](asio::error_code, ChunkPtr record) {
      if (!record) return;  // a judge call's wake-up for the lane (it had stopped waiting)
      history.push_back(record);
      into.push_back(std::move(record));
    })) {
    }
  }

  /// j advances to the last of `chunks`; one permit comes back per policy chunk among them — or is held back
  /// (returned by release_permits()) while a repair runs with the policy loop waiting at the gate.
  void mark_checked(std::span<const ChunkPtr> chunks, std::string detail, bool hold_permits = false) {
    if (chunks.empty()) return;
    checked_through = std::max(checked_through, chunks.back()->index);
    instant(EventKind::window_checked, std::move(detail), chunks.front()->index, chunks.back()->index);
    for (const auto& chunk : chunks)
      if (chunk->source == ChunkSource::policy) {
        if (hold_permits)
          ++held_permits;
        else
          return_permit();
      }
  }
  void release_permits() {
    for (; held_permits > 0; --held_permits) return_permit();
  }
  /// A permit back. The policy loop waiting at the gate has passed it from this moment (its send is granted, though
  /// it resumes later): the lead pause ends now, and a repair decided before it resumes goes through park().
  void return_permit() {
    if (permits.try_receive([](asio::error_code, int) {}) && gate_pause) {
      end(*gate_pause);
      gate_pause.reset();
    }
  }
};

/// An environment call in flight on one of the episode's coroutines (an RAII mark): a partial cancellation lets it
/// finish, and the hold waits for it (an adapter never sees hold() beside another of its calls).
class EnvCall {
 public:
  EnvCall(EpisodeState& s, EpisodePart& part) : s_(s), part_(part) { ++part_.env_calls; }
  ~EnvCall() {
    if (--part_.env_calls == 0 && s_.hold_waiting) s_.env_released.try_send(asio::error_code{}, 0);
  }
  EnvCall(const EnvCall&) = delete;
  EnvCall& operator=(const EnvCall&) = delete;

 private:
  EpisodeState& s_;
  EpisodePart& part_;
};

/// Makes an adapter's call (`call()` returns its task) and awaits it; an exception it throws, when called or while
/// it runs, comes back as errc::adapter_threw naming `what`. The one place the scheduler catches an adapter. What
/// the call refers to must outlive the await: bind temporaries to locals first.
template <class Call>
auto as_value(const char* what, Call call) -> decltype(call()) {
  try {
    co_return co_await call();
  } catch (...) {
    co_return caught(what);
  }
}

/// The same for a call that moves or reads the environment: counted while it runs (a hold waits for it).
template <class Call>
auto env_call(EpisodeState& s, EpisodePart& part, const char* what, Call call) -> decltype(call()) {
  EnvCall counted(s, part);
  co_return co_await as_value(what, std::move(call));
}

}  // namespace spotter::runtime
