// One episode of one arm: the world the config names, the policy and the supervisor from their factories, the
// baselines' stand-ins on their arms, the trace streamed as it runs, the result line.
#include "episode.hpp"

#include <fmt/format.h>
#include <fmt/ranges.h>

#include <fcntl.h>
#include <unistd.h>

#include <asio/bind_cancellation_slot.hpp>
#include <asio/cancellation_signal.hpp>
#include <asio/co_spawn.hpp>
#include <asio/post.hpp>
#include <asio/this_coro.hpp>
#include <asio/use_awaitable.hpp>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <memory>
#include <mutex>
#include <optional>

#include "spotter/backends/latency/latency.hpp"
#include "spotter/backends/policy/scripted_tabletop_policy.hpp"
#include "spotter/backends/vlm/chat.hpp"
#include "spotter/backends/vlm/image_encoding.hpp"
#include "spotter/backends/vlm/montage_labels.hpp"
#include "spotter/codec/trace_jsonl.hpp"
#include "spotter/eval/backends.hpp"
#include "spotter/eval/video.hpp"
#include "spotter/io/read_file.hpp"
#include "spotter/primitives/executor.hpp"
#include "spotter/runtime/adapters.hpp"
#include "spotter/runtime/clock.hpp"
#include "spotter/runtime/run.hpp"
#include "spotter/runtime/run_episode.hpp"
#include "spotter/transport/url.hpp"
#include "spotter/version.hpp"
namespace spotter::eval::detail {

result<std::string> configured_key(std::string_view section, const std::string& env, const std::string& file) {
  if (file.empty() && !env.empty()) {
    const char* value = std::getenv(env.c_str());
    if (value == nullptr || *value == '\0')
      return fail(errc::invalid_input, fmt::format("{}.key_env names {}, which is not set", section, env));
  }
  return vlm::load_api_key(env, file);
}
result<std::string> api_key(const VlmSettings& v) { return configured_key("supervisor", v.key_env, v.key_file); }
result<std::string> policy_api_key(const PolicySettings& p) { return configured_key("policy", p.key_env, ""); }

result<void> refuse_plain_http_key(const VlmSettings& v, bool has_key, std::vector<std::string>* warnings) {
  for (const auto& url : v.urls)
    if (auto w = transport::plain_http_key_warning(url, has_key)) {
      if (!v.allow_plain_http_key)
        return fail(errc::invalid_input, fmt::format("the API key would go over plain http to {}: use https, a server "
                                                     "on this machine, or set supervisor.allow_plain_http_key = true",
                                                     transport::redact_url(url)));
      if (warnings != nullptr) warnings->push_back(std::move(*w));
    }
  return ok();
}

transport::HttpOptions vlm_http_options(const VlmSettings& v) {
  transport::HttpOptions o;
  o.stall_after = from_seconds(v.stall_s);
  return o;
}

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
  OracleDetector(const sim::TaskSpec& task, policy::ScriptedTabletopPolicy::TruthSource truth)
      : task_(task), truth_(std::move(truth)) {}
  task<result<Screening>> screen(const Window&, const EpisodeView&) {
    result<policy::TabletopTruth> truth = co_await truth_();
    if (!truth) co_return unexpected{truth.error()};
    // The arm that carries the task's object: the right one (arm 1) on the bimanual task.
    const policy::TabletopTruth carrier = truth->seen_by(task_.arms == 2 ? 1 : 0);
    const bool failed =
        task_.kind == sim::TaskKind::pick_place && carrier.gripper_command > 0 && !carrier.holds(task_.object);
    Screening s;
    s.risk = failed ? 9 : 0;
    s.reason = failed ? "ground truth: the gripper closed without the object" : "ground truth: no failure";
    co_return s;
  }

 private:
  const sim::TaskSpec& task_;
  policy::ScriptedTabletopPolicy::TruthSource truth_;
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
  l.seams = r.seams;
  l.seam_wait_s = r.summary.seam_wait_s;
  l.chunks_discarded = r.summary.chunks_discarded;
  l.speculative_calls = r.summary.speculative_calls;
  l.speculative_used = r.summary.speculative_used;
  l.spotter = version_string;
  l.config = config_hash;
  return l;
}

/// Whether an episode was cut short by a server's transport (a simulator service or a policy server that went
/// away or timed out) rather than by the policy or the world. A VLM server's failures never end an episode (a
/// screening that fails counts as a flag, a judge that fails hands back): they are in the trace's attempts.
bool infrastructure_failure(const EvalConfig& c, const EpisodeResult& r) {
  if (r.end_reason != EndReason::policy_failure && r.end_reason != EndReason::env_failure) return false;
  const bool remote = c.world.kind == WorldKind::remote || c.policy.kind != PolicyKind::scripted;
  const bool transport = r.end_detail.find("failed: unavailable: ") != std::string::npos ||
                         r.end_detail.find("failed: timeout: ") != std::string::npos;
  return remote && transport;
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

/// The 1-shot example of an episode whose context asks for one: the bank's best approved exemplar for its policy
/// and task (spotter/lessons/exemplar.hpp says the order); none otherwise.
std::shared_ptr<const lessons::Exemplar> one_shot_example(const EvalConfig& c, const EpisodeConfig& config,
                                                          const sim::TaskSpec& spec) {
  if (!config.context.one_shot_example || !c.supervisor.bank) return nullptr;
  const lessons::Exemplar* e =
      lessons::select_exemplar(*c.supervisor.bank, to_string(c.policy.kind), spec.id, spec.instruction);
  // (aliasing the bank, which outlives the run)
  return e == nullptr ? nullptr : std::shared_ptr<const lessons::Exemplar>(c.supervisor.bank, e);
}

/// Learning only: what an earlier attempt at this episode did ("" in an evaluation).
std::string earlier_attempt(const EvalConfig& c, const EpisodeId& id) {
  if (!c.supervisor.earlier_attempts) return "";
  const auto found = c.supervisor.earlier_attempts->find(id.name());
  return found == c.supervisor.earlier_attempts->end() ? "" : found->second;
}

/// Keeps what the judge is shown: each decision call's window as the montage a VLM reads, a JPEG beside the trace
/// (TRACE.judge-N.jpg, N counting the calls: the trace's N-th judge_call), for the report.
class KeepsMontages final : public AnyJudge {
 public:
  /// `prefix`: where the JPEGs go (empty: none); `view`: the video's strip (null: no video).
  KeepsMontages(AnyJudge& inner, std::string prefix, MontageLayout layout, JudgeView* view)
      : inner_(inner), prefix_(std::move(prefix)), layout_(std::move(layout)), view_(view) {}
  task<result<Decision>> decide(const JudgeInput& input) override {
    const int call = keep(input.window);  // before the call: what it was shown, whatever it answers
    auto decision = co_await inner_.decide(input);
    if (view_ != nullptr)
      view_->caption(decision ? fmt::format("judge {}: {}{}{}", call, to_string(decision->verdict),
                                            decision->diagnosis.empty() ? "" : " - ", decision->diagnosis)
                              : fmt::format("judge {}: no answer", call));
    co_return decision;
  }
  task<result<Review>> review(const ReviewInput& input) override {
    auto review = co_await inner_.review(input);
    if (view_ != nullptr && review) view_->caption(fmt::format("review: {}", to_string(review->verdict)));
    co_return review;
  }

 private:
  int keep(const Window& window) {
    const int call = ++calls_;
    if (window.empty()) return call;
    Montage montage = build_montage(window.chunks, layout_);
    vlm::draw_labels(montage);
    if (view_ != nullptr) view_->show(montage.image, fmt::format("judge {}: looking", call));
    if (prefix_.empty()) return call;
    // A montage that cannot be written is missing from the report, which says so; the episode goes on.
    if (auto jpeg = vlm::encode(montage.image, vlm::ImageFormat::jpeg, 80))
      if (std::FILE* f = std::fopen(fmt::format("{}.judge-{}.jpg", prefix_, call).c_str(), "wb")) {
        std::fwrite(jpeg->data(), 1, jpeg->size(), f);
        std::fclose(f);
      }
    return call;
  }
  AnyJudge& inner_;
  std::string prefix_;
  MontageLayout layout_;
  JudgeView* view_;
  int calls_ = 0;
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

/// One episode of one arm on `world`, on `clock` (a VirtualClock, or a RealClock with VLM or policy servers).
template <class Clock>
task<result<EpisodeRecord>> episode_on(Clock& clock, const EvalConfig& c, const std::string& hash, const EpisodeId& id,
                                       Arm arm, WorldBackend& world, const Services& services,
                                       const EpisodeFiles& files, InFlight* cancel) {
  const std::string& stream_path = files.trace_stream;
  const sim::TaskSpec& spec = world.spec;
  const std::uint64_t env_seed = world.env_seed;
  const WorldHooks& hooks = world.hooks;
  AnyCartesianEnvironment& env = world.env();
  const latency::Profile profile = make_latency_profile(c.latency);
  const EpisodeConfig config = episode_config(c, arm, spec.id, spec.instruction, spec.official_steps);
  auto done = [&] { return hooks.succeeded(); };

  EpisodeRecord record;
  const PolicyRequest policy_request{.task = spec,
                                     .env_seed = env_seed,
                                     .session = fmt::format("{}-{}", id.name(), to_string(arm)),
                                     .preset = preset_of(c.episode.policy),
                                     .chunk_steps = config.chunk_steps,
                                     .truth = hooks.policy_truth,
                                     .trace = record.trace,
                                     .overlap = config.overlap.enabled};
  auto made = make_policy(c.policy, clock, policy_request, services);
  if (!made) co_return unexpected{made.error()};
  std::unique_ptr<PolicyBackend> chosen = std::move(*made);
  latency::DelayedPolicy policy(*chosen, clock, profile.inference, env_seed + 1);
  std::optional<TraceStream> stream;
  if (!stream_path.empty()) {
    stream.emplace(stream_path, id.name());
    record.trace.on_record([&stream](const Trace& trace) { (*stream)(trace); });
  }
  // The video: the left camera every 2 steps (10 frames a second at 20 Hz), encoded on the world's thread.
  struct Filming {
    std::unique_ptr<VideoWriter> writer;
    std::string path, problem;
    JudgeView view;  // under the camera: the judge's latest montage and what it said
  } film;
  film.view.caption(!supervised(arm)                                         ? "the policy alone"
                    : arm == Arm::screener_retry || arm == Arm::oracle_retry ? "fixed retries, no judge"
                                                                             : "no judge call yet");
  if (!files.video_dir.empty()) {
    std::error_code ignored;  // (a directory that cannot be made fails the open, which says so)
    std::filesystem::create_directories(files.video_dir, ignored);
    film.path =
        fmt::format("{}/{}_{}_{}_{}.partial.mp4", files.video_dir, id.task, id.seed, id.episode, to_string(arm));
    auto filming = world.film(
        [&film](const Image& frame) {
          if (!film.problem.empty()) return;
          const auto [montage, caption] = film.view.now();
          const Image composed = compose_frame(frame, montage, caption);
          if (!film.writer) {
            auto opened = VideoWriter::open(film.path, composed.width, composed.height, 10);
            if (!opened) {
              film.problem = opened.error().message;
              return;
            }
            film.writer = std::move(*opened);
          }
          if (auto added = film.writer->add(composed); !added) film.problem = added.error().message;
        },
        2);
    if (!filming) film.problem = filming.error().message;
  }
  result<EpisodeResult> outcome = fail(errc::adapter_failure, "not run");
  const Robot robot{.env = env, .policy = policy};
  if (!supervised(arm)) {
    auto episode = run_episode(clock, robot, done, config, record.trace);
    outcome = co_await cancellable(std::move(episode), cancel);
  } else {
    // The configured screener and judge; the baselines' stand-ins replace them on their arms.
    // Named locals, not braced temporaries in the call: g++ 12 fails on those inside a coroutine.
    SupervisorRequest supervisor_request{.env_seed = env_seed,
                                         .session = id.name() + " " + std::string(to_string(arm)),
                                         .context = config.context,
                                         .layout = {},
                                         .cameras = hooks.cameras,
                                         .workspace = hooks.limits.workspace,
                                         .trace = record.trace,
                                         .instruction = spec.instruction,
                                         .lessons = arm == Arm::spotter_no_lessons ? nullptr : c.supervisor.library,
                                         .choices = c.supervisor.choices,
                                         .exemplar = one_shot_example(c, config, spec),
                                         .earlier_attempt = earlier_attempt(c, id)};
    if (c.supervisor.kind == SupervisorKind::vlm) supervisor_request.layout = world.vlm_layout();
    auto supervisor = make_supervisor(c.supervisor, clock, supervisor_request, services);
    if (supervisor) {
      AnyScreener* screener = &(*supervisor)->screener();
      AnyJudge* judge = &(*supervisor)->judge();
      FixedRetryJudge fixed_retry;
      JudgeRef<FixedRetryJudge> fixed_retry_ref(fixed_retry);
      OracleDetector oracle_detector(spec, hooks.detector_truth);
      ScreenerRef<OracleDetector> oracle_detector_ref(oracle_detector);
      if (arm == Arm::screener_retry || arm == Arm::oracle_retry) judge = &fixed_retry_ref;
      if (arm == Arm::oracle_retry) screener = &oracle_detector_ref;
      latency::DelayedScreener delayed_screener(*screener, clock, profile.screener, env_seed + 2);
      latency::DelayedJudge delayed_judge(*judge, clock, profile.judge, profile.review, env_seed + 3);
      JudgeRef<latency::DelayedJudge<AnyJudge, Clock>> delayed_judge_ref(delayed_judge);
      AnyJudge* supervising = &delayed_judge_ref;
      // Montages beside the trace, for a judge that looks (not the fixed retries); outside the judge's modelled
      // latency, so that each call's montage is kept as its judge_call span begins, in the trace's order.
      const std::string trace_stem = stream_path.substr(0, stream_path.rfind(".jsonl.partial"));
      KeepsMontages keeping(delayed_judge_ref, trace_stem, world.vlm_layout(),
                            files.video_dir.empty() ? nullptr : &film.view);
      if ((!stream_path.empty() || !files.video_dir.empty()) && judge != &fixed_retry_ref) supervising = &keeping;
      PrimitiveExecutor<AnyCartesianEnvironment> executor(env, hooks.limits);
      auto episode =
          run_episode(clock, robot, Supervision{delayed_screener, *supervising, executor}, done, config, record.trace);
      outcome = co_await cancellable(std::move(episode), cancel);
    } else {
      outcome = unexpected{supervisor.error()};  // the policy is closed and the trace flushed all the same
    }
  }
  co_await chosen->close();
  if (!files.video_dir.empty()) (void)world.film({}, 1);  // nothing films after the episode
  if (film.writer)
    if (auto done = film.writer->finish(); !done && film.problem.empty()) film.problem = done.error().message;
  if (stream) {
    (*stream)(record.trace);
    record.trace.on_record(nullptr);  // the stream ends with this frame; the record outlives it
  }
  if (!outcome) co_return unexpected{outcome.error()};
  // A server that went away cannot be asked for the outcome either: the line says so, and the rerun will ask. A
  // cancelled episode's line is never written (the same command runs it again): nothing to ask.
  const bool infra = infrastructure_failure(c, *outcome);
  result<bool> success = false;
  if (!infra && outcome->end_reason != EndReason::cancelled) success = co_await hooks.final_success();
  if (!success) co_return unexpected{success.error()};
  record.line = line_of(id, arm, *success, *outcome, record.trace, hash);
  record.line.infra_failure = infra;
  record.video_problem = film.problem;
  if (film.writer && film.problem.empty()) {  // named as LeRobot's are, by what happened: task, episode, outcome
    const std::string name = fmt::format("videos/{}_{}_{}_{}_{}.mp4", id.task, id.seed, id.episode, to_string(arm),
                                         *success ? "success" : "failure");
    std::error_code ec;
    std::filesystem::rename(film.path, std::filesystem::path(files.video_dir).parent_path() / name, ec);
    if (ec)
      record.video_problem = fmt::format("cannot name {}: {}", film.path, ec.message());
    else
      record.line.video = name;
  }
  co_return record;
}

/// One episode of one arm on the world the config names.
template <class Clock>
task<result<EpisodeRecord>> one_episode(Clock& clock, const EvalConfig& c, const std::string& hash, const EpisodeId& id,
                                        Arm arm, asio::thread_pool& physics, const Services& services,
                                        EpisodeFiles files, InFlight* cancel) {
  WorldRequest request;
  request.task = id.task;
  request.seed = id.seed;
  request.episode = id.episode;
  // A policy server sees the cameras, and a video films one.
  request.cameras = supervised(arm) || c.policy.kind != PolicyKind::scripted || !files.video_dir.empty();
  request.physics = &physics;
  // A service that cannot be reached before the episode starts stops the run (no line: resume runs it later); one
  // that fails during the episode ends that episode with env_failure.
  auto world = co_await make_world(c.world, clock, std::move(request), services);
  if (!world) co_return unexpected{world.error()};
  auto record = co_await episode_on(clock, c, hash, id, arm, **world, services, files, cancel);
  co_await (*world)->close();
  co_return record;
}

template task<result<EpisodeRecord>> one_episode(VirtualClock&, const EvalConfig&, const std::string&, const EpisodeId&,
                                                 Arm, asio::thread_pool&, const Services&, EpisodeFiles, InFlight*);
template task<result<EpisodeRecord>> one_episode(RealClock&, const EvalConfig&, const std::string&, const EpisodeId&,
                                                 Arm, asio::thread_pool&, const Services&, EpisodeFiles, InFlight*);

}  // namespace spotter::eval::detail
