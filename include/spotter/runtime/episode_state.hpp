#pragma once
// The one explicit state of an episode, shared by the scheduler's coroutines (policy_loop.hpp, supervisor.hpp,
// judge_calls.hpp, repair_session.hpp), which all run on one io_context thread: the adapters, the two channels
// that carry the lead limit and the chunk records, the episode's progress, and what the supervisor knows.
#include <fmt/format.h>

#include <asio/experimental/channel.hpp>
#include <exception>
#include <optional>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include "spotter/core/trace.hpp"
#include "spotter/rules/judge_trigger.hpp"
#include "spotter/runtime/adapters.hpp"
#include "spotter/runtime/episode_config.hpp"
#include "spotter/runtime/episode_result.hpp"
#include "spotter/runtime/record_pool.hpp"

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

class EpisodeState {
 public:
  using Permits = asio::experimental::channel<void(asio::error_code, int)>;
  using Records = asio::experimental::channel<void(asio::error_code, ChunkPtr)>;  // nullptr: end of stream
  using Signal = asio::experimental::channel<void(asio::error_code, int)>;

  EpisodeState(Adapters adapters, const EpisodeConfig& episode_config, Trace& episode_trace)
      : parts(adapters),
        config(episode_config),
        trace(episode_trace),
        permits(adapters.clock.context(), static_cast<std::size_t>(episode_config.lead_limit_chunks)),
        records(adapters.clock.context(), static_cast<std::size_t>(episode_config.lead_limit_chunks) + 2),
        parked(adapters.clock.context(), 1),
        resume(adapters.clock.context(), 1) {
    // About five events a chunk without repairs, a dozen with; reserving keeps recording free of reallocation.
    trace.reserve(
        trace.events().size() +
        static_cast<std::size_t>(8 * (episode_config.step_budget / std::max(1, episode_config.chunk_steps) + 8)));
    history.reserve(static_cast<std::size_t>(episode_config.step_budget / std::max(1, episode_config.chunk_steps) + 8));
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
  Records records;  // capacity K + 2: completed records never wait for room
  Signal parked;    // policy loop -> supervisor: 1 parked at a chunk boundary, 0 the episode ended
  Signal resume;    // supervisor -> policy loop: the repair is over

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
  Window before_repair;        // completed between the verdict and the takeover: screened with the verification
  std::vector<int> unchecked;  // policy chunks never screened (without a screener: never judged); the episode ended

  bool uses_screener() const noexcept { return config.trigger != rules::TriggerMode::every_window; }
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

  /// Takes the records already buffered, without waiting. False once the end of the stream is seen.
  bool drain(std::vector<ChunkPtr>& into) {
    bool open = true;
    while (open && records.try_receive([&](asio::error_code, ChunkPtr record) {
      if (!record) {
        open = false;
        return;
      }
      history.push_back(record);
      into.push_back(std::move(record));
    })) {
    }
    return open;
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
          permits.try_receive([](asio::error_code, int) {});
      }
  }
  void release_permits() {
    for (; held_permits > 0; --held_permits) permits.try_receive([](asio::error_code, int) {});
  }

  /// The episode ended with these chunks completed and never checked: the result lists them.
  void note_unchecked(std::span<const ChunkPtr> chunks) {
    for (const auto& chunk : chunks)
      if (chunk->source == ChunkSource::policy) unchecked.push_back(chunk->index);
  }
};

}  // namespace spotter::runtime
