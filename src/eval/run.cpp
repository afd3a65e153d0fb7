// Running an evaluation on the embedded tabletop world: the arms, the lanes, durable result lines, resume.
#include "spotter/eval/run.hpp"

#include <fmt/format.h>
#include <fmt/ranges.h>

#include <fcntl.h>
#include <unistd.h>

#include <asio/bind_cancellation_slot.hpp>
#include <asio/cancellation_signal.hpp>
#include <asio/co_spawn.hpp>
#include <asio/detached.hpp>
#include <asio/post.hpp>
#include <asio/steady_timer.hpp>
#include <asio/this_coro.hpp>
#include <asio/use_awaitable.hpp>

#include <cerrno>
#include <condition_variable>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <set>
#include <thread>

#include "spotter/backends/heuristic/tabletop_supervisor.hpp"
#include "spotter/backends/latency/latency.hpp"
#include "spotter/backends/policy/http_npz_policy.hpp"
#include "spotter/backends/policy/openpi_policy.hpp"
#include "spotter/backends/policy/scripted_tabletop_policy.hpp"
#include "spotter/backends/sim/tabletop_env.hpp"
#include "spotter/backends/simservice/remote_env.hpp"
#include "spotter/backends/vlm/url.hpp"
#include "spotter/backends/vlm/vlm_judge.hpp"
#include "spotter/backends/vlm/vlm_screener.hpp"
#include "spotter/codec/trace_jsonl.hpp"
#include "spotter/io/read_file.hpp"
#include "spotter/primitives/executor.hpp"
#include "spotter/runtime/adapters.hpp"
#include "spotter/runtime/clock.hpp"
#include "spotter/runtime/run.hpp"
#include "spotter/runtime/run_episode.hpp"
#include "spotter/version.hpp"

namespace spotter::eval {
// Not an anonymous namespace: these types instantiate coroutine templates of the headers (-Wsubobject-linkage).
namespace detail {

// ---- the baselines' stand-ins ---------------------------------------------------------------------------------

/// The fixed retry of the screener-retry and oracle-retry arms: no judge; on a call, retreat to the pre-grasp
/// pose, open, hand back. A verification cannot tell (nothing looks).
struct FixedRetryJudge {
  task<result<Decision>> decide(const JudgeInput& in) {
    Decision d;
    if (in.mode == JudgeMode::verification) {
      d.expectation_check = ExpectationOutcome::cannot_tell;
      d.diagnosis = "fixed retry: no judge to verify";
      co_return d;
    }
    d.verdict = Verdict::intervene;
    d.diagnosis = "fixed retry on a flag";
    d.expectation = "the next window is not flagged";
    d.plan.steps.push_back(Step{Retreat{RetreatTarget::pregrasp_anchor}});
    d.plan.steps.push_back(Step{SetGripper{GripperCommand::open}});
    d.plan.steps.push_back(Step{HandBack{}});
    co_return d;
  }
  task<result<Review>> review(const ReviewInput&) { co_return Review{}; }
};

/// PRIVILEGED (oracle-retry only): flags a window when the simulator's state says the grasp failed — the gripper
/// of the arm that carries the task's object closed without it. It reads the simulator's state (on the world's own
/// thread in-process, on the oracle port of a simulator service).
class OracleDetector {
 public:
  OracleDetector(const sim::TaskSpec& task, sim::ScriptedTabletopPolicy::TruthSource truth)
      : task_(task), truth_(std::move(truth)) {}
  task<result<Screening>> screen(const Window&, const EpisodeView&) {
    result<sim::TabletopTruth> truth = co_await truth_();
    if (!truth) co_return unexpected{truth.error_value()};
    // The arm that carries the task's object: the right one (arm 1) on the bimanual task.
    const sim::TabletopTruth carrier = truth->seen_by(task_.arms == 2 ? 1 : 0);
    const bool failed =
        task_.kind == sim::TaskKind::pick_place && carrier.gripper_command > 0 && !carrier.holds(task_.object);
    Screening s;
    s.risk = failed ? 9 : 0;
    s.reason = failed ? "ground truth: the gripper closed without the object" : "ground truth: no failure";
    co_return s;
  }

 private:
  const sim::TaskSpec& task_;
  sim::ScriptedTabletopPolicy::TruthSource truth_;
};

/// An API key a config section names: from its key file, or the environment variable it names (which must then be
/// set); none when it names neither.
result<std::string> configured_key(std::string_view section, const std::string& env, const std::string& file) {
  if (file.empty() && !env.empty()) {
    const char* value = std::getenv(env.c_str());
    if (value == nullptr || *value == '\0')
      return fail(errc::invalid_input, fmt::format("{}.key_env names {}, which is not set", section, env));
  }
  return vlm::load_api_key(env, file);
}
result<std::string> api_key(const VlmSettings& v) { return configured_key("supervisor", v.key_env, v.key_file); }
/// openpi's API key (a variable only: openpi's clients take it from the environment).
result<std::string> policy_api_key(const PolicySettings& p) { return configured_key("policy", p.key_env, ""); }

// ---- one episode ------------------------------------------------------------------------------------------

latency::Profile latency_profile(const EvalConfig& c) {
  latency::Profile p = *latency::profile_named(c.latency.profile);
  const auto set = [](latency::Model& m, const std::optional<double>& s) {
    if (s) m.mean = from_seconds(*s);
  };
  set(p.inference, c.latency.inference_s);
  set(p.screener, c.latency.screener_s);
  set(p.judge, c.latency.judge_s);
  set(p.review, c.latency.review_s);
  if (c.latency.jitter) p.inference.jitter = p.screener.jitter = p.judge.jitter = p.review.jitter = *c.latency.jitter;
  return p;
}

/// What a run in real time (VLM servers, a policy server) shares between its lanes: one HTTP client, and for VLM
/// servers one replica pool.
struct RemoteShared {
  vlm::HttpClient& http;
  vlm::ReplicaPool* replicas;  // null without VLM servers
  std::string key;
  asio::thread_pool& encoder;
  std::string policy_key;  // openpi's API key, if any
};

/// Whether a config's parts talk to servers (then the run is in real time, lanes as coroutines).
bool remote_parts(const EvalConfig& c) { return c.supervisor.kind == "vlm" || c.policy.kind != "scripted"; }

/// The cameras a policy server gets, in its order: the config's, or the world's left, right, wrist.
std::vector<std::string> policy_cameras(const EvalConfig& c) {
  if (!c.policy.cameras.empty()) return c.policy.cameras;
  return {sim::TabletopWorld::cameras[0], sim::TabletopWorld::cameras[1], sim::TabletopWorld::cameras[2]};
}

struct EpisodeRecord {
  ResultLine line;
  Trace trace;
};

ResultLine line_of(const EpisodeId& id, Arm arm, bool success, const EpisodeResult& r, const Trace& trace,
                   const std::string& config_hash) {
  ResultLine l;
  l.task = id.task;
  l.seed = id.seed;
  l.episode = id.episode;
  l.arm = arm;
  l.privileged = privileged(arm);
  l.success = success;
  l.end = std::string(to_string(r.end_reason));
  l.end_detail = r.end_detail;
  l.steps = r.steps_used;
  l.wall_s = r.summary.wall_s;
  l.sync_equivalent_s = r.summary.sync_equivalent_s;
  l.interventions = r.interventions;
  l.judge_calls = r.summary.judge_calls;
  l.judge_attempts = r.summary.judge_attempts;
  l.http_attempts = r.summary.http_attempts;
  l.http_failures = r.summary.http_failures;
  for (const auto& e : trace.events()) {
    // A window counts as screened when its screening came back, not when the episode's end cut it short.
    if (e.kind == EventKind::screening && !e.cancelled) ++l.screened_windows;
    if (e.kind == EventKind::judge_call || e.kind == EventKind::review_call) l.model_s += to_seconds(e.length());
    if (e.kind == EventKind::screening) l.screen_s += to_seconds(e.length());
    if (e.kind == EventKind::verdict && e.detail.rfind("intervene", 0) == 0 && e.steps > 0) ++l.stale_ivs;
  }
  l.stale_steps = r.summary.stale_steps_total;
  l.tokens = r.summary.tokens;
  l.unchecked_chunks = static_cast<int>(r.unchecked_chunks.size());
  l.inferences = r.summary.inferences;
  l.inference_s = r.summary.inference_s;
  l.inference_server_s = r.summary.inference_server_s;
  l.spotter = version_string;
  l.config = config_hash;
  return l;
}

/// Whether an episode was cut short by a server's transport (a simulator service or a policy server that went
/// away or timed out) rather than by the policy or the world. A VLM server's failures never end an episode (a
/// screening that fails counts as a flag, a judge that fails hands back): they are in the trace's attempts.
bool infrastructure_failure(const EvalConfig& c, const EpisodeResult& r) {
  if (r.end_reason != EndReason::policy_failure && r.end_reason != EndReason::env_failure) return false;
  const bool remote = c.world.kind == "remote" || c.policy.kind != "scripted";
  const bool transport = r.end_detail.find("failed: unavailable: ") != std::string::npos ||
                         r.end_detail.find("failed: timeout: ") != std::string::npos;
  return remote && transport;
}

/// The trace file of an episode, relative to the results directory.
std::string trace_name(const EpisodeId& id, Arm arm) {
  return fmt::format("traces/{}_{}_{}_{}.jsonl", id.task, id.seed, id.episode, to_string(arm));
}

/// Streams an episode's trace to a file as the episode runs: one line per completed event (one write each, with
/// its sequence number "seq"), so that a run killed mid-episode keeps what happened up to the kill. The whole
/// trace replaces it when the episode is written.
class TraceStream {
 public:
  TraceStream(const std::string& path, std::string episode) : episode_(std::move(episode)) {
    fd_ = ::open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  }
  ~TraceStream() {
    if (fd_ >= 0) ::close(fd_);
  }
  TraceStream(const TraceStream&) = delete;
  TraceStream& operator=(const TraceStream&) = delete;

  /// Writes the events completed since the last call (spans once they have ended).
  void operator()(const Trace& trace) {
    if (fd_ < 0) return;
    const auto& events = trace.events();
    std::erase_if(open_, [&](std::size_t i) {
      if (events[i].open) return false;
      write(i, events[i]);
      return true;
    });
    for (; next_ < events.size(); ++next_)
      if (events[next_].open)
        open_.push_back(next_);
      else
        write(next_, events[next_]);
  }

 private:
  void write(std::size_t seq, const TraceEvent& event) {
    std::string line = fmt::format("{{\"seq\":{},", seq) + to_json(event, episode_).substr(1) + "\n";
    if (::write(fd_, line.data(), line.size()) != static_cast<ssize_t>(line.size())) {
      ::close(fd_);  // a full disk: the stream stops (the final trace write reports the error)
      fd_ = -1;
    }
  }
  int fd_ = -1;
  std::string episode_;
  std::size_t next_ = 0;
  std::vector<std::size_t> open_;  // spans still running
};

/// Puts every HTTP attempt of a model client into the episode's trace: status, error, retry delay and tokens.
template <class Clock>
vlm::AttemptObserver attempts_into(Trace& trace, Clock& clock, std::string role) {
  return [&trace, &clock, role = std::move(role)](const vlm::AttemptRecord& a) {
    std::string detail =
        fmt::format("{} {}: {}", role, a.url, a.status != 0 ? fmt::format("HTTP {}", a.status) : "no response");
    if (!a.error.empty()) detail += " (" + printable_excerpt(a.error, 300) + ")";
    if (a.retry_in > duration::zero()) detail += fmt::format("; retry in {:.2f} s", to_seconds(a.retry_in));
    TraceEvent& e = trace.instant(EventKind::http_attempt, clock.now(), std::move(detail));
    e.http_status = static_cast<int>(a.status);
    e.failed = !a.error.empty() && !a.cancelled;  // cut short by the episode's end: its cost, not a failure
    e.cancelled = a.cancelled;
    e.usage = a.usage;
  };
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

/// The episode, armed for cancellation once its coroutine runs (a signal emitted before a spawned coroutine has
/// started is lost in Asio 1.22, and the spawn never completes).
task<EpisodeResult> armed_episode(task<EpisodeResult> episode, InFlight& in_flight,
                                  std::shared_ptr<InFlight::Entry> entry) {
  in_flight.arm(co_await asio::this_coro::executor, entry);
  co_return co_await std::move(episode);
}

/// An episode that the run can cancel (its second SIGINT, its deadline), in a coroutine of its own: only
/// run_episode sees the cancellation, not the harness around it.
task<result<EpisodeResult>> cancellable(task<EpisodeResult> episode, InFlight* in_flight) {
  if (in_flight == nullptr) co_return co_await std::move(episode);
  auto entry = std::make_shared<InFlight::Entry>();
  struct Disarm {  // whatever way the episode ends, a later cancellation must not reach a dead executor
    InFlight& in_flight;
    std::shared_ptr<InFlight::Entry> entry;
    ~Disarm() { in_flight.disarm(entry); }
  } disarm{*in_flight, entry};
  auto executor = co_await asio::this_coro::executor;
  auto armed = armed_episode(std::move(episode), *in_flight, entry);
  co_return co_await asio::co_spawn(executor, std::move(armed),
                                    asio::bind_cancellation_slot(entry->signal.slot(), asio::use_awaitable));
}

/// What an episode needs of its world besides the Environment: the harness's success predicate, the scripted
/// stand-in's privileged reads and the camera models a VLM's montage is cropped with.
struct WorldHooks {
  sim::ScriptedTabletopPolicy::TruthSource policy_truth;    // what the scripted stand-in reads each chunk
  sim::ScriptedTabletopPolicy::TruthSource detector_truth;  // what the oracle-retry arm's detector reads
  std::function<bool()> succeeded;                          // the termination predicate, between steps
  std::function<task<result<bool>>()> final_success;        // the score, once the episode has ended
  ExecutorLimits limits;                                    // where repairs may move, the empty-grasp threshold
  std::vector<CameraInfo> cameras;                          // what a VLM judge is told it sees
};

/// One episode of one arm on `env`, on `clock` (a VirtualClock, or a RealClock with VLM or policy servers).
template <class Clock, class Env>
task<result<EpisodeRecord>> episode_on(Clock& clock, const EvalConfig& c, const std::string& hash, const EpisodeId& id,
                                       Arm arm, const sim::TaskSpec& spec, std::uint64_t env_seed, Env& env,
                                       WorldHooks& hooks, RemoteShared* remote, const std::string& stream_path,
                                       InFlight* cancel) {
  sim::FailureRates rates;
  rates.missed_grasp = c.policy.missed_grasp;
  rates.premature_release = c.policy.premature_release;
  rates.wrong_object = c.policy.wrong_object;
  rates.stops_early = c.policy.stops_early;
  rates.retry_by_chance = c.policy.retry_by_chance;
  const bool pi05 = c.episode.policy == "pi05";
  sim::ScriptedTabletopPolicy scripted(spec, hooks.policy_truth, env_seed + 7, pi05 ? 50 : 32, pi05 ? 25 : 16, rates);
  const latency::Profile profile = latency_profile(c);
  const EpisodeConfig config = episode_config(c, arm, spec.id, spec.instruction, spec.official_steps);
  auto done = [&] { return hooks.succeeded(); };

  EpisodeRecord record;
  // The policy: the scripted stand-in, or a client of a policy server (real time only).
  std::unique_ptr<AnyPolicy> chosen = std::make_unique<PolicyRef<sim::ScriptedTabletopPolicy>>(scripted);
  std::optional<policy::HttpNpzPolicy<Clock>> npz_policy;
  std::optional<policy::OpenpiPolicy> openpi_policy;
  if constexpr (std::is_same_v<Clock, RealClock>) {
    const auto& p = c.policy;
    const std::vector<std::string> cameras = policy_cameras(c);
    const int execute = p.execute_steps.value_or(config.chunk_steps);
    if (p.kind == "http-npz") {
      policy::HttpNpzOptions o;
      o.base_url = p.url;
      o.timeout = from_seconds(p.timeout_s);
      o.num_queries = p.num_queries;
      o.seed = env_seed;
      o.image_px = p.image_px;
      o.action_dims = p.action_dims;
      o.keep_dims = p.keep_dims;
      o.execute_steps = execute;
      o.primary_camera = cameras.at(0);
      if (cameras.size() > 1) o.secondary_camera = cameras[1];
      if (cameras.size() > 2) o.wrist_camera = cameras[2];
      o.session = fmt::format("{}-{}", id.name(), to_string(arm));
      o.deflate_request = p.compress;
      npz_policy.emplace(remote->http, clock, std::move(o), &remote->encoder);
      npz_policy->observe_attempts(policy::policy_attempts_into(record.trace, clock));
      chosen = std::make_unique<PolicyRef<policy::HttpNpzPolicy<Clock>>>(*npz_policy);
    } else if (p.kind == "openpi") {
      policy::OpenpiOptions o;
      o.url = p.url;
      o.api_key = remote->policy_key;
      o.layout = *policy::parse_openpi_layout(p.layout);  // checked with the config
      o.cameras = cameras;
      o.image_px = p.image_px;
      o.action_dims = p.action_dims;
      o.keep_dims = p.keep_dims;
      o.execute_steps = execute;
      o.timeout = from_seconds(p.timeout_s);
      openpi_policy.emplace(clock, std::move(o), &remote->encoder);
      openpi_policy->observe_attempts(policy::policy_attempts_into(record.trace, clock));
      chosen = std::make_unique<PolicyRef<policy::OpenpiPolicy>>(*openpi_policy);
    }
  }
  latency::DelayedPolicy policy(*chosen, clock, profile.inference, env_seed + 1);
  std::optional<TraceStream> stream;
  if (!stream_path.empty()) {
    stream.emplace(stream_path, id.name());
    record.trace.on_record([&stream](const Trace& trace) { (*stream)(trace); });
  }
  result<EpisodeResult> outcome = fail(errc::adapter_failure, "not run");
  const Robot robot{.env = env, .policy = policy};
  if (!supervised(arm)) {
    auto episode = run_episode(clock, robot, done, config, record.trace);
    outcome = co_await cancellable(std::move(episode), cancel);
  } else {
    // The screener and the judge of this arm, erased, then delayed by the latency model.
    heuristic::TelemetryScreener telemetry;
    heuristic::VisionJudge vision;
    FixedRetryJudge fixed_retry;
    OracleDetector oracle_detector(spec, hooks.detector_truth);
    std::unique_ptr<AnyScreener> screener;
    std::unique_ptr<AnyJudge> judge;
    // VLM backends (supervisor.kind = "vlm").
    std::optional<vlm::ChatClient<Clock>> judge_chat, screener_chat;
    std::optional<vlm::VlmScreener<Clock>> vlm_screener;
    std::optional<vlm::ChatConversation<Clock>> chat_conversation;
    std::optional<vlm::ResponsesConversation<Clock>> responses_conversation;
    std::optional<vlm::VlmJudge<Clock, vlm::ChatConversation<Clock>>> chat_judge;
    std::optional<vlm::VlmJudge<Clock, vlm::ResponsesConversation<Clock>>> responses_judge;
    if (c.supervisor.kind == "vlm") {
      if constexpr (std::is_same_v<Clock, RealClock>) {
        const auto& v = c.supervisor.vlm;
        const vlm::ThinkingOff thinking = v.thinking == "reasoning_effort_none"
                                              ? vlm::ThinkingOff::reasoning_effort_none
                                          : v.thinking == "none" ? vlm::ThinkingOff::not_sent
                                                                 : vlm::ThinkingOff::chat_template_kwargs;
        vlm::ChatEndpoint judge_endpoint{"", v.model, remote->key, thinking, from_seconds(v.timeout_s), v.max_images};
        vlm::ChatEndpoint screener_endpoint = judge_endpoint;
        if (!v.screener_model.empty()) screener_endpoint.model = v.screener_model;
        judge_chat.emplace(remote->http, clock, judge_endpoint, vlm::RetryOptions{}, env_seed + 11, remote->replicas);
        screener_chat.emplace(remote->http, clock, screener_endpoint, vlm::RetryOptions{}, env_seed + 12,
                              remote->replicas);
        judge_chat->observe_attempts(attempts_into(record.trace, clock, "judge"));
        screener_chat->observe_attempts(attempts_into(record.trace, clock, "screener"));
        vlm::ScreenerOptions screener_options;
        screener_options.context = config.context;
        screener_options.deadline = from_seconds(v.screening_deadline_s);
        screener_options.layout = sim::vlm_montage_layout(env);
        vlm_screener.emplace(*screener_chat, clock, remote->encoder, screener_options);
        vlm::JudgeOptions judge_options;
        judge_options.context = config.context;
        judge_options.session = id.name() + " " + std::string(to_string(arm));
        judge_options.decision_deadline = from_seconds(v.decision_deadline_s);
        judge_options.layout = screener_options.layout;
        judge_options.rules.cameras = hooks.cameras;
        judge_options.rules.workspace = hooks.limits.workspace;
        if (v.api == "responses") {
          vlm::ResponsesEndpoint endpoint{
              v.urls.front(), v.model,    remote->key, v.reasoning_effort, from_seconds(v.timeout_s),
              v.max_images,   v.stateless};
          responses_conversation.emplace(remote->http, clock, endpoint, vlm::judge_briefing(judge_options),
                                         vlm::RetryOptions{}, env_seed + 13, config.context.restart_tokens);
          responses_conversation->observe_attempts(attempts_into(record.trace, clock, "judge"));
          responses_judge.emplace(*responses_conversation, clock, remote->encoder, judge_options);
          judge = std::make_unique<JudgeRef<vlm::VlmJudge<Clock, vlm::ResponsesConversation<Clock>>>>(*responses_judge);
        } else {
          chat_conversation.emplace(*judge_chat, vlm::judge_briefing(judge_options), judge_options);
          chat_judge.emplace(*chat_conversation, clock, remote->encoder, judge_options);
          judge = std::make_unique<JudgeRef<vlm::VlmJudge<Clock, vlm::ChatConversation<Clock>>>>(*chat_judge);
        }
        screener = std::make_unique<ScreenerRef<vlm::VlmScreener<Clock>>>(*vlm_screener);
      }
    } else {
      screener = std::make_unique<ScreenerRef<heuristic::TelemetryScreener>>(telemetry);
      judge = std::make_unique<JudgeRef<heuristic::VisionJudge>>(vision);
    }
    if (arm == Arm::screener_retry || arm == Arm::oracle_retry)
      judge = std::make_unique<JudgeRef<FixedRetryJudge>>(fixed_retry);
    if (arm == Arm::oracle_retry) screener = std::make_unique<ScreenerRef<OracleDetector>>(oracle_detector);
    latency::DelayedScreener delayed_screener(*screener, clock, profile.screener, env_seed + 2);
    latency::DelayedJudge delayed_judge(*judge, clock, profile.judge, profile.review, env_seed + 3);
    PrimitiveExecutor<Env> executor(env, hooks.limits);
    auto episode =
        run_episode(clock, robot, Supervision{delayed_screener, delayed_judge, executor}, done, config, record.trace);
    outcome = co_await cancellable(std::move(episode), cancel);
  }
  if (openpi_policy) co_await openpi_policy->close();  // one connection per episode, closed with 1000
  if (stream) {
    (*stream)(record.trace);
    record.trace.on_record(nullptr);  // the stream ends with this frame; the record outlives it
  }
  if (!outcome) co_return unexpected{outcome.error_value()};
  // A server that went away cannot be asked for the outcome either: the line says so, and the rerun will ask. A
  // cancelled episode's line is never written (the same command runs it again): nothing to ask.
  const bool infra = infrastructure_failure(c, *outcome);
  result<bool> success = false;
  if (!infra && outcome->end_reason != EndReason::cancelled) success = co_await hooks.final_success();
  if (!success) co_return unexpected{success.error_value()};
  record.line = line_of(id, arm, *success, *outcome, record.trace, hash);
  record.line.infra_failure = infra;
  co_return record;
}

/// The harness's view of a remote world: the environment, with the oracle port asked after every chunk and servo
/// step (what the termination predicate then reads). The supervisor's executor gets this type; it has no success.
template <class Clock>
class OracleRefreshingEnv {
 public:
  OracleRefreshingEnv(simservice::RemoteEnv<Clock>& env, simservice::RemoteOracle<Clock>& oracle)
      : env_(env), oracle_(oracle) {}
  task<result<Observation>> observe() { co_return co_await env_.observe(); }
  task<result<ChunkRecord>> execute(const ActionChunk& chunk) {
    auto record = co_await env_.execute(chunk);
    if (!record) co_return record;
    if (auto ok = co_await oracle_.refresh(); !ok) co_return unexpected{ok.error_value()};
    co_return record;
  }
  task<result<std::vector<ArmState>>> servo(const ServoCommand& command) {
    auto arms = co_await env_.servo(command);
    if (!arms) co_return arms;
    if (auto ok = co_await oracle_.refresh(); !ok) co_return unexpected{ok.error_value()};
    co_return arms;
  }
  task<result<DepthImage>> depth(std::string_view camera) { co_return co_await env_.depth(camera); }
  result<CameraModel> camera_model(std::string_view camera) { return env_.camera_model(camera); }

 private:
  simservice::RemoteEnv<Clock>& env_;
  simservice::RemoteOracle<Clock>& oracle_;
};

/// The task of a remote world: a built-in one (the embedded world served), or what the service lists.
result<sim::TaskSpec> remote_task(const simservice::WorldInfo& info, const std::string& id) {
  if (auto spec = sim::find_task(id); spec && info.truth) return spec;
  for (const auto& t : info.tasks)
    if (t.id == id) {
      sim::TaskSpec spec;
      spec.id = t.id;
      spec.instruction = t.instruction;
      spec.official_steps = t.official_steps;
      return spec;
    }
  return fail(errc::invalid_input, fmt::format("the simulator service at {} has no task \"{}\"", info.simulator, id));
}

/// One episode of one arm on a simulator service (world.kind = "remote").
template <class Clock>
task<result<EpisodeRecord>> remote_episode(Clock& clock, const EvalConfig& c, const std::string& hash,
                                           const EpisodeId& id, Arm arm, RemoteShared* remote,
                                           const std::string& stream_path, InFlight* cancel) {
  std::optional<vlm::HttpClient> own_http;  // a virtual-clock lane's own: its io_context is the episode's
  vlm::HttpClient& http = remote != nullptr ? remote->http : own_http.emplace(clock.context().get_executor());
  const duration timeout = from_seconds(c.world.timeout_s);
  // A service that cannot be reached before the episode starts stops the run (no line: resume runs it later); one
  // that fails during the episode ends that episode with env_failure.
  auto info = co_await simservice::fetch_info(http, clock, c.world.url, timeout);
  if (!info) co_return unexpected{info.error_value()};
  auto spec = remote_task(*info, id.task);
  if (!spec) co_return unexpected{spec.error_value()};
  const std::uint64_t env_seed = sim::environment_seed(id.seed, id.episode);
  simservice::RemoteOptions options;
  options.url = c.world.url;
  options.timeout = timeout;
  options.record_frames = supervised(arm) || c.policy.kind != "scripted";
  simservice::RemoteEnv<Clock> env(http, clock, options, *info);
  simservice::RemoteOracle<Clock> oracle(http, clock, c.world.oracle_url, env.session(), timeout);
  if (auto opened = co_await env.open(id.task, id.seed, id.episode, options.record_frames); !opened)
    co_return unexpected{opened.error_value()};
  if (auto ok = co_await oracle.refresh(); !ok) {
    co_await env.close();
    co_return unexpected{ok.error_value()};
  }
  OracleRefreshingEnv<Clock> harness_env(env, oracle);
  WorldHooks hooks;
  const auto truth = [&oracle]() -> task<result<sim::TabletopTruth>> { co_return co_await oracle.truth(); };
  hooks.policy_truth = truth;
  hooks.detector_truth = truth;
  hooks.succeeded = [&oracle] { return oracle.task_succeeded(); };
  hooks.final_success = [&oracle]() -> task<result<bool>> {
    auto success = co_await oracle.refresh();
    co_return success ? *success : false;  // a service gone by now scores the episode as failed (its line says why)
  };
  hooks.limits = sim::executor_limits(*spec);
  hooks.limits.workspace = info->workspace;
  for (const auto& camera : info->cameras)
    hooks.cameras.push_back(CameraInfo{camera.name, camera.width, camera.height});
  auto record =
      co_await episode_on(clock, c, hash, id, arm, *spec, env_seed, harness_env, hooks, remote, stream_path, cancel);
  co_await env.close();  // best effort: a dead service has no session to close
  co_return record;
}

/// One episode of one arm on the in-process tabletop world.
template <class Clock>
task<result<EpisodeRecord>> tabletop_episode(Clock& clock, const EvalConfig& c, const std::string& hash,
                                             const EpisodeId& id, Arm arm, asio::thread_pool& physics,
                                             RemoteShared* remote, std::string stream_path, InFlight* cancel) {
  if (c.world.kind == "remote") co_return co_await remote_episode(clock, c, hash, id, arm, remote, stream_path, cancel);
  auto spec = sim::find_task(id.task);
  if (!spec) co_return unexpected{spec.error_value()};
  const std::uint64_t env_seed = sim::environment_seed(id.seed, id.episode);
  sim::WorldOptions world_options;
  world_options.image_px = c.world.image_px;
  world_options.render = supervised(arm) || c.policy.kind != "scripted";  // a policy server sees the cameras
  auto created =
      co_await offload(physics, clock, [&] { return sim::TabletopWorld::create(*spec, env_seed, world_options); });
  if (!created) co_return unexpected{created.error_value()};
  sim::TabletopWorld& world = **created;
  sim::EnvOptions env_options;
  env_options.record_frames = supervised(arm) || c.policy.kind != "scripted";
  sim::TabletopEnv<Clock> env(world, clock, physics, env_options);
  sim::TabletopOracle oracle(world);
  WorldHooks hooks;
  hooks.policy_truth = sim::ScriptedTabletopPolicy::in_process(world);
  hooks.detector_truth = [&world, &clock, &physics]() -> task<result<sim::TabletopTruth>> {
    co_return co_await offload(physics, clock, [&world] { return sim::truth_of(world); });
  };
  hooks.succeeded = [&oracle] { return oracle.task_succeeded(); };
  hooks.final_success = [&oracle, &clock, &physics]() -> task<result<bool>> {
    co_return co_await offload(physics, clock, [&oracle] { return oracle.task_succeeded(); });
  };
  hooks.limits = sim::executor_limits(*spec);
  for (const char* camera : sim::TabletopWorld::cameras)
    hooks.cameras.push_back(CameraInfo{camera, c.world.image_px, c.world.image_px});
  auto record = co_await episode_on(clock, c, hash, id, arm, *spec, env_seed, env, hooks, remote, stream_path, cancel);
  // The world (its GL context) goes away on its own thread.
  co_await offload(physics, clock, [&] { created->reset(); });
  co_return record;
}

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
    if (record.line.infra_failure) ++infra_failures_;
    if (options_.progress != nullptr) options_.progress->finished(record.line);
    return {};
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

/// Where an episode's trace streams while it runs ("" when traces are not written).
std::string stream_path(const EvalConfig& c, const RunOptions& o, const WorkItem& item) {
  return o.write_traces ? c.run.out + "/" + trace_name(item.id, item.arm) + ".partial" : std::string();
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
      auto record = run_to_completion(clock, tabletop_episode(clock, c, hash, work[i].id, work[i].arm, physics, nullptr,
                                                              stream_path(c, options, work[i]), &halt.in_flight));
      const bool cancelled = record && *record && was_cancelled(**record);
      if (cancelled) ++halt.episodes_cancelled;
      result<void> written = record && *record && !cancelled ? sink.write(**record) : result<void>{};
      const error* problem = !record    ? &record.error_value()
                             : !*record ? &record->error_value()
                             : !written ? &written.error_value()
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
  return {};
}

// Lanes as coroutines on one io_context in real time, sharing one HTTP client and replica pool (VLM servers).
result<void> run_real(const EvalConfig& c, const std::string& hash, const std::vector<WorkItem>& work, Sink& sink,
                      const RunOptions& options, Halt& halt) {
  std::optional<vlm::ReplicaPool> replicas;
  std::string key;
  if (c.supervisor.kind == "vlm") {
    auto pool = vlm::ReplicaPool::parse(fmt::format("{}", fmt::join(c.supervisor.vlm.urls, ",")));
    if (!pool) return fail(errc::invalid_input, "supervisor.urls: " + pool.error_value().message);
    replicas.emplace(std::move(*pool));
    auto loaded = api_key(c.supervisor.vlm);
    if (!loaded) return unexpected{loaded.error_value()};
    key = std::move(*loaded);
  }
  auto policy_key = policy_api_key(c.policy);
  if (!policy_key) return unexpected{policy_key.error_value()};
  asio::io_context context;
  RealClock clock(context);
  vlm::HttpOptions http_options;
  http_options.stall_after = from_seconds(c.supervisor.vlm.stall_s);
  vlm::HttpClient http(context.get_executor(), http_options);
  asio::thread_pool encoder(2);
  RemoteShared shared{http, replicas ? &*replicas : nullptr, key, encoder, *policy_key};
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
        auto record =
            co_await tabletop_episode(clock, c, hash, item.id, item.arm, *physics[static_cast<std::size_t>(l)], &shared,
                                      stream_path(c, options, item), &halt.in_flight);
        const bool cancelled = record && was_cancelled(*record);
        if (cancelled) ++halt.episodes_cancelled;
        result<void> written = record && !cancelled ? sink.write(*record) : result<void>{};
        const error* problem = !record ? &record.error_value() : !written ? &written.error_value() : nullptr;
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
  return {};
}

}  // namespace detail

using namespace detail;

std::string task_family(const std::string& task) {
  auto spec = sim::find_task(task);
  if (spec && spec->arms == 2) return "bimanual";
  return spec && spec->kind == sim::TaskKind::pick_place ? "pick-and-place" : "mechanism";
}

const std::vector<std::string>& task_families() {
  static const std::vector<std::string> order{"pick-and-place", "mechanism", "bimanual"};
  return order;
}

/// A simulator service's /v1/info, fetched before any episode.
result<simservice::WorldInfo> service_info(const EvalConfig& c) {
  asio::io_context context;
  RealClock clock(context);
  vlm::HttpClient http(context.get_executor());
  auto info = run_to_completion(clock, simservice::fetch_info(http, clock, c.world.url, std::chrono::seconds(30)));
  if (!info || !*info)
    return fail(
        errc::unavailable,
        fmt::format("the simulator service does not answer:\n  {}: {}", vlm::redact_url(c.world.url),
                    printable_excerpt(!info ? info.error_value().message : (*info).error_value().message, 300)));
  return std::move(*info);
}

result<void> check_tasks(const EvalConfig& c, const std::vector<EpisodeId>& set) {
  if (c.world.kind != "remote") {
    for (const auto& id : set)
      if (auto spec = sim::find_task(id.task); !spec) return unexpected{spec.error_value()};
    return {};
  }
  auto info = service_info(c);
  if (!info) return unexpected{info.error_value()};
  for (const auto& id : set)
    if (std::none_of(info->tasks.begin(), info->tasks.end(), [&](const auto& t) { return t.id == id.task; }))
      return fail(errc::invalid_input,
                  fmt::format("the simulator service ({}) has no task \"{}\"", info->simulator, id.task));
  if (c.policy.kind == "scripted") {  // the stand-in reads the embedded world's privileged state
    if (!info->truth)
      return fail(errc::invalid_input,
                  fmt::format("policy.kind = \"scripted\" needs the embedded world's privileged state, which the "
                              "simulator service ({}) does not serve: use `spotter serve-world`, or a policy server",
                              info->simulator));
    for (const auto& id : set)
      if (auto spec = sim::find_task(id.task); !spec) return unexpected{spec.error_value()};
  }
  if (info->truth)
    for (const auto& camera : info->cameras)
      if (camera.width != c.world.image_px || camera.height != c.world.image_px)
        return fail(errc::invalid_input,
                    fmt::format("the served world renders {} at {}x{} px, world.image_px is {}: "
                                "start `spotter serve-world --image-px {}`",
                                camera.name, camera.width, camera.height, c.world.image_px, c.world.image_px));
  return {};
}

/// The simulator service answers on both ports: /v1/info, and the oracle port with a JSON error for no session.
result<void> world_preflight(const EvalConfig& c) {
  if (c.world.kind != "remote") return {};
  if (auto info = service_info(c); !info) return unexpected{info.error_value()};
  asio::io_context context;
  RealClock clock(context);
  vlm::HttpClient http(context.get_executor());
  vlm::HttpRequest request;
  request.method = "GET";
  request.url = c.world.oracle_url + "/v1/sessions/preflight/success";
  request.timeout = std::chrono::seconds(30);
  auto response = run_to_completion(clock, http.send(request));
  std::string problem;
  if (!response || !*response)
    problem = !response ? response.error_value().message : (*response).error_value().message;
  else if ((**response).status != 404 || (**response).body.find("unknown_session") == std::string::npos)
    problem = fmt::format("HTTP {} where the oracle port answers 404 unknown_session", (**response).status);
  if (!problem.empty())
    return fail(errc::unavailable, fmt::format("the simulator service's oracle port does not answer:\n  {}: {}",
                                               vlm::redact_url(c.world.oracle_url), printable_excerpt(problem, 300)));
  return {};
}

result<std::vector<EpisodeId>> load_set(const EvalConfig& config, const std::string& name) {
  const bool builtin = name == "builtin:tabletop-full" || name == "builtin:tabletop-quick";
  std::vector<std::string> tasks;
  if (builtin && config.world.kind == "remote") {
    // The built-in sets are every task of the world the config names: a service's own list (`spotter serve-world`
    // serves the one-arm tasks only), so that a shipped config runs against what it names.
    auto info = service_info(config);
    if (!info) return unexpected{info.error_value()};
    for (const auto& t : info->tasks) tasks.push_back(t.id);
  } else {
    for (const auto& t : sim::builtin_tasks()) tasks.push_back(t.id);
  }
  if (name == "builtin:tabletop-full") return grid_set(tasks, 500, 16);
  if (name == "builtin:tabletop-quick") return grid_set(tasks, 500, 2);
  if (name.rfind("builtin:", 0) == 0)
    return fail(
        errc::invalid_input,
        fmt::format("unknown built-in set \"{}\" (known: builtin:tabletop-quick, builtin:tabletop-full)", name));
  auto text = io::read_text(name, 16u << 20);
  if (!text) return unexpected{text.error_value()};
  (void)config;
  const bool remote = config.world.kind == "remote";  // the service's tasks are checked against its /v1/info
  return parse_episode_set(*text, name, [remote](std::string_view task) -> result<void> {
    if (remote) return {};
    if (auto spec = sim::find_task(task); !spec) return unexpected{spec.error_value()};
    return {};
  });
}

/// The policy server answers: GET /health (http-npz), or a connection with its metadata frame (openpi).
result<void> policy_preflight(const EvalConfig& c) {
  if (c.policy.kind == "scripted") return {};
  auto key = policy_api_key(c.policy);
  if (!key) return unexpected{key.error_value()};
  asio::io_context context;
  RealClock clock(context);
  result<void> answered;
  if (c.policy.kind == "http-npz") {
    vlm::HttpClient http(context.get_executor());
    policy::HttpNpzOptions o;
    o.base_url = c.policy.url;
    o.timeout = std::chrono::seconds(30);
    policy::HttpNpzPolicy<RealClock> client(http, clock, o);
    auto outcome = run_to_completion(clock, client.health());
    answered = !outcome ? result<void>(unexpected{outcome.error_value()}) : *outcome;
  } else {
    policy::OpenpiOptions o;
    o.url = c.policy.url;
    o.api_key = *key;
    o.connect_timeout = std::chrono::seconds(30);
    policy::OpenpiPolicy client(clock, o);
    auto connect = [&]() -> task<result<void>> {
      auto connected = co_await client.connect();
      co_await client.close();
      co_return connected;
    };
    auto outcome = run_to_completion(clock, connect());
    answered = !outcome ? result<void>(unexpected{outcome.error_value()}) : *outcome;
  }
  if (!answered)
    return fail(errc::unavailable,
                fmt::format("the policy server does not answer:\n  {}: {}", vlm::redact_url(c.policy.url),
                            printable_excerpt(answered.error_value().message, 300)));
  return {};
}

result<void> preflight(const EvalConfig& c, std::vector<std::string>* warnings) {
  if (auto ok = policy_preflight(c); !ok) return ok;
  if (auto ok = world_preflight(c); !ok) return ok;
  if (c.supervisor.kind != "vlm") return {};
  const auto& v = c.supervisor.vlm;
  auto key = api_key(v);
  if (!key) return unexpected{key.error_value()};
  // Before any request: the preflight below would already send the key.
  for (const auto& url : v.urls)
    if (auto w = vlm::plain_http_key_warning(url, !key->empty())) {
      if (!v.allow_plain_http_key)
        return fail(errc::invalid_input, fmt::format("the API key would go over plain http to {}: use https, a server "
                                                     "on this machine, or set supervisor.allow_plain_http_key = true",
                                                     vlm::redact_url(url)));
      if (warnings != nullptr) warnings->push_back(std::move(*w));
    }
  asio::io_context context;
  RealClock clock(context);
  vlm::HttpOptions http_options;
  http_options.stall_after = from_seconds(c.supervisor.vlm.stall_s);
  vlm::HttpClient http(context.get_executor(), http_options);
  // The judge through its API; the screener (the judge's model if none is named) through chat completions.
  const std::string screener_model = v.screener_model.empty() ? v.model : v.screener_model;
  std::vector<std::pair<std::string, bool>> models{{v.model, v.api == "responses"}};
  if (v.api == "responses" || screener_model != v.model) models.emplace_back(screener_model, false);
  std::string problems;
  for (const auto& url : v.urls)
    for (const auto& [model, responses] : models) {
      vlm::HttpRequest request;
      request.url = url + (responses ? "/v1/responses" : "/v1/chat/completions");
      request.headers.emplace_back("content-type", "application/json");
      if (!key->empty()) request.headers.emplace_back("authorization", "Bearer " + *key);
      std::string name;
      append_json_string(name, model);
      request.body =
          responses
              ? fmt::format(R"({{"model":{},"input":"Reply with OK.","max_output_tokens":16}})", name)
              : fmt::format(
                    R"({{"model":{},"messages":[{{"role":"user","content":"Reply with OK."}}],"max_tokens":1}})", name);
      request.timeout = std::chrono::seconds(30);
      auto response = run_to_completion(clock, http.send(request));
      std::string problem;
      if (!response || !*response)
        problem = !response ? response.error_value().message : (*response).error_value().message;
      else if ((**response).status < 200 || (**response).status >= 300)
        problem = fmt::format("HTTP {}: {}", (**response).status, vlm::detail::server_message((**response).body));
      if (!problem.empty()) {
        // Never the key, nor credentials or a query in the URL (the transport's message may quote the URL).
        if (!key->empty())
          for (auto at = problem.find(*key); at != std::string::npos; at = problem.find(*key))
            problem.replace(at, key->size(), "***");
        if (const auto at = problem.find(url); at != std::string::npos)
          problem.replace(at, url.size(), vlm::redact_url(url));
        problems += fmt::format("\n  {} (model {}): {}", vlm::redact_url(url), model, printable_excerpt(problem, 300));
      }
    }
  if (!problems.empty()) return fail(errc::unavailable, "a configured server does not answer:" + problems);
  return {};
}

result<RunReport> run_evaluation(const EvalConfig& c, const std::vector<EpisodeId>& set, const RunOptions& options) {
  if (auto ok = check_tasks(c, set); !ok) return unexpected{ok.error_value()};
  for (Arm arm : c.run.arms)  // a config no episode could run with is an error before the first one
    if (auto ok = validate(episode_config(c, arm, "check", "check", 300)); !ok)
      return fail(errc::invalid_input,
                  fmt::format("{}: arm {}: {}", c.source, to_string(arm), ok.error_value().message));
  const std::string hash = config_hash(c);
  Manifest manifest{version_string,          hash,       options.set_name,
                    set_hash(set),           set.size(), options.shard_index,
                    options.shard_count,     c.run.arms, {},
                    config_section_hashes(c)};
  for (const auto& id : set)
    if (std::find(manifest.seeds.begin(), manifest.seeds.end(), id.seed) == manifest.seeds.end())
      manifest.seeds.push_back(id.seed);
  if (auto ok = claim_directory(c.run.out, manifest); !ok) return unexpected{ok.error_value()};
  std::error_code ec;
  if (options.write_traces) std::filesystem::create_directories(c.run.out + "/traces", ec);
  if (ec) return fail(errc::invalid_input, fmt::format("cannot create {}/traces: {}", c.run.out, ec.message()));

  RunReport report;
  report.results_path = c.run.out + "/results.jsonl";
  auto existing = read_results(report.results_path);
  if (!existing) return unexpected{existing.error_value()};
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
  if (!writer) return unexpected{writer.error_value()};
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
  const result<void> ran = work.empty()      ? result<void>{}
                           : remote_parts(c) ? run_real(c, hash, work, sink, options, halt)
                                             : run_virtual(c, hash, work, sink, options, halt);
  report.ran = sink.written();
  report.infra_failures = sink.infra_failures();
  report.cancelled = halt.episodes_cancelled;
  report.deadline_passed = halt.deadline_passed();
  report.interrupted = halt.stopping() && report.ran + report.skipped < report.total;
  if (report.interrupted && options.progress != nullptr) options.progress->stopping();
  if (!ran) report.failure = ran.error_value();
  return report;
}

}  // namespace spotter::eval
