// Correction by resampling and the ranking of candidates, on the embedded world or on `spotter serve-world`: the
// policy alone until the oracle's first failed grasp (or a state the ranking saves), then the world and the policy
// restored to that state and the policy asked again with new seeds.
#include "spotter/eval/experiments.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <memory>
#include <optional>
#include <random>
#include <set>
#include <utility>

#include "episode.hpp"
#include "json_fields.hpp"
#include "sampling_policy.hpp"
#include "spotter/backends/heuristic/colour_perception.hpp"
#include "spotter/backends/heuristic/evidence.hpp"
#include "spotter/backends/policy/scripted_tabletop_policy.hpp"
#include "spotter/backends/sim/tabletop_world.hpp"
#include "spotter/backends/simservice/remote_env.hpp"
#include "spotter/codec/fnv1a.hpp"
#include "spotter/codec/json.hpp"
#include "spotter/codec/json_escape.hpp"
#include "spotter/eval/results.hpp"
#include "spotter/io/read_file.hpp"
#include "spotter/primitives/back_projection.hpp"
#include "spotter/runtime/clock.hpp"
#include "spotter/runtime/run.hpp"
#include "spotter/transport/url.hpp"
#include "spotter/version.hpp"

namespace spotter::eval {

bool grasp_attempted(const ChunkGrasp& g, double near_m) {
  return g.closest_m <= near_m && g.aperture_change_mm >= 8.0;
}

bool grasp_failed(const ChunkGrasp& g, double near_m) {
  // "Not held at the end, or held at the middle and dropped by the end": both leave it not held at the end.
  return grasp_attempted(g, near_m) && !g.held_at_end && !g.task_done;
}

bool GraspOracle::failed_after(const ChunkGrasp& g) {
  const bool attempted = pending || grasp_attempted(g, near_m);
  if (!attempted || g.held_at_end || g.task_done) {
    pending = false;
    return false;
  }
  if (g.fingers_moving && !pending) {  // still closing: the next chunk's end decides
    pending = true;
    return false;
  }
  pending = false;
  return true;
}

bool CorrectionLine::corrected() const noexcept {
  return std::any_of(attempts.begin(), attempts.end(), [](const CorrectionAttempt& a) { return a.lifted; });
}

namespace {

constexpr double lift_m = 0.05;                     // "lifted": held and this much above where it rested
constexpr std::int64_t max_service_snapshots = 64;  // what spotter serve-world keeps per session

/// The left camera at a state, for the scorers that look.
struct LeftView {
  Image rgb;
  DepthImage depth;
  CameraModel camera;
};

/// What the harness reads of a world after each step: every arm, and the task's object and whether the arm it is
/// for holds it (privileged: the oracle's).
struct Seen {
  std::vector<ArmState> arms;
  std::vector<double> gripper_commands;  // per arm, -1 open ... +1 closed
  Eigen::Vector3d object = Eigen::Vector3d::Zero();
  bool held = false;
};

Seen seen_in(const policy::TabletopTruth& t, int arms, int carrier, const std::string& object) {
  Seen seen;
  for (int a = 0; a < arms; ++a) {
    seen.arms.push_back(a == 0 ? t.arm : t.other_arms.at(static_cast<std::size_t>(a - 1)));
    seen.gripper_commands.push_back(a == 0 ? t.gripper_command
                                           : t.other_gripper_commands.at(static_cast<std::size_t>(a - 1)));
  }
  const std::size_t i = policy::TabletopTruth::index(object);
  seen.object = t.object(object);
  seen.held = carrier == 0 ? t.held[i] : t.other_held.at(static_cast<std::size_t>(carrier - 1))[i];
  return seen;
}

/// What the experiments do to a world and read of it, a control step at a time: the embedded world in-process, or
/// a session of a simulator service through its protocol, with its oracle port for the privileged reads (which
/// only the harness and the scripted stand-in make).
class ExperimentWorld {
 public:
  virtual ~ExperimentWorld() = default;
  virtual result<void> step(const Eigen::VectorXd& row) = 0;  // every arm's 7 columns
  virtual result<std::string> snapshot() = 0;
  virtual result<void> restore(const std::string& snapshot) = 0;
  virtual const Seen& seen() const = 0;                    // as of the last step or restore
  virtual const policy::TabletopTruth& truth() const = 0;  // likewise: the stand-in's (a world that serves it)
  virtual bool task_succeeded() const = 0;                 // likewise
  virtual std::int64_t steps() const = 0;
  virtual int arm_count() const = 0;
  virtual result<LeftView> left_view() = 0;
  virtual result<Image> left_image() = 0;     // the left camera's image alone
  virtual result<Observation> observe() = 0;  // every camera and arm, as a policy server is sent them
};

class EmbeddedWorld final : public ExperimentWorld {
 public:
  EmbeddedWorld(std::unique_ptr<sim::TabletopWorld> world, int carrier, std::string object)
      : world_(std::move(world)), carrier_(carrier), object_(std::move(object)) {
    read();
  }
  result<void> step(const Eigen::VectorXd& row) override {
    world_->step_arms(row);
    read();
    return ok();
  }
  result<std::string> snapshot() override {
    states_.push_back(world_->snapshot());
    return std::to_string(states_.size() - 1);
  }
  result<void> restore(const std::string& snapshot) override {
    world_->restore(states_.at(std::stoul(snapshot)));
    read();
    return ok();
  }
  const Seen& seen() const override { return seen_; }
  const policy::TabletopTruth& truth() const override { return truth_; }
  bool task_succeeded() const override { return world_->task_succeeded(); }
  std::int64_t steps() const override { return world_->steps(); }
  int arm_count() const override { return world_->arm_count(); }
  result<LeftView> left_view() override {
    auto rendered = world_->render("left");
    if (!rendered) return unexpected{rendered.error()};
    auto model = world_->camera_model("left");
    if (!model) return unexpected{model.error()};
    return LeftView{std::move(rendered->rgb), std::move(rendered->depth), *model};
  }
  result<Image> left_image() override {
    auto rendered = world_->render("left");
    if (!rendered) return unexpected{rendered.error()};
    return std::move(rendered->rgb);
  }
  result<Observation> observe() override {
    Observation o;
    o.step = world_->steps();
    for (int a = 0; a < world_->arm_count(); ++a) o.arms.push_back(world_->arm(a));
    for (const std::string& camera : world_->camera_names()) {
      auto view = world_->render(camera);
      if (!view) return unexpected{view.error()};
      o.images.push_back(NamedImage{camera, std::move(view->rgb)});
    }
    return o;
  }

 private:
  void read() {
    truth_ = policy::truth_of(*world_);
    seen_ = seen_in(truth_, world_->arm_count(), carrier_, object_);
  }

  std::unique_ptr<sim::TabletopWorld> world_;
  int carrier_;
  std::string object_;
  std::vector<std::vector<double>> states_;  // the episode's snapshots
  policy::TabletopTruth truth_;
  Seen seen_;
};

/// A session of a simulator service, each control step one request, then the oracle port's reads: the stand-in's
/// state (`spotter serve-world`'s truth), or the task object's grasp (any service that serves it), and success.
class ServiceWorld final : public ExperimentWorld {
 public:
  /// The service's info: what it simulates, and whether its oracle port serves what the experiments read.
  static result<std::unique_ptr<ServiceWorld>> connect(const WorldSettings& w, bool stand_in) {
    auto made = std::unique_ptr<ServiceWorld>(new ServiceWorld(w));
    auto info = made->run(simservice::fetch_info(made->http_, made->clock_, w.url, from_seconds(w.timeout_s)));
    if (!info) return unexpected{info.error()};
    const std::string service = transport::redact_url(w.url);
    if (stand_in && !info->truth)
      return fail(errc::invalid_input,
                  fmt::format("the simulator service at {} does not serve the scripted stand-in's state on its oracle "
                              "port (only `spotter serve-world` does): run the stand-in on serve-world, or a policy "
                              "server on this service",
                              service));
    if (!info->truth && !info->grasp)
      return fail(errc::invalid_input,
                  fmt::format("the simulator service at {} serves neither the task object's grasp nor the stand-in's "
                              "state on its oracle port, and the experiments' oracle reads one "
                              "(docs/simulator-protocol.md, `grasp`)",
                              service));
    if (info->arms != 1)
      return fail(errc::invalid_input, fmt::format("the simulator service at {} has {} arms; the experiments drive one",
                                                   service, info->arms));
    made->info_ = std::move(*info);
    made->use_truth_ = stand_in || !made->info_.grasp;
    return made;
  }
  /// The task as the service runs it (the evaluation's rule), and the object it lists for it.
  result<sim::TaskSpec> task_spec(const std::string& id) const {
    auto spec = detail::remote_task(info_, id);
    if (spec && spec->object.empty())
      for (const auto& t : info_.tasks)
        if (t.id == id) spec->object = t.object;
    return spec;
  }
  /// Opens the episode's session (rendering when `render`); the oracle watches `object` in arm 0's hand.
  /// `scorer_images`: a scorer reads the left camera, which must then be the config's size, as embedded (a policy
  /// server's client resizes what it sends).
  result<void> open(const WorldSettings& w, const EpisodeId& id, bool render, bool scorer_images, std::string object) {
    if (scorer_images)
      for (const auto& camera : info_.cameras)
        if (camera.width != w.image_px || camera.height != w.image_px)
          return fail(errc::invalid_input,
                      fmt::format("the simulator service's camera {} is {} x {} px, not world.image_px = {}",
                                  camera.name, camera.width, camera.height, w.image_px));
    object_ = std::move(object);
    env_.emplace(http_, clock_, options_, info_);
    oracle_.emplace(http_, clock_, w.oracle_url, env_->session(), options_.timeout);
    if (auto opened = run(env_->open(id.task, id.seed, id.episode, render)); !opened) return opened;
    return refresh();
  }
  ~ServiceWorld() override {
    try {
      if (env_) (void)run(env_->close());  // best effort: the service frees the session's world
    } catch (...) {                        // (a destructor must not throw; the session then times out on the service)
    }
  }
  result<void> step(const Eigen::VectorXd& row) override {
    ActionChunk one;
    one.actions = row.transpose();
    one.execute_steps = 1;
    auto record = run(env_->execute(one));
    if (!record) return unexpected{record.error()};
    steps_ = record->end_step;
    return refresh();
  }
  result<std::string> snapshot() override {
    auto id = run(env_->snapshot());
    if (!id) return unexpected{id.error()};
    snapshot_steps_[*id] = steps_;
    return *id;
  }
  result<void> restore(const std::string& snapshot) override {
    if (auto restored = run(env_->restore(snapshot)); !restored) return unexpected{restored.error()};
    steps_ = snapshot_steps_.at(snapshot);
    return refresh();
  }
  const Seen& seen() const override { return seen_; }
  const policy::TabletopTruth& truth() const override { return truth_; }
  bool task_succeeded() const override { return succeeded_; }
  std::int64_t steps() const override { return steps_; }
  int arm_count() const override { return 1; }  // the protocol drives one arm
  result<LeftView> left_view() override {
    auto image = left_image();
    if (!image) return unexpected{image.error()};
    auto depth = run(env_->depth("left"));
    if (!depth) return unexpected{depth.error()};
    auto model = env_->camera_model("left");
    if (!model) return unexpected{model.error()};
    return LeftView{std::move(*image), std::move(*depth), *model};
  }
  result<Image> left_image() override {
    auto seen = observe();
    if (!seen) return unexpected{seen.error()};
    const Image* image = seen->image("left");
    if (image == nullptr) return fail(errc::invalid_reply, "simulator service, observe: no image of camera \"left\"");
    return *image;
  }
  result<Observation> observe() override {
    env_->set_record_frames(true);
    auto seen = run(env_->observe());
    env_->set_record_frames(false);
    return seen;
  }

 private:
  explicit ServiceWorld(const WorldSettings& w) : clock_(context_), http_(context_.get_executor()) {
    options_.url = w.url;
    options_.timeout = from_seconds(w.timeout_s);
    options_.record_frames = false;    // images only where a scorer looks (left_view)
    options_.pace_robot_time = false;  // an experiment runs as fast as the service does
  }
  template <class T>
  result<T> run(task<result<T>> work) {
    auto done = run_to_completion(clock_, std::move(work));
    if (!done) return unexpected{done.error()};
    return std::move(*done);
  }
  result<void> refresh() {
    if (use_truth_) {
      auto truth = run(oracle_->truth());
      if (!truth) return unexpected{truth.error()};
      truth_ = std::move(*truth);
      seen_ = seen_in(truth_, 1, 0, object_);
    } else {
      auto grasp = run(oracle_->grasp(1));
      if (!grasp) return unexpected{grasp.error()};
      if (grasp->object != object_)
        return fail(errc::invalid_reply, fmt::format("simulator service, grasp: the reply is about \"{}\", the task's "
                                                     "object is \"{}\"",
                                                     printable_excerpt(grasp->object, 60), object_));
      seen_ = Seen{};
      for (const auto& arm : grasp->arms) {
        seen_.arms.push_back(arm.state);
        seen_.gripper_commands.push_back(arm.gripper_command);
      }
      seen_.object = grasp->position;
      seen_.held = grasp->held;
    }
    auto success = run(oracle_->refresh());
    if (!success) return unexpected{success.error()};
    succeeded_ = *success;
    return ok();
  }

  asio::io_context context_;
  RealClock clock_;
  transport::HttpClient http_;
  simservice::RemoteOptions options_;
  std::optional<simservice::RemoteEnv<RealClock>> env_;
  std::optional<simservice::RemoteOracle<RealClock>> oracle_;
  simservice::WorldInfo info_;
  bool use_truth_ = true;  // read the stand-in's state (else the grasp method)
  std::string object_;
  policy::TabletopTruth truth_;
  Seen seen_;
  bool succeeded_ = false;
  std::int64_t steps_ = 0;
  std::map<std::string, std::int64_t> snapshot_steps_;
};

/// The key of a saved state: its task, episode, regime and step, mixed (never the same for two states of a run).
std::uint64_t state_key(const EpisodeId& id, Regime regime, std::int64_t step) {
  const std::uint64_t episode = sim::environment_seed(id.seed, id.episode);
  const auto bits = [](double draw) { return static_cast<std::uint64_t>(draw * 0x1.0p53); };
  return bits(policy::keyed_draw(fnv1a(id.task) ^ episode, static_cast<std::uint64_t>(regime),
                                 static_cast<std::uint64_t>(step)));
}

/// Candidate k's seed at a state.
std::uint64_t candidate_seed(std::uint64_t state, int k) {
  return static_cast<std::uint64_t>(policy::keyed_draw(state, 0xca4d, static_cast<std::uint64_t>(k)) * 0x1.0p53);
}

class ExperimentPolicy;

/// A state's candidates, each with the policy that continues it.
struct Candidates {
  std::vector<ActionChunk> chunks;
  std::vector<std::uint64_t> seeds;
  std::vector<double> values;               // per candidate, where the policy returns them (empty: none)
  std::vector<std::vector<Image>> futures;  // per candidate, where it imagines them (empty: none)
  std::vector<std::unique_ptr<ExperimentPolicy>> continuations;
};

/// The policy an experiment drives from its world's state now: the scripted stand-in (its state copied at a saved
/// state, then reseeded), or a policy server (stateless: its seeds are the harness's).
class ExperimentPolicy {
 public:
  virtual ~ExperimentPolicy() = default;
  virtual std::unique_ptr<ExperimentPolicy> copy() const = 0;
  virtual void reseed(std::uint64_t seed) = 0;
  virtual void extend_instruction(const std::string& words) = 0;  // language feedback (a server only)
  virtual result<ActionChunk> next_chunk() = 0;
  /// `k` candidates from the state now, seeded from `key`; `futures`: ask for the imagined frames.
  virtual result<Candidates> candidates(std::uint64_t key, int k, bool futures) = 0;
  /// What the stand-in had drawn for `arm`'s phase in progress ("missed_grasp", ...); empty for a server.
  virtual std::string drawn_failure(int arm) const = 0;
};

/// The config's stand-in, handed the world's state each chunk.
class StandInPolicy final : public ExperimentPolicy {
 public:
  StandInPolicy(policy::ScriptedTabletopPolicy policy, const ExperimentWorld& world)
      : policy_(std::move(policy)), world_(&world) {}
  std::unique_ptr<ExperimentPolicy> copy() const override { return std::make_unique<StandInPolicy>(*this); }
  void reseed(std::uint64_t seed) override { policy_.reseed(seed); }
  void extend_instruction(const std::string&) override {}
  result<ActionChunk> next_chunk() override { return policy_.next_chunk(world_->truth()); }
  result<Candidates> candidates(std::uint64_t key, int k, bool) override {
    Candidates out;
    for (int i = 0; i < k; ++i) {
      auto next = std::make_unique<StandInPolicy>(*this);
      const std::uint64_t seed = candidate_seed(key, i);
      next->reseed(seed);
      out.chunks.push_back(next->policy_.next_chunk(world_->truth()));
      out.seeds.push_back(seed);
      out.continuations.push_back(std::move(next));
    }
    return out;
  }
  std::string drawn_failure(int arm) const override {
    const auto& drawn = policy_.failures(arm);
    return drawn.empty() ? std::string() : std::string(to_string(drawn.back()));
  }

 private:
  policy::ScriptedTabletopPolicy policy_;
  const ExperimentWorld* world_;
};

/// A policy server's client for one episode, on its own io_context, driven a call at a time.
struct ServerSession {
  asio::io_context context;
  RealClock clock{context};
  transport::HttpClient http{context.get_executor()};
  Trace trace;  // the client's attempts (the experiments' lines are their record)
  std::unique_ptr<SamplingPolicy> sampler;
  ServerSession() = default;
  ServerSession(const ServerSession&) = delete;
  ServerSession& operator=(const ServerSession&) = delete;
  ~ServerSession() {
    try {
      if (sampler) (void)run_to_completion(clock, sampler->close());  // openpi: the connection closed with 1000
    } catch (...) {                                                   // (a destructor must not throw)
    }
  }
};

/// A policy server, sent the world's cameras and arms: request n of a rollout seeded s draws the seeds
/// s + n*K .. s + n*K + K - 1 and executes the candidate the server selects, as the evaluation's client does from
/// the episode's seed (K = policy.num_queries). A state's candidates are one request of K = the candidates.
class ServerPolicy final : public ExperimentPolicy {
 public:
  ServerPolicy(std::shared_ptr<ServerSession> session, ExperimentWorld& world, std::string instruction,
               std::uint64_t seed, int num_queries)
      : session_(std::move(session)),
        world_(&world),
        instruction_(std::move(instruction)),
        seed_(seed),
        num_queries_(num_queries) {}
  std::unique_ptr<ExperimentPolicy> copy() const override { return std::make_unique<ServerPolicy>(*this); }
  void reseed(std::uint64_t seed) override {
    seed_ = seed;
    requests_ = 0;
  }
  void extend_instruction(const std::string& words) override { instruction_ += " " + words; }
  result<ActionChunk> next_chunk() override {
    const std::uint64_t seed = seed_ + requests_ * static_cast<std::uint64_t>(num_queries_);
    ++requests_;
    auto drawn = draw(seed, num_queries_, false);
    if (!drawn) return unexpected{drawn.error()};
    return std::move(drawn->chunks[static_cast<std::size_t>(drawn->selected)]);
  }
  result<Candidates> candidates(std::uint64_t key, int k, bool futures) override {
    auto drawn = draw(candidate_seed(key, 0), k, futures);
    if (!drawn) return unexpected{drawn.error()};
    Candidates out;
    out.chunks = std::move(drawn->chunks);
    out.seeds = drawn->seeds;
    out.values = std::move(drawn->values);
    out.futures = std::move(drawn->futures);  // (none from a server that imagines nothing: the π0.5 server's)
    for (const std::uint64_t seed : drawn->seeds) {
      // The candidate's own next requests: a seed of its own (seed + n*K would reuse its neighbours').
      auto next = std::make_unique<ServerPolicy>(*this);
      next->reseed(candidate_seed(seed, 1));
      out.continuations.push_back(std::move(next));
    }
    return out;
  }
  std::string drawn_failure(int) const override { return {}; }

 private:
  result<Samples> draw(std::uint64_t seed, int k, bool futures) {
    auto seen = world_->observe();
    if (!seen) return unexpected{seen.error()};
    auto drawn = run_to_completion(session_->clock, session_->sampler->sample(*seen, instruction_, seed, k, futures));
    if (!drawn) return unexpected{drawn.error()};
    if (!*drawn) return unexpected{drawn->error()};
    Samples& s = **drawn;
    const auto n = static_cast<std::size_t>(k);
    if (s.chunks.size() != n || s.seeds.size() != n || (!s.values.empty() && s.values.size() != n) ||
        (!s.futures.empty() && s.futures.size() != n) || s.selected < 0 || s.selected >= k)
      return fail(errc::invalid_reply,
                  fmt::format("the policy server returned {} candidates, {} seeds, {} values and {} futures for {} "
                              "asked (selected {})",
                              s.chunks.size(), s.seeds.size(), s.values.size(), s.futures.size(), k, s.selected));
    for (std::size_t i = 0; i < n; ++i)  // the protocol's rule: seeds seed .. seed + K - 1, in order
      if (s.seeds[i] != seed + i)
        return fail(errc::invalid_reply, fmt::format("the policy server's candidate {} has seed {}, not {} (it was "
                                                     "sent seeds {} .. {})",
                                                     i, s.seeds[i], seed + i, seed, seed + n - 1));
    return std::move(s);
  }

  std::shared_ptr<ServerSession> session_;  // shared by the copies: one client, one connection
  ExperimentWorld* world_;
  std::string instruction_;
  std::uint64_t seed_ = 0;
  std::uint64_t requests_ = 0;
  int num_queries_ = 1;
};

/// The world and the policy of one episode, and what the oracle watches: the carrying arm and the object.
struct Episode {
  std::unique_ptr<ExperimentWorld> world;
  std::unique_ptr<ExperimentPolicy> policy;  // (destroyed before the world it reads)
  std::int64_t budget = 0;
  int carrier = 0;  // the arm that carries the object (the right one, 1, on the bimanual task)
  std::string object;
  std::string instruction;
  std::uint64_t env_seed = 0;
  double rest_z = 0;  // the object's height at the start [m]

  const ArmState& arm() const { return world->seen().arms.at(static_cast<std::size_t>(carrier)); }
  bool held() const { return world->seen().held; }
  bool lifted() const { return held() && world->seen().object.z() >= rest_z + lift_m; }
  double distance() const { return (arm().ee_pose.translation() - world->seen().object).norm(); }
  double aperture_mm() const { return arm().aperture_mm; }

  /// Executes up to `steps` rows of `chunk`: what the oracle saw; `lifted_any` is set when the object is lifted at
  /// a step from `lift_counts_from` on.
  result<ChunkGrasp> execute(const ActionChunk& chunk, std::int64_t steps, bool& lifted_any,
                             std::int64_t lift_counts_from) {
    ChunkGrasp g;
    const Eigen::Index columns = 7 * world->arm_count();
    if (chunk.actions.cols() < columns)
      return fail(errc::invalid_input, fmt::format("the policy's actions are {}-D, this task's {}-D (7 per arm)",
                                                   chunk.actions.cols(), columns));
    double smallest = aperture_mm(), largest = smallest;
    g.closest_m = distance();
    const std::int64_t rows = std::min<std::int64_t>(steps, chunk.actions.rows());
    double last_aperture = smallest;
    for (std::int64_t i = 0; i < rows; ++i) {
      last_aperture = aperture_mm();
      const Eigen::VectorXd row = chunk.actions.row(static_cast<Eigen::Index>(i)).head(columns).transpose();
      if (auto stepped = world->step(row); !stepped) return unexpected{stepped.error()};
      const double aperture = aperture_mm();
      smallest = std::min(smallest, aperture);
      largest = std::max(largest, aperture);
      g.closest_m = std::min(g.closest_m, distance());
      g.held_any = g.held_any || held();
      lifted_any = lifted_any || (world->steps() >= lift_counts_from && lifted());
      if (world->task_succeeded()) break;  // the episode ends between steps when the task is done
    }
    g.aperture_change_mm = largest - smallest;
    g.fingers_moving = last_aperture - aperture_mm() > 0.5;  // still closing
    g.held_at_end = held();
    g.task_done = world->task_succeeded();
    return g;
  }
};

/// An episode made, or why it is left out.
struct Made {
  std::unique_ptr<Episode> episode;
  bool no_object = false;  // the task grasps nothing (the drawer tasks)
  bool two_arm = false;    // a two-arm task on a simulator service or with a policy server (either drives one arm)
};

/// The config's policy for an episode (the stand-in with its seed and rates, or a policy server's client), its
/// world (rendering when `render` or for a server) and what the oracle watches.
result<Made> make_episode(const EvalConfig& c, const EpisodeId& id, bool scorer_images) {
  const bool server = c.policy.kind != PolicyKind::scripted;
  const bool remote = c.world.kind == WorldKind::remote;
  const bool render = scorer_images || server;
  std::unique_ptr<ServiceWorld> served;
  result<sim::TaskSpec> spec = fail(errc::invalid_input, "no task");
  if (remote) {
    auto connected = ServiceWorld::connect(c.world, !server);
    if (!connected) return unexpected{connected.error()};
    served = std::move(*connected);
    spec = served->task_spec(id.task);
  } else {
    spec = sim::find_task(id.task);
  }
  if (!spec) return unexpected{spec.error()};
  Made made;
  made.no_object = spec->object.empty();
  made.two_arm = (remote || server) && spec->arms != 1;  // a server's chunks drive one arm, as a service's protocol
  if (made.no_object || made.two_arm) return made;
  const std::uint64_t env_seed = sim::environment_seed(id.seed, id.episode);
  auto e = std::make_unique<Episode>();
  e->carrier = spec->arms == 2 ? 1 : 0;
  e->object = spec->object;
  e->instruction = spec->instruction;
  const PolicyPreset preset = preset_of(c.episode.policy);
  const std::int64_t budget = static_cast<std::int64_t>(c.episode.budget_factor * spec->official_steps + 0.5);
  if (remote) {
    // A snapshot per chunk boundary (until the first failure or grasp), and a few after failures.
    const std::int64_t executed =
        std::max(1, server ? c.policy.execute_steps.value_or(preset.chunk_steps) : preset.chunk_steps);
    const std::int64_t snapshots = (budget + executed - 1) / executed + 8;
    if (snapshots > max_service_snapshots)
      return fail(errc::invalid_input,
                  fmt::format("{}: its budget of {} steps in chunks of {} may take {} snapshots, more than the {} a "
                              "simulator service keeps per session; lower episode.budget_factor",
                              id.name(), budget, executed, snapshots, max_service_snapshots));
    if (auto opened = served->open(c.world, id, render, scorer_images, e->object); !opened)
      return unexpected{opened.error()};
    e->world = std::move(served);
  } else {
    sim::WorldOptions world_options;
    world_options.image_px = c.world.image_px;
    world_options.render = render;  // the stand-in and the oracle read the state; only an image scorer looks
    auto world = sim::TabletopWorld::create(*spec, env_seed, world_options);
    if (!world) return unexpected{world.error()};
    e->world = std::make_unique<EmbeddedWorld>(std::move(*world), e->carrier, e->object);
  }
  e->env_seed = env_seed;
  if (server) {
    auto key = detail::policy_api_key(c.policy);
    if (!key) return unexpected{key.error()};
    auto session = std::make_shared<ServerSession>();
    const PolicyRequest request{.task = *spec,
                                .env_seed = env_seed,
                                .session = "experiment-" + id.name(),
                                .preset = preset,
                                .chunk_steps = preset.chunk_steps,
                                .truth = {},
                                .trace = session->trace,
                                .overlap = false};
    Services services;
    services.http = &session->http;
    services.policy_key = *key;
    auto sampler = make_sampling_policy(c.policy, session->clock, request, services);
    if (!sampler) return unexpected{sampler.error()};
    session->sampler = std::move(*sampler);
    // The evaluation's seeds: the episode's scene seed, K per request (openpi: one call, its own noise).
    const int k = session->sampler->takes_seeds() ? c.policy.num_queries : 1;
    e->policy = std::make_unique<ServerPolicy>(std::move(session), *e->world, spec->instruction, env_seed, k);
  } else {
    policy::FailureRates rates;
    rates.missed_grasp = c.policy.missed_grasp;
    rates.premature_release = c.policy.premature_release;
    rates.wrong_object = c.policy.wrong_object;
    rates.stops_early = c.policy.stops_early;
    rates.retry_by_chance = c.policy.retry_by_chance;
    // The evaluation's stand-in for this episode: its seed and rates, so that its failures are the policy alone's.
    // (The harness hands it the world's state each chunk; its own truth source is never asked.)
    ExperimentWorld* world = e->world.get();
    policy::ScriptedTabletopPolicy::TruthSource truth = [world]() -> task<result<policy::TabletopTruth>> {
      co_return world->truth();
    };
    e->policy =
        std::make_unique<StandInPolicy>(policy::ScriptedTabletopPolicy(*spec, std::move(truth), env_seed + 7,
                                                                       preset.horizon_steps, preset.chunk_steps, rates),
                                        *e->world);
  }
  e->budget = budget;
  e->rest_z = e->world->seen().object.z();
  made.episode = std::move(e);
  return made;
}

/// correction.jsonl or ranking.jsonl, written a line at a time as NAME.partial and named when complete.
struct LineFile {
  std::string path, partial;
  std::unique_ptr<std::FILE, int (*)(std::FILE*)> file{nullptr, std::fclose};

  static result<LineFile> open(const std::string& dir, const std::string& name) {
    std::error_code ec;
    std::filesystem::create_directories(dir, ec);
    if (ec) return fail(errc::invalid_input, fmt::format("cannot make {}: {}", dir, ec.message()));
    LineFile f;
    f.path = (std::filesystem::path(dir) / name).string();
    f.partial = f.path + ".partial";
    f.file.reset(std::fopen(f.partial.c_str(), "w"));
    if (!f.file) return fail(errc::invalid_input, fmt::format("cannot write {}", f.partial));
    return f;
  }
  result<void> write(const std::string& line) {
    const std::string text = line + "\n";
    if (std::fwrite(text.data(), 1, text.size(), file.get()) != text.size() || std::fflush(file.get()) != 0)
      return fail(errc::invalid_input, fmt::format("cannot write {}", partial));
    return ok();
  }
  result<void> close() {
    if (std::fclose(file.release()) != 0) return fail(errc::invalid_input, fmt::format("cannot write {}", partial));
    std::error_code ec;
    std::filesystem::rename(partial, path, ec);
    if (ec) return fail(errc::invalid_input, fmt::format("cannot name {}: {}", path, ec.message()));
    return ok();
  }
};

/// The policy's seed for attempt k (1-based) of an episode: new, the same on every run, and keyed by the task too
/// (the same episode index of two tasks draws independent attempts, as the bootstrap over failures assumes).
std::uint64_t attempt_seed(const std::string& task, std::uint64_t env_seed, int k) {
  return static_cast<std::uint64_t>(policy::keyed_draw(fnv1a(task) ^ env_seed, 0x5eed, static_cast<std::uint64_t>(k)) *
                                    0x1.0p53);
}

/// What went wrong, in words a policy that reads its instruction can take (language feedback): the oracle's
/// failure kind, never where the object is.
std::string feedback_words(bool dropped, const std::string& object) {
  return dropped ? fmt::format(
                       "The {0} slipped out of the gripper after it was grasped: grasp the {0} again, "
                       "firmly, and lift it.",
                       object)
                 : fmt::format(
                       "The last grasp closed the gripper without the {0} in it: move the open gripper over "
                       "the {0}, lower it around the {0}, then close it.",
                       object);
}

/// Runs the policy from where the world is to the end of the budget: whether it lifted the object once the failed
/// chunk would have ended (after a drop the object is still up when the chunk begins), and the task's end.
result<CorrectionAttempt> roll_out(Episode& e, ExperimentPolicy& p, std::int64_t lift_counts_from) {
  CorrectionAttempt a;
  while (e.world->steps() < e.budget && !e.world->task_succeeded()) {
    auto next = p.next_chunk();
    if (!next) return unexpected{next.error()};
    const ActionChunk& chunk = *next;
    const std::int64_t steps = std::min<std::int64_t>(chunk.execute_steps, e.budget - e.world->steps());
    if (steps <= 0) break;
    if (auto ran = e.execute(chunk, steps, a.lifted, lift_counts_from); !ran) return unexpected{ran.error()};
  }
  a.succeeded = e.world->task_succeeded();
  a.lifted = a.lifted || a.succeeded;  // a placement lifted it, however soon after the restore it was done
  a.steps = e.world->steps();
  return a;
}

}  // namespace

result<CorrectionRun> run_correction(const EvalConfig& c, const std::vector<EpisodeId>& episodes,
                                     const CorrectionOptions& options) {
  if (options.language_feedback && c.policy.kind == PolicyKind::scripted)
    return fail(errc::invalid_input,
                "--feedback language needs a policy that takes free text (policy.kind = \"http-npz\" or "
                "\"openpi\"): the scripted stand-in reads no instruction");
  if (options.attempts < 1 || options.attempts > 16)
    return fail(errc::invalid_input, fmt::format("--attempts {}: 1 to 16", options.attempts));
  if (!(options.near_m > 0 && options.near_m <= 0.5))
    return fail(errc::invalid_input, fmt::format("--near-m {}: more than 0 and at most 0.5 m", options.near_m));
  CorrectionRun run;
  auto out = LineFile::open(options.out.empty() ? c.run.out : options.out, "correction.jsonl");
  if (!out) return unexpected{out.error()};
  run.path = out->path;
  for (const auto& id : episodes) {
    auto made = make_episode(c, id, false);
    if (!made) return unexpected{made.error()};
    if (!made->episode) {  // the drawer tasks grasp no object; a service or a server drives one arm
      ++(made->no_object ? run.skipped_tasks : run.skipped_two_arm);
      continue;
    }
    Episode& e = *made->episode;
    const std::uint64_t env_seed = e.env_seed;
    ++run.episodes;

    // The policy alone, a chunk at a time, until the oracle sees a failed grasp; the world and the policy as they
    // were when the chunk of that attempt began.
    struct Start {
      std::string world;
      std::unique_ptr<ExperimentPolicy> policy;
      std::int64_t step = 0;
      int chunk = 0;
    } attempt;
    CorrectionLine line;
    line.id = id;
    line.budget_steps = e.budget;
    GraspOracle oracle{options.near_m};
    bool failed = false, lifted = false, held = false;  // held: at some step of the attempt's chunks
    std::int64_t seen_at = 0;                           // the step at which the oracle saw it
    for (int chunk_no = 1; !failed && e.world->steps() < e.budget && !e.world->task_succeeded(); ++chunk_no) {
      if (!oracle.pending) {  // a pending attempt began a chunk earlier: its start is kept
        auto snapshot = e.world->snapshot();
        if (!snapshot) return unexpected{snapshot.error()};
        attempt = {std::move(*snapshot), e.policy->copy(), e.world->steps(), chunk_no};
        held = false;
      }
      auto chunk = e.policy->next_chunk();
      if (!chunk) return unexpected{chunk.error()};
      const std::int64_t steps = std::min<std::int64_t>(chunk->execute_steps, e.budget - e.world->steps());
      auto grasp = e.execute(*chunk, steps, lifted, 0);
      if (!grasp) return unexpected{grasp.error()};
      held = held || grasp->held_any;
      failed = oracle.failed_after(*grasp);
    }
    if (!failed) continue;
    seen_at = e.world->steps();
    line.failed_chunk = attempt.chunk;
    line.failed_at_step = attempt.step;
    line.seen = held ? "dropped" : "missed";
    // The draw of the phase in progress (the approach or the carry that failed); a server draws in secret.
    line.failure = e.policy->drawn_failure(e.carrier);
    if (options.language_feedback) line.feedback = feedback_words(held, e.object);
    for (int k = 1; k <= options.attempts; ++k) {
      if (auto restored = e.world->restore(attempt.world); !restored) return unexpected{restored.error()};
      std::unique_ptr<ExperimentPolicy> resampled = attempt.policy->copy();
      const std::uint64_t seed = attempt_seed(id.task, env_seed, k);
      resampled->reseed(seed);
      if (!line.feedback.empty()) resampled->extend_instruction(line.feedback);
      auto tried = roll_out(e, *resampled, seen_at);
      if (!tried) return unexpected{tried.error()};
      tried->seed = seed;
      line.attempts.push_back(*tried);
    }
    if (auto written = out->write(to_json(line)); !written) return unexpected{written.error()};
    run.lines.push_back(std::move(line));
  }
  if (auto closed = out->close(); !closed) return unexpected{closed.error()};
  return run;
}

Bootstrap correction_rate(const std::vector<CorrectionLine>& lines, std::uint64_t seed) {
  std::vector<double> corrected;
  for (const auto& l : lines) corrected.push_back(l.corrected() ? 1.0 : 0.0);
  return bootstrap_mean(corrected, seed);
}

std::string to_json(const CorrectionLine& l) {
  std::string out = "{\"task\":";
  append_json_string(out, l.id.task);
  out += fmt::format(R"(,"seed":{},"episode":{},"failed_chunk":{},"failed_at_step":{},"budget_steps":{},"failure":)",
                     l.id.seed, l.id.episode, l.failed_chunk, l.failed_at_step, l.budget_steps);
  append_json_string(out, l.failure);
  out += ",\"seen\":";
  append_json_string(out, l.seen);
  out += ",\"feedback\":";
  append_json_string(out, l.feedback);
  out += ",\"attempts\":[";
  for (std::size_t k = 0; k < l.attempts.size(); ++k) {
    const auto& a = l.attempts[k];
    out += fmt::format(R"({}{{"seed":{},"lifted":{},"success":{},"steps":{}}})", k == 0 ? "" : ",", a.seed, a.lifted,
                       a.succeeded, a.steps);
  }
  out += fmt::format(R"(],"corrected":{},"spotter":)", l.corrected());
  append_json_string(out, version_string);
  return out + "}";
}

result<CorrectionLine> parse_correction_line(std::string_view text) {
  auto value = json::parse(text);
  if (!value) return unexpected{value.error()};
  if (!value->is_object()) return fail(errc::invalid_input, "a correction line must be a JSON object");
  detail::Fields f{*value, {}};
  CorrectionLine l;
  l.id.task = f.text("task");
  l.id.seed = f.whole("seed");
  l.id.episode = f.whole("episode");
  l.failed_chunk = static_cast<int>(f.whole("failed_chunk"));
  l.failed_at_step = static_cast<std::int64_t>(f.whole("failed_at_step"));
  l.budget_steps = static_cast<std::int64_t>(f.whole("budget_steps"));
  l.failure = f.text("failure");
  // (lines written before these two fields: the oracle's kind unknown, resampling)
  if (value->find("seen") != nullptr) l.seen = f.text("seen");
  if (value->find("feedback") != nullptr) l.feedback = f.text("feedback");
  const bool corrected = f.boolean("corrected");
  const json::Value* attempts = f.get("attempts");
  if (f.problem.empty() && !attempts->is_array()) f.problem = "\"attempts\" must be an array";
  if (f.problem.empty())
    for (const auto& a : attempts->array()) {
      if (!a.is_object()) {
        f.problem = "an attempt must be an object";
        break;
      }
      detail::Fields t{a, {}};
      CorrectionAttempt attempt;
      attempt.seed = t.whole("seed");
      attempt.lifted = t.boolean("lifted");
      attempt.succeeded = t.boolean("success");
      attempt.steps = static_cast<std::int64_t>(t.whole("steps"));
      if (!t.problem.empty()) {
        f.problem = "attempt: " + t.problem;
        break;
      }
      l.attempts.push_back(attempt);
    }
  if (!f.problem.empty()) return fail(errc::invalid_input, f.problem);
  if (l.attempts.empty()) return fail(errc::invalid_input, "\"attempts\" is empty");
  if (corrected != l.corrected())
    return fail(errc::invalid_input, "\"corrected\" disagrees with the attempts (corrected = any attempt lifted)");
  return l;
}

namespace {

/// Calls `each` with every non-empty line of the file; its first error comes back as "FILE:LINE: what".
template <class Each>
result<void> each_line(const std::string& path, Each each) {
  auto text = io::read_text(path);
  if (!text) return unexpected{text.error()};
  std::size_t at = 0;
  for (int number = 1; at < text->size(); ++number) {
    std::size_t end = text->find('\n', at);
    if (end == std::string::npos) end = text->size();
    const std::string_view line(text->data() + at, end - at);
    at = end + 1;
    if (line.empty()) continue;
    if (result<void> done = each(line); !done)
      return fail(errc::invalid_input, fmt::format("{}:{}: {}", path, number, done.error().message));
  }
  return ok();
}

}  // namespace

result<std::vector<CorrectionLine>> read_correction(const std::string& path) {
  std::vector<CorrectionLine> lines;
  auto read = each_line(path, [&](std::string_view line) -> result<void> {
    auto parsed = parse_correction_line(line);
    if (!parsed) return unexpected{parsed.error()};
    lines.push_back(std::move(*parsed));
    return ok();
  });
  if (!read) return unexpected{read.error()};
  return lines;
}

std::string render_correction(const std::vector<CorrectionLine>& lines) {
  const bool language = !lines.empty() && !lines.front().feedback.empty();
  const char* how = language ? "Correction by language feedback" : "Correction by resampling";
  if (lines.empty()) return fmt::format("{}: no oracle-detected failure\n", how);
  const Bootstrap cr = correction_rate(lines);
  const std::size_t attempts = lines.front().attempts.size();
  std::string out = fmt::format(
      "{} (the paper's Section 3.1): {} oracle-detected failures, {} new seeds each{}, every attempt run to the end "
      "of the budget\n",
      how, lines.size(), attempts, language ? " and the failure in words" : "");
  out += fmt::format("  CR = {:.1f}% [{:.1f}, {:.1f}] (95% bootstrap over failures, 1,000 resamples)\n", 100 * cr.mean,
                     100 * cr.interval.low, 100 * cr.interval.high);
  // Per attempt: whether the first seed alone, or any of the first k, would have done (the curve of k).
  std::string by_k;
  for (std::size_t k = 1; k <= attempts; ++k) {
    int any = 0;
    for (const auto& l : lines)
      any += std::any_of(l.attempts.begin(),
                         l.attempts.begin() + static_cast<std::ptrdiff_t>(std::min(k, l.attempts.size())),
                         [](const CorrectionAttempt& a) { return a.lifted; })
                 ? 1
                 : 0;
    by_k += fmt::format("{}k <= {}: {:.1f}%", k == 1 ? "" : ", ", k, 100.0 * any / static_cast<double>(lines.size()));
  }
  out += "  lifted within the first k attempts: " + by_k + "\n";
  int done = 0;
  for (const auto& l : lines)
    done += std::any_of(l.attempts.begin(), l.attempts.end(), [](const CorrectionAttempt& a) { return a.succeeded; });
  out += fmt::format("  the task done in some attempt: {:.1f}% of failures\n",
                     100.0 * done / static_cast<double>(lines.size()));
  std::map<std::string, std::pair<int, int>> by_task, by_failure, by_seen;
  for (const auto& l : lines) {
    for (auto* n : {&by_task[l.id.task], &by_failure[l.failure], &by_seen[l.seen]})
      n->first += l.corrected() ? 1 : 0, n->second += 1;
  }
  const auto counts = [](const std::map<std::string, std::pair<int, int>>& by) {
    std::string text;
    for (const auto& [name, n] : by) text += fmt::format(" {} {}/{}", name.empty() ? "-" : name, n.first, n.second);
    return text;
  };
  out += "  per task:" + counts(by_task) + "\n";
  out += "  per failure the oracle saw:" + counts(by_seen) + "\n";
  if (!(by_failure.size() == 1 && by_failure.begin()->first.empty()))  // a server's draws are its own
    out += "  per drawn failure:" + counts(by_failure) + "\n";
  return out;
}

// ---- judging a correction -------------------------------------------------------------------------------------

std::vector<double> RandomScorer::score(const StateView& v) const {
  std::vector<double> out;
  for (std::size_t k = 0; k < v.candidates.size(); ++k) out.push_back(policy::keyed_draw(seed, v.key, k));
  return out;
}

std::vector<double> ReachScorer::score(const StateView& v) const {
  std::vector<double> out(v.candidates.size(), -1.0);
  if (v.left.empty() || v.carrier < 0 || v.carrier >= static_cast<int>(v.arms.size())) return out;
  // Where the left camera sees the colour the instruction names for this arm (the supervisor's own reading of it:
  // on the bimanual task, the right arm's object, not the left arm's handle), back-projected with its own depth.
  const auto targets = heuristic::arm_targets(v.instruction);
  const std::size_t arm = targets.size() == 1 ? 0 : static_cast<std::size_t>(v.carrier);
  if (arm >= targets.size() || !targets[arm]) return out;
  const auto pixel = heuristic::locate(v.left, targets[arm]->colour, true);
  if (!pixel) return out;
  const auto seen = back_project_pixel(v.left_camera, v.left_depth, pixel->first, pixel->second);
  if (!seen) return out;
  const auto carrier = static_cast<std::size_t>(v.carrier);
  const int columns = 7 * static_cast<int>(v.arms.size());
  const int at = 7 * v.carrier;
  const double closed_now = carrier < v.gripper_commands.size() ? v.gripper_commands[carrier] : -1.0;
  for (std::size_t k = 0; k < v.candidates.size(); ++k) {
    const Eigen::MatrixXd& a = v.candidates[k].actions;
    if (a.cols() < columns || a.rows() == 0) continue;
    // Its commanded motion from where the hand is, to the row where it closes the gripper.
    Eigen::Vector3d hand = v.arms[carrier].ee_pose.translation();
    if (closed_now > 0 && a(0, at + 6) > 0) {  // closed already, and kept closed: it grasps where the hand is
      out[k] = -(hand - *seen).norm();
      continue;
    }
    double before = closed_now;
    for (Eigen::Index i = 0; i < a.rows(); ++i) {
      hand += a.row(i).segment(at, 3).transpose().cwiseMax(-1).cwiseMin(1) * v.translation_scale_m;
      const double command = a(i, at + 6);
      if (command > 0 && before <= 0) {
        out[k] = -(hand - *seen).norm();
        break;
      }
      before = command;
    }
  }
  return out;
}

result<std::vector<double>> PolicyValueScorer::score(const StateView& v) const {
  if (v.values.empty())
    return fail(errc::invalid_input,
                "the policy returned no values (the scripted stand-in has no value head; a Cosmos "
                "Policy server does)");
  if (v.values.size() != v.candidates.size())
    return fail(errc::invalid_reply, fmt::format("{} values for {} candidates", v.values.size(), v.candidates.size()));
  return v.values;
}

result<std::vector<double>> ConsistencyConsensusScorer::score(const StateView& v) const {
  if (v.futures.empty())
    return fail(errc::invalid_input,
                "the policy imagined no futures (a Cosmos Policy server does, with "
                "return_future_images)");
  if (v.futures.size() != v.candidates.size())
    return fail(errc::invalid_reply,
                fmt::format("futures for {} of {} candidates", v.futures.size(), v.candidates.size()));
  const std::vector<Image>& first = v.futures.front();
  for (const auto& frames : v.futures) {
    if (frames.size() != first.size() || frames.empty())
      return fail(errc::invalid_reply, "the candidates imagined different numbers of frames (or none)");
    for (std::size_t f = 0; f < frames.size(); ++f)
      if (frames[f].empty() || frames[f].width != first[f].width || frames[f].height != first[f].height)
        return fail(errc::invalid_reply, fmt::format("imagined frame {} differs in size between candidates", f));
  }
  // The mean imagined future, per frame and byte; then each candidate's mean squared distance from it.
  std::vector<std::vector<double>> mean(first.size());
  const double n = static_cast<double>(v.futures.size());
  for (std::size_t f = 0; f < first.size(); ++f) {
    mean[f].assign(first[f].size_bytes(), 0.0);
    for (const auto& frames : v.futures)
      for (std::size_t i = 0; i < frames[f].size_bytes(); ++i) mean[f][i] += frames[f].rgb[i] / 255.0 / n;
  }
  std::vector<double> out;
  for (const auto& frames : v.futures) {
    double squared = 0;
    std::size_t count = 0;
    for (std::size_t f = 0; f < frames.size(); ++f)
      for (std::size_t i = 0; i < frames[f].size_bytes(); ++i, ++count) {
        const double d = frames[f].rgb[i] / 255.0 - mean[f][i];
        squared += d * d;
      }
    out.push_back(-squared / static_cast<double>(count));
  }
  return out;
}

bool usable(const RankingState& state) {
  bool success = false, failure = false;
  for (const auto& c : state.candidates) (c.grasped ? success : failure) = true;
  return success && failure;
}

namespace {

/// The (successful, failed) pairs of a state and the credit scorer `index` earns on them (1 ranked right, 1/2 tied).
std::pair<int, double> pair_credit(const RankingState& state, std::size_t index) {
  int pairs = 0;
  double credit = 0;
  for (const auto& good : state.candidates)
    for (const auto& bad : state.candidates) {
      if (!good.grasped || bad.grasped || index >= good.scores.size() || index >= bad.scores.size()) continue;
      ++pairs;
      credit += good.scores[index] > bad.scores[index] ? 1.0 : good.scores[index] == bad.scores[index] ? 0.5 : 0.0;
    }
  return {pairs, credit};
}

}  // namespace

ScorerAccuracy pairwise_accuracy(const std::vector<RankingState>& states, std::size_t index, Regime regime,
                                 std::string scorer, std::uint64_t seed) {
  ScorerAccuracy a;
  a.scorer = std::move(scorer);
  a.regime = regime;
  std::vector<std::pair<int, double>> per_state;
  for (const auto& s : states) {
    if (s.regime != regime) continue;
    ++a.states;
    if (!usable(s)) continue;
    ++a.usable;
    per_state.push_back(pair_credit(s, index));
  }
  double credit = 0;
  for (const auto& [pairs, c] : per_state) a.pairs += pairs, credit += c;
  if (a.pairs == 0) return a;
  a.accuracy = credit / a.pairs;
  if (!a.has_interval()) return a;  // one state: every resample is that state
  // The percentile bootstrap over states: resample usable states, pool their pairs.
  std::mt19937_64 rng(seed);
  std::uniform_int_distribution<std::size_t> pick(0, per_state.size() - 1);
  std::vector<double> resampled;
  for (int r = 0; r < 1000; ++r) {
    int pairs = 0;
    double c = 0;
    for (std::size_t i = 0; i < per_state.size(); ++i) {
      const auto& one = per_state[pick(rng)];
      pairs += one.first, c += one.second;
    }
    resampled.push_back(pairs == 0 ? 0.5 : c / pairs);  // (a state without this scorer's scores has no pairs)
  }
  std::sort(resampled.begin(), resampled.end());
  a.interval = {resampled[25], resampled[974]};
  return a;
}

namespace {

/// A saved state of the policy-alone rollout: the world, the policy, and why it was saved.
struct SavedState {
  std::string world;
  std::unique_ptr<ExperimentPolicy> policy;
  Regime regime = Regime::normal;
  std::int64_t step = 0;
  Image before;  // the left camera at the start of the chunk before the state (none at an episode's start)
};

}  // namespace

result<RankingRun> run_ranking(const EvalConfig& c, const std::vector<EpisodeId>& episodes,
                               const RankingOptions& given) {
  RankingOptions options = given;  // (the scorers are shared, not copied)
  if (options.candidates < 2 || options.candidates > 64)
    return fail(errc::invalid_input, fmt::format("--candidates {}: 2 to 64", options.candidates));
  if (options.horizon_steps < 1 || options.horizon_steps > 1000)
    return fail(errc::invalid_input, fmt::format("--horizon {}: 1 to 1000 steps", options.horizon_steps));
  if (!(options.near_m > 0 && options.near_m <= 0.5))
    return fail(errc::invalid_input, fmt::format("--near-m {}: more than 0 and at most 0.5 m", options.near_m));
  const bool npz = c.policy.kind == PolicyKind::http_npz;
  if (npz && options.candidates > 32)
    return fail(errc::invalid_input,
                fmt::format("--candidates {}: an HTTP + NPZ server draws at most 32 per request", options.candidates));
  if (options.scorers.empty()) {
    options.scorers.push_back(any_scorer(RandomScorer{}));
    options.scorers.push_back(any_scorer(ReachScorer{}));
    if (npz) options.scorers.push_back(any_scorer(PolicyValueScorer{}));  // every HTTP + NPZ reply has values
  }
  const bool images = std::any_of(options.scorers.begin(), options.scorers.end(),
                                  [](const AnyCandidateScorer& s) { return s.needs_images || s.needs_before; });
  const bool history = std::any_of(options.scorers.begin(), options.scorers.end(),
                                   [](const AnyCandidateScorer& s) { return s.needs_before; });
  const bool futures = std::any_of(options.scorers.begin(), options.scorers.end(),
                                   [](const AnyCandidateScorer& s) { return s.needs_futures; });
  RankingRun run;
  for (const auto& s : options.scorers) run.scorers.push_back(s.name);
  auto out = LineFile::open(options.out.empty() ? c.run.out : options.out, "ranking.jsonl");
  if (!out) return unexpected{out.error()};
  run.path = out->path;
  for (const auto& id : episodes) {
    auto made = make_episode(c, id, images);
    if (!made) return unexpected{made.error()};
    if (!made->episode) {  // the drawer tasks grasp no object; a service or a server drives one arm
      if (made->two_arm) ++run.skipped_two_arm;
      continue;
    }
    Episode& e = *made->episode;
    ++run.episodes;
    // The policy alone to the end of its budget; the triggers pick the states.
    std::vector<SavedState> saved;
    bool grasped_once = false, ignored = false;
    GraspOracle oracle{options.near_m};
    Image chunk_start, previous_start;  // the left camera at the chunk boundaries, for the scorers that look
    while (e.world->steps() < e.budget && !e.world->task_succeeded()) {
      if (history) {
        auto seen = e.world->left_image();
        if (!seen) return unexpected{seen.error()};
        previous_start = std::exchange(chunk_start, std::move(*seen));
      }
      std::optional<SavedState> start;  // (until the first grasp: a service keeps at most 64 snapshots a session)
      if (!grasped_once) {
        auto snapshot = e.world->snapshot();
        if (!snapshot) return unexpected{snapshot.error()};
        start = SavedState{std::move(*snapshot), e.policy->copy(), Regime::normal, e.world->steps(), previous_start};
      }
      const bool held_before = e.held();
      auto chunk = e.policy->next_chunk();
      if (!chunk) return unexpected{chunk.error()};
      const std::int64_t steps = std::min<std::int64_t>(chunk->execute_steps, e.budget - e.world->steps());
      auto executed = e.execute(*chunk, steps, ignored, 0);
      if (!executed) return unexpected{executed.error()};
      const ChunkGrasp& g = *executed;
      if (!grasped_once && !held_before && g.held_at_end) {  // just before its first grasp
        grasped_once = true;
        saved.push_back(std::move(*start));
      }
      if (oracle.failed_after(g)) {
        auto after = e.world->snapshot();
        if (!after) return unexpected{after.error()};
        saved.push_back({std::move(*after), e.policy->copy(), Regime::post_failure, e.world->steps(), chunk_start});
      }
    }
    for (auto& state : saved) {
      RankingState ranked;
      ranked.id = id;
      ranked.regime = state.regime;
      ranked.step = state.step;
      // The candidates, each from the same state with its own seed; scored before any of them runs.
      StateView view;
      view.key = state_key(id, state.regime, state.step);
      view.instruction = e.instruction;
      view.carrier = e.carrier;
      view.translation_scale_m = sim::TabletopWorld::translation_scale_m;
      if (auto restored = e.world->restore(state.world); !restored) return unexpected{restored.error()};
      for (int a = 0; a < e.world->arm_count(); ++a) {
        view.arms.push_back(e.world->seen().arms.at(static_cast<std::size_t>(a)));
        view.gripper_commands.push_back(e.world->seen().gripper_commands.at(static_cast<std::size_t>(a)));
      }
      if (images) {
        auto seen = e.world->left_view();
        if (!seen) return unexpected{seen.error()};
        view.left = std::move(seen->rgb);
        view.left_depth = std::move(seen->depth);
        view.left_camera = seen->camera;
        if (history && !state.before.empty()) view.before.push_back(std::move(state.before));
        if (history) view.before.push_back(view.left);
      }
      // One draw of every candidate from the state: the stand-in copied and reseeded, a server asked once.
      auto drawn = state.policy->candidates(view.key, options.candidates, futures);
      if (!drawn) return unexpected{drawn.error()};
      view.candidates = std::move(drawn->chunks);
      view.values = std::move(drawn->values);
      view.futures = std::move(drawn->futures);
      for (const std::uint64_t seed : drawn->seeds) ranked.candidates.push_back({seed, false, {}});
      for (auto& scorer : options.scorers) {
        auto scored = scorer.score(view);
        if (!scored)
          return fail(errc::adapter_failure, fmt::format("scorer {}: {}", scorer.name, scored.error().message));
        const std::vector<double>& scores = *scored;
        if (scores.size() != view.candidates.size())
          return fail(errc::invalid_input, fmt::format("scorer {} gave {} scores for {} candidates", scorer.name,
                                                       scores.size(), view.candidates.size()));
        if (!std::all_of(scores.begin(), scores.end(), [](double x) { return std::isfinite(x); }))
          return fail(errc::invalid_input,
                      fmt::format("scorer {} gave a score that is not a finite number", scorer.name));
        for (std::size_t k = 0; k < scores.size(); ++k) ranked.candidates[k].scores.push_back(scores[k]);
      }
      // Each candidate runs its whole chunk (the executed part and the plan's continuation), then the policy's next
      // chunks up to the horizon; the grasp predicate at any step labels it.
      for (int k = 0; k < options.candidates; ++k) {
        if (auto restored = e.world->restore(state.world); !restored) return unexpected{restored.error()};
        ActionChunk chunk = view.candidates[static_cast<std::size_t>(k)];
        std::int64_t left = options.horizon_steps;
        bool grasped = false;
        while (left > 0 && !e.world->task_succeeded()) {
          const std::int64_t rows = std::min<std::int64_t>(left, chunk.actions.rows());
          auto ran = e.execute(chunk, rows, ignored, 0);
          if (!ran) return unexpected{ran.error()};
          grasped = ran->held_any || grasped;
          left -= rows;
          if (left > 0) {
            auto next = drawn->continuations[static_cast<std::size_t>(k)]->next_chunk();
            if (!next) return unexpected{next.error()};
            chunk = std::move(*next);
          }
        }
        ranked.candidates[static_cast<std::size_t>(k)].grasped = grasped || e.world->task_succeeded();
      }
      if (auto written = out->write(to_json(ranked, run.scorers)); !written) return unexpected{written.error()};
      run.states.push_back(std::move(ranked));
    }
  }
  if (auto closed = out->close(); !closed) return unexpected{closed.error()};
  return run;
}

std::string to_json(const RankingState& state, const std::vector<std::string>& scorers) {
  std::string out = "{\"task\":";
  append_json_string(out, state.id.task);
  out += fmt::format(R"(,"seed":{},"episode":{},"regime":"{}","step":{},"scorers":[)", state.id.seed, state.id.episode,
                     to_string(state.regime), state.step);
  for (std::size_t i = 0; i < scorers.size(); ++i) {
    if (i > 0) out += ",";
    append_json_string(out, scorers[i]);
  }
  out += "],\"candidates\":[";
  for (std::size_t k = 0; k < state.candidates.size(); ++k) {
    const auto& c = state.candidates[k];
    out += fmt::format(R"({}{{"seed":{},"grasped":{},"scores":[)", k == 0 ? "" : ",", c.seed, c.grasped);
    // The shortest text that reads back as the same double: ties after reading are ties in the run.
    for (std::size_t i = 0; i < c.scores.size(); ++i) out += fmt::format("{}{}", i == 0 ? "" : ",", c.scores[i]);
    out += "]}";
  }
  out += "],\"spotter\":";
  append_json_string(out, version_string);
  return out + "}";
}

result<RankingRun> read_ranking(const std::string& path) {
  RankingRun run;
  run.path = path;
  auto read = each_line(path, [&](std::string_view line) -> result<void> {
    const auto wrong = [](const std::string& what) { return fail(errc::invalid_input, what); };
    auto value = json::parse(line);
    if (!value) return wrong(value.error().message);
    if (!value->is_object()) return wrong("a ranking line must be a JSON object");
    detail::Fields f{*value, {}};
    RankingState s;
    s.id.task = f.text("task");
    s.id.seed = f.whole("seed");
    s.id.episode = f.whole("episode");
    const std::string regime = f.text("regime");
    s.step = static_cast<std::int64_t>(f.whole("step"));
    const json::Value* scorers = f.get("scorers");
    const json::Value* candidates = f.get("candidates");
    if (!f.problem.empty()) return wrong(f.problem);
    if (regime == "normal" || regime == "post_failure")
      s.regime = regime == "normal" ? Regime::normal : Regime::post_failure;
    else
      return wrong(fmt::format("\"regime\" must be normal or post_failure, not \"{}\"", regime));
    if (!scorers->is_array() || !candidates->is_array()) return wrong("\"scorers\" and \"candidates\" must be arrays");
    std::vector<std::string> names;
    for (const auto& n : scorers->array()) {
      if (!n.is_string()) return wrong("a scorer's name must be a string");
      names.push_back(n.string());
    }
    if (run.states.empty()) run.scorers = names;
    if (names != run.scorers) return wrong("its scorers differ from the first line's");
    for (const auto& c : candidates->array()) {
      if (!c.is_object()) return wrong("a candidate must be an object");
      detail::Fields t{c, {}};
      RankedCandidate candidate;
      candidate.seed = t.whole("seed");
      candidate.grasped = t.boolean("grasped");
      const json::Value* scores = t.get("scores");
      if (!t.problem.empty()) return wrong("candidate: " + t.problem);
      if (!scores->is_array() || scores->array().size() != names.size())
        return wrong("a candidate's \"scores\" must hold one number per scorer");
      for (const auto& x : scores->array()) {
        if (!x.is_number()) return wrong("a score must be a number");
        candidate.scores.push_back(x.number());
      }
      s.candidates.push_back(std::move(candidate));
    }
    if (s.candidates.size() < 2) return wrong("a state needs 2 candidates or more");
    if (!run.states.empty() && s.candidates.size() != run.states.front().candidates.size())
      return wrong(fmt::format("{} candidates, where the first line has {}", s.candidates.size(),
                               run.states.front().candidates.size()));
    std::set<std::uint64_t> seeds;
    for (const auto& cand : s.candidates)
      if (!seeds.insert(cand.seed).second) return wrong(fmt::format("candidate seed {} appears twice", cand.seed));
    run.states.push_back(std::move(s));
    return ok();
  });
  if (!read) return unexpected{read.error()};
  return run;
}

std::string render_ranking(const RankingRun& run) {
  const std::size_t candidates = run.states.empty() ? 0 : run.states.front().candidates.size();
  std::string out = fmt::format(
      "Pairwise ranking of candidates (the paper's Figure 2b): {} saved states, {} candidates each; accuracy over "
      "(successful, failed) pairs of the same state, ties 1/2, 95% bootstrap over states (1,000 resamples)\n",
      run.states.size(), candidates);
  out += fmt::format("  {:<20} {:<13} {:>22} {:>15} {:>7}\n", "scorer", "regime", "accuracy", "usable/saved", "pairs");
  for (std::size_t i = 0; i < run.scorers.size(); ++i)
    for (Regime regime : {Regime::normal, Regime::post_failure}) {
      const ScorerAccuracy a = pairwise_accuracy(run.states, i, regime, run.scorers[i]);
      const std::string accuracy =
          a.pairs == 0        ? std::string("-")
          : !a.has_interval() ? fmt::format("{:.3f} (1 state)", a.accuracy)
                              : fmt::format("{:.3f} [{:.3f}, {:.3f}]", a.accuracy, a.interval.low, a.interval.high);
      out += fmt::format("  {:<20} {:<13} {:>22} {:>15} {:>7}\n", run.scorers[i],
                         regime == Regime::normal ? "normal" : "post-failure", accuracy,
                         fmt::format("{}/{}", a.usable, a.states), a.pairs);
    }
  return out;
}

}  // namespace spotter::eval
