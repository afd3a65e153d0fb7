// Running an evaluation on the embedded tabletop world: the arms, the lanes, durable result lines, resume.
#include "spotter/eval/run.hpp"

#include "episode.hpp"

#include <fmt/format.h>
#include <fmt/ranges.h>

#include <asio/co_spawn.hpp>
#include <asio/detached.hpp>
#include <asio/post.hpp>
#include <asio/steady_timer.hpp>
#include <asio/use_awaitable.hpp>

#include <cerrno>
#include <condition_variable>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <mutex>
#include <optional>
#include <set>
#include <thread>

#include "spotter/backends/vlm/chat.hpp"
#include "spotter/codec/trace_jsonl.hpp"
#include "spotter/eval/eval_info.hpp"
#include "spotter/runtime/clock.hpp"
#include "spotter/runtime/run.hpp"
#include "spotter/version.hpp"
namespace spotter::eval {
namespace detail {

// ---- the run ----------------------------------------------------------------------------------------------

struct WorkItem {
  EpisodeId id;
  Arm arm;
};

/// Writes a finished episode: its trace first (the line names it), then the line, durably; then progress.
class Sink {
 public:
  Sink(std::string directory, ResultsWriter writer, const RunOptions& options)
      : directory_(std::move(directory)), writer_(std::move(writer)), options_(options) {}

  result<void> write(EpisodeRecord& record) {
    std::lock_guard lock(mutex_);
    if (options_.write_traces) {
      const std::string name = trace_name(record.line.id(), record.line.arm);
      std::ofstream out(directory_ + "/" + name, std::ios::trunc);
      write_jsonl(out, record.trace, record.line.id().name());
      out.flush();
      if (!out)
        return fail(errc::invalid_input, fmt::format("cannot write {}/{}: {}", directory_, name, std::strerror(errno)));
      std::error_code ignored;  // the stream's file has served its purpose
      std::filesystem::remove(directory_ + "/" + name + ".partial", ignored);
      record.line.trace = name;
    }
    if (auto ok = writer_.append(record.line); !ok) return ok;
    ++written_;
    if (!record.video_problem.empty())  // the line is kept; the run stops and says why
      return fail(errc::invalid_input, fmt::format("the video of {} {}: {}", record.line.id().name(),
                                                   to_string(record.line.arm), record.video_problem));
    if (record.line.infra_failure) ++infra_failures_;
    if (options_.progress != nullptr) options_.progress->finished(record.line);
    return ok();
  }
  std::size_t written() const {
    std::lock_guard lock(mutex_);
    return written_;
  }
  std::size_t infra_failures() const {
    std::lock_guard lock(mutex_);
    return infra_failures_;
  }

 private:
  std::string directory_;
  ResultsWriter writer_;
  const RunOptions& options_;
  mutable std::mutex mutex_;
  std::size_t written_ = 0;
  std::size_t infra_failures_ = 0;
};

/// Where an episode's trace streams while it runs, and where its video goes ("": not written).
EpisodeFiles files_of(const EvalConfig& c, const RunOptions& o, const WorkItem& item) {
  return {o.write_traces ? c.run.out + "/" + trace_name(item.id, item.arm) + ".partial" : std::string(),
          o.videos ? c.run.out + "/videos" : std::string()};
}

bool stop_requested(const RunOptions& o) { return o.stop != nullptr && o.stop->load(); }

/// What ends a run early: the caller's stop (no new episode starts) and, at once, the caller's cancel or the run's
/// deadline (the episodes in flight are cancelled too, their lines not written).
class Halt {
 public:
  Halt(const RunOptions& options, double deadline_s) : options_(options) {
    if (deadline_s > 0)
      deadline_ = std::chrono::steady_clock::now() + std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                                                         std::chrono::duration<double>(deadline_s));
  }
  bool stopping() const { return stop_requested(options_) || cancelled_; }
  /// Cancels what is in flight (once) when the caller asked for it or the deadline has passed.
  void check() {
    if (cancelled_) return;
    const bool late = deadline_ && std::chrono::steady_clock::now() >= *deadline_;
    if (!late && !(options_.cancel != nullptr && options_.cancel->load())) return;
    deadline_passed_ = late;
    cancelled_ = true;
    in_flight.cancel_all();
  }
  bool cancelled() const { return cancelled_; }
  bool deadline_passed() const { return deadline_passed_; }

  InFlight in_flight;
  std::atomic<std::size_t> episodes_cancelled{0};

 private:
  const RunOptions& options_;
  std::optional<std::chrono::steady_clock::time_point> deadline_;
  std::atomic<bool> cancelled_{false}, deadline_passed_{false};
};

/// A cancelled episode's line is not written: the same command runs it again.
bool was_cancelled(const EpisodeRecord& record) { return record.line.end == to_string(EndReason::cancelled); }

// Lanes as threads, each episode on its own virtual clock (and io_context).
result<void> run_virtual(const EvalConfig& c, const std::string& hash, const std::vector<WorkItem>& work, Sink& sink,
                         const RunOptions& options, Halt& halt) {
  std::atomic<std::size_t> next{0};
  std::mutex failure_lock;
  std::optional<error> failure;
  std::condition_variable lane_done;
  int running = 0;  // under failure_lock
  auto lane = [&] {
    asio::thread_pool physics(1);  // this lane's world: physics and its GL context on one thread
    const Services none;           // a virtual-clock lane talks to no server but a simulator service
    for (;;) {
      if (halt.stopping()) return;
      {
        std::lock_guard lock(failure_lock);
        if (failure) return;
      }
      const std::size_t i = next++;
      if (i >= work.size()) return;
      asio::io_context context;
      VirtualClock clock(context);
      auto record = run_to_completion(clock, one_episode(clock, c, hash, work[i].id, work[i].arm, physics, none,
                                                         files_of(c, options, work[i]), &halt.in_flight));
      const bool cancelled = record && *record && was_cancelled(**record);
      if (cancelled) ++halt.episodes_cancelled;
      result<void> written = record && *record && !cancelled ? sink.write(**record) : ok();
      const error* problem = !record    ? &record.error()
                             : !*record ? &record->error()
                             : !written ? &written.error()
                                        : nullptr;
      if (problem != nullptr) {
        std::lock_guard lock(failure_lock);
        if (!failure)
          failure = error{problem->code,
                          fmt::format("{} ({}): {}", work[i].id.name(), to_string(work[i].arm), problem->message)};
        return;
      }
    }
  };
  std::vector<std::thread> lanes;
  const int n = std::max(1, std::min<int>(c.run.lanes, static_cast<int>(work.size())));
  running = n;
  for (int l = 0; l < n; ++l)
    lanes.emplace_back([&] {
      lane();
      std::lock_guard lock(failure_lock);
      --running;
      lane_done.notify_all();
    });
  {  // this thread watches for a cancellation and the deadline while the lanes run
    std::unique_lock lock(failure_lock);
    while (running > 0) {
      lock.unlock();
      halt.check();
      lock.lock();
      lane_done.wait_for(lock, std::chrono::milliseconds(20), [&] { return running == 0; });
    }
  }
  for (auto& t : lanes) t.join();
  if (failure) return unexpected{*failure};
  return ok();
}

// Lanes as coroutines on one io_context in real time, sharing one HTTP client and replica pool (VLM servers).
result<void> run_real(const EvalConfig& c, const std::string& hash, const std::vector<WorkItem>& work, Sink& sink,
                      const RunOptions& options, Halt& halt) {
  std::optional<vlm::ReplicaPool> replicas;
  std::string key;
  if (c.supervisor.kind == SupervisorKind::vlm) {
    auto pool = vlm::ReplicaPool::parse(fmt::format("{}", fmt::join(c.supervisor.vlm.urls, ",")));
    if (!pool) return fail(errc::invalid_input, "supervisor.urls: " + pool.error().message);
    replicas.emplace(std::move(*pool));
    auto loaded = api_key(c.supervisor.vlm);
    if (!loaded) return unexpected{loaded.error()};
    key = std::move(*loaded);
  }
  auto policy_key = policy_api_key(c.policy);
  if (!policy_key) return unexpected{policy_key.error()};
  asio::io_context context;
  RealClock clock(context);
  transport::HttpClient http(context.get_executor(), vlm_http_options(c.supervisor.vlm));
  asio::thread_pool encoder(2);
  const Services shared{&http, replicas ? &*replicas : nullptr, &encoder, key, *policy_key};
  std::size_t next = 0;
  std::optional<error> failure;
  const int n = std::max(1, std::min<int>(c.run.lanes, static_cast<int>(work.size())));
  std::vector<std::unique_ptr<asio::thread_pool>> physics;
  for (int l = 0; l < n; ++l) physics.push_back(std::make_unique<asio::thread_pool>(1));
  int running = n;
  for (int l = 0; l < n; ++l) {
    auto lane = [&, l]() -> task<void> {
      while (!failure && !halt.stopping() && next < work.size()) {
        const WorkItem item = work[next++];
        auto record = co_await one_episode(clock, c, hash, item.id, item.arm, *physics[static_cast<std::size_t>(l)],
                                           shared, files_of(c, options, item), &halt.in_flight);
        const bool cancelled = record && was_cancelled(*record);
        if (cancelled) ++halt.episodes_cancelled;
        result<void> written = record && !cancelled ? sink.write(*record) : ok();
        const error* problem = !record ? &record.error() : !written ? &written.error() : nullptr;
        if (problem != nullptr && !failure)
          failure =
              error{problem->code, fmt::format("{} ({}): {}", item.id.name(), to_string(item.arm), problem->message)};
      }
      --running;
    };
    asio::co_spawn(context, lane, [&](std::exception_ptr e) {
      if (e && !failure) failure = error{errc::adapter_threw, "a lane threw"};
    });
  }
  auto watch = [&]() -> task<void> {  // a cancellation or the deadline, while lanes run
    asio::steady_timer timer(context);
    while (running > 0) {
      halt.check();
      timer.expires_after(std::chrono::milliseconds(20));
      co_await timer.async_wait(asio::use_awaitable);
    }
  };
  asio::co_spawn(context, watch, asio::detached);
  clock.run();
  if (failure) return unexpected{*failure};
  if (running != 0) return fail(errc::deadlock, "the lanes did not finish");
  return ok();
}

}  // namespace detail

using namespace detail;

namespace {
/// eval_info.json beside the results, from every line there (this run's and earlier ones').
result<void> write_eval_info(const std::string& directory, const std::string& results_path) {
  auto file = read_results(results_path);
  if (!file) return unexpected{file.error()};
  return write_file_atomically(directory + "/eval_info.json", lerobot_eval_info(std::move(file->lines), task_family));
}
}  // namespace

result<RunReport> run_evaluation(const EvalConfig& c, const std::vector<EpisodeId>& set, const RunOptions& options) {
  if (options.videos && c.world.kind != WorldKind::tabletop)
    return fail(errc::invalid_input, "--video films the embedded world only (world.kind = \"tabletop\")");
  if (auto ok = check_tasks(c, set); !ok) return unexpected{ok.error()};
  for (Arm arm : c.run.arms)  // a config no episode could run with is an error before the first one
    if (auto ok = validate(episode_config(c, arm, "check", "check", 300)); !ok)
      return fail(errc::invalid_input, fmt::format("{}: arm {}: {}", c.source, to_string(arm), ok.error().message));
  const std::string hash = config_hash(c);
  Manifest manifest{version_string,          hash,       options.set_name,
                    set_hash(set),           set.size(), options.shard_index,
                    options.shard_count,     c.run.arms, {},
                    config_section_hashes(c)};
  for (const auto& id : set)
    if (std::find(manifest.seeds.begin(), manifest.seeds.end(), id.seed) == manifest.seeds.end())
      manifest.seeds.push_back(id.seed);
  if (auto ok = claim_directory(c.run.out, manifest); !ok) return unexpected{ok.error()};
  std::error_code ec;
  if (options.write_traces) std::filesystem::create_directories(c.run.out + "/traces", ec);
  if (ec) return fail(errc::invalid_input, fmt::format("cannot create {}/traces: {}", c.run.out, ec.message()));

  RunReport report;
  report.results_path = c.run.out + "/results.jsonl";
  auto existing = read_results(report.results_path);
  if (!existing) return unexpected{existing.error()};
  std::set<std::string> done;
  for (const auto& l : existing->lines) {
    if (l.config != hash)
      return fail(errc::invalid_input,
                  fmt::format("{} holds a line of config {} (this run: {})", report.results_path, l.config, hash));
    if (!l.infra_failure) done.insert(l.id().name() + " " + std::string(to_string(l.arm)));  // else: run again
  }
  const std::vector<EpisodeId>& selected = options.only ? *options.only : set;
  std::vector<WorkItem> work;
  for (const auto& id : selected)
    for (Arm arm : c.run.arms) {
      ++report.total;
      if (done.count(id.name() + " " + std::string(to_string(arm))) != 0)
        ++report.skipped;
      else
        work.push_back({id, arm});
    }
  auto writer = ResultsWriter::open(report.results_path, existing->complete_bytes);
  if (!writer) return unexpected{writer.error()};
  Sink sink(c.run.out, std::move(*writer), options);
  if (options.progress != nullptr) {
    std::vector<ResultLine> done_here;  // the lines of this run's episodes and arms
    for (const auto& l : existing->lines)
      if (!l.infra_failure && std::find(c.run.arms.begin(), c.run.arms.end(), l.arm) != c.run.arms.end() &&
          std::find(selected.begin(), selected.end(), l.id()) != selected.end())
        done_here.push_back(l);
    options.progress->started(selected.size(), c.run.arms, done_here);
  }
  Halt halt(options, c.run.deadline_s);
  const result<void> ran = work.empty()      ? ok()
                           : remote_parts(c) ? run_real(c, hash, work, sink, options, halt)
                                             : run_virtual(c, hash, work, sink, options, halt);
  report.ran = sink.written();
  report.infra_failures = sink.infra_failures();
  report.cancelled = halt.episodes_cancelled;
  report.deadline_passed = halt.deadline_passed();
  report.interrupted = halt.stopping() && report.ran + report.skipped < report.total;
  if (report.interrupted && options.progress != nullptr) options.progress->stopping();
  if (!ran) report.failure = ran.error();
  if (auto info = write_eval_info(c.run.out, report.results_path); !info && !report.failure)
    report.failure = info.error();
  return report;
}

}  // namespace spotter::eval
