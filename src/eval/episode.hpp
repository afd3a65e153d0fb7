#pragma once
// The evaluation's internals shared by its files: one episode of one arm (episode.cpp), the API keys a config
// names, and the cancellation of the episodes in flight. Not installed.
#include <fmt/format.h>

#include <asio/any_io_executor.hpp>
#include <asio/cancellation_signal.hpp>
#include <asio/post.hpp>
#include <asio/thread_pool.hpp>
#include <memory>
#include <mutex>
#include <string>
#include <utility>
#include <vector>

#include "spotter/core/trace.hpp"
#include "spotter/eval/backends.hpp"
#include "spotter/eval/config.hpp"
#include "spotter/eval/episode_set.hpp"
#include "spotter/eval/results.hpp"
#include "spotter/runtime/clock.hpp"

namespace spotter::simservice {
struct WorldInfo;
}

namespace spotter::eval::detail {

/// Whether a config's parts talk to servers (then the run is in real time, lanes as coroutines).
inline bool remote_parts(const EvalConfig& c) {
  return c.supervisor.kind == SupervisorKind::vlm || c.policy.kind != PolicyKind::scripted;
}

/// An API key a config section names: from its key file, or the environment variable it names (which must then be
/// set); none when it names neither.
result<std::string> configured_key(std::string_view section, const std::string& env, const std::string& file);
result<std::string> api_key(const VlmSettings& v);
/// openpi's API key (a variable only: openpi's clients take it from the environment).
result<std::string> policy_api_key(const PolicySettings& p);
/// Refuses an API key that would go over plain http to another machine, unless supervisor.allow_plain_http_key;
/// where allowed, each such URL's warning goes to `warnings` (if given).
result<void> refuse_plain_http_key(const VlmSettings& v, bool has_key, std::vector<std::string>* warnings);
/// The HTTP client options of the VLM servers: a request with no byte for supervisor.stall_s fails.
transport::HttpOptions vlm_http_options(const VlmSettings& v);

/// The task of a remote world: a built-in one (the embedded world served), or what the service lists.
result<sim::TaskSpec> remote_task(const simservice::WorldInfo& info, const std::string& id);

struct EpisodeRecord {
  ResultLine line;
  Trace trace;
  std::string video_problem;  // the episode's video could not be written (its line is written all the same)
};

/// Where an episode's files go: its trace streams to `trace_stream` as it runs, its video into `video_dir` ("":
/// none of either).
struct EpisodeFiles {
  std::string trace_stream;
  std::string video_dir;
};

/// The trace file of an episode, relative to the results directory.
inline std::string trace_name(const EpisodeId& id, Arm arm) {
  return fmt::format("traces/{}_{}_{}_{}.jsonl", id.task, id.seed, id.episode, to_string(arm));
}

/// The episodes in flight, each cancellable from another thread (the one that sees the second SIGINT or the run's
/// deadline): a cancellation is posted to the episode's own executor and emitted there.
class InFlight {
 public:
  struct Entry {
    asio::cancellation_signal signal;
    bool armed = true;  // read and written on the episode's executor only
  };
  void arm(const asio::any_io_executor& executor, const std::shared_ptr<Entry>& entry) {
    std::lock_guard lock(mutex_);
    entries_.emplace_back(executor, entry);
    if (cancelled_) post_cancel(executor, entry);
  }
  void disarm(const std::shared_ptr<Entry>& entry) {
    entry->armed = false;
    std::lock_guard lock(mutex_);
    std::erase_if(entries_, [&](const auto& e) { return e.second == entry; });
  }
  /// Cancels every episode in flight and every one armed from now on.
  void cancel_all() {
    std::lock_guard lock(mutex_);
    cancelled_ = true;
    for (const auto& [executor, entry] : entries_) post_cancel(executor, entry);
  }

 private:
  static void post_cancel(const asio::any_io_executor& executor, const std::shared_ptr<Entry>& entry) {
    asio::post(executor, [entry] {
      if (entry->armed) entry->signal.emit(asio::cancellation_type::terminal);
    });
  }
  std::mutex mutex_;
  bool cancelled_ = false;
  std::vector<std::pair<asio::any_io_executor, std::shared_ptr<InFlight::Entry>>> entries_;
};

/// One episode of one arm on the world the config names (the embedded world on `physics`, or a simulator service),
/// on `clock`: a VirtualClock, or a RealClock with servers (`services`). Its trace and video go where `files`
/// says; `cancel` cancels it from another thread.
template <class Clock>
task<result<EpisodeRecord>> one_episode(Clock& clock, const EvalConfig& c, const std::string& hash, const EpisodeId& id,
                                        Arm arm, asio::thread_pool& physics, const Services& services,
                                        EpisodeFiles files, InFlight* cancel);
extern template task<result<EpisodeRecord>> one_episode(VirtualClock&, const EvalConfig&, const std::string&,
                                                        const EpisodeId&, Arm, asio::thread_pool&, const Services&,
                                                        EpisodeFiles, InFlight*);
extern template task<result<EpisodeRecord>> one_episode(RealClock&, const EvalConfig&, const std::string&,
                                                        const EpisodeId&, Arm, asio::thread_pool&, const Services&,
                                                        EpisodeFiles, InFlight*);

}  // namespace spotter::eval::detail
