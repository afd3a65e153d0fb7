// world.kind's factory: the embedded MuJoCo world on its physics thread, and a simulator service over HTTP.
#include <fmt/format.h>

#include <memory>

#include "../episode.hpp"
#include "spotter/backends/sim/tabletop_env.hpp"
#include "spotter/backends/sim/tabletop_world.hpp"
#include "spotter/backends/simservice/remote_env.hpp"
#include "spotter/eval/backends.hpp"
#include "spotter/runtime/offload.hpp"

namespace spotter::eval {

namespace {

// ---- in-process: the embedded tabletop world ------------------------------------------------------------------

template <class Clock>
class EmbeddedWorld final : public WorldBackend {
 public:
  EmbeddedWorld(std::unique_ptr<sim::TabletopWorld> world, Clock& clock, asio::thread_pool& physics,
                const sim::EnvOptions& options)
      : world_(std::move(world)),
        clock_(clock),
        physics_(physics),
        env_(*world_, clock, physics, options),
        oracle_(*world_),
        ref_(env_) {}
  AnyCartesianEnvironment& env() override { return ref_; }
  MontageLayout vlm_layout() override { return sim::vlm_montage_layout(env_); }
  task<void> close() override {
    // The world (its GL context) goes away on its own thread.
    co_await offload(physics_, clock_, [this] { world_.reset(); });
  }
  sim::TabletopWorld& world() noexcept { return *world_; }
  sim::TabletopOracle& oracle() noexcept { return oracle_; }
  result<void> film(std::function<void(const Image&)> frame, int every_steps) override {
    if (!frame) {  // the episode is over
      world_->on_step({});
      return ok();
    }
    if (every_steps < 1) return fail(errc::invalid_input, "a video frame every 0 steps");
    // Counted from now (the world took steps of its own when it was made).
    world_->on_step([this, frame = std::move(frame), every_steps, first = world_->steps()] {
      if ((world_->steps() - first) % every_steps == 0)
        if (auto view = world_->render("left")) frame(view->rgb);
    });
    return ok();
  }

 private:
  std::unique_ptr<sim::TabletopWorld> world_;
  Clock& clock_;
  asio::thread_pool& physics_;
  sim::TabletopEnv<Clock> env_;
  sim::TabletopOracle oracle_;
  CartesianEnvironmentRef<sim::TabletopEnv<Clock>> ref_;
};

template <class Clock>
task<result<std::unique_ptr<WorldBackend>>> embedded_world(const WorldSettings& w, Clock& clock, WorldRequest r) {
  if (r.physics == nullptr) co_return fail(errc::invalid_input, "the embedded world needs a physics thread");
  auto spec = sim::find_task(r.task);
  if (!spec) co_return unexpected{spec.error()};
  const std::uint64_t env_seed = sim::environment_seed(r.seed, r.episode);
  sim::WorldOptions world_options;
  world_options.image_px = w.image_px;
  world_options.render = r.cameras;
  asio::thread_pool& physics = *r.physics;
  auto created =
      co_await offload(physics, clock, [&] { return sim::TabletopWorld::create(*spec, env_seed, world_options); });
  if (!created) co_return unexpected{created.error()};
  sim::EnvOptions env_options;
  env_options.record_frames = r.cameras;
  auto made = std::make_unique<EmbeddedWorld<Clock>>(std::move(*created), clock, physics, env_options);
  EmbeddedWorld<Clock>& world = *made;
  made->spec = *spec;
  made->env_seed = env_seed;
  WorldHooks& hooks = made->hooks;
  hooks.policy_truth = policy::ScriptedTabletopPolicy::in_process(world.world());
  hooks.detector_truth = [&world, &clock, &physics]() -> task<result<policy::TabletopTruth>> {
    co_return co_await offload(physics, clock, [&world] { return policy::truth_of(world.world()); });
  };
  hooks.succeeded = [&world] { return world.oracle().task_succeeded(); };
  hooks.final_success = [&world, &clock, &physics]() -> task<result<bool>> {
    co_return co_await offload(physics, clock, [&world] { return world.oracle().task_succeeded(); });
  };
  hooks.limits = sim::executor_limits(*spec);
  for (const char* camera : sim::TabletopWorld::cameras)
    hooks.cameras.push_back(CameraInfo{camera, w.image_px, w.image_px});
  co_return std::unique_ptr<WorldBackend>(std::move(made));
}

// ---- remote: a simulator service (world.url, its oracle at world.oracle_url) ----------------------------------

/// The harness's view of a remote world: the environment, with the oracle port asked after every chunk and servo
/// step (what the termination predicate then reads).
template <class Clock>
class OracleRefreshingEnv {
 public:
  OracleRefreshingEnv(simservice::RemoteEnv<Clock>& env, simservice::RemoteOracle<Clock>& oracle)
      : env_(env), oracle_(oracle) {}
  task<result<Observation>> observe() { co_return co_await env_.observe(); }
  task<result<ChunkRecord>> execute(const ActionChunk& chunk) {
    auto record = co_await env_.execute(chunk);
    if (!record) co_return record;
    if (auto refreshed = co_await oracle_.refresh(); !refreshed) co_return unexpected{refreshed.error()};
    co_return record;
  }
  task<result<std::vector<ArmState>>> servo(const ServoCommand& command) {
    auto arms = co_await env_.servo(command);
    if (!arms) co_return arms;
    if (auto refreshed = co_await oracle_.refresh(); !refreshed) co_return unexpected{refreshed.error()};
    co_return arms;
  }
  task<result<void>> hold() { return env_.hold(); }  // a cancelled episode holds the served arm too
  task<result<DepthImage>> depth(std::string_view camera) { return env_.depth(camera); }
  result<CameraModel> camera_model(std::string_view camera) { return env_.camera_model(camera); }

 private:
  simservice::RemoteEnv<Clock>& env_;
  simservice::RemoteOracle<Clock>& oracle_;
};

template <class Clock>
class ServedWorld final : public WorldBackend {
 public:
  ServedWorld(std::unique_ptr<transport::HttpClient> own_http, transport::HttpClient& http, Clock& clock,
              const simservice::RemoteOptions& options, const simservice::WorldInfo& info,
              const std::string& oracle_url)
      : own_http_(std::move(own_http)),
        env_(http, clock, options, info),
        oracle_(http, clock, oracle_url, env_.session(), options.timeout),
        harness_env_(env_, oracle_),
        ref_(harness_env_) {}
  AnyCartesianEnvironment& env() override { return ref_; }
  MontageLayout vlm_layout() override { return sim::vlm_montage_layout(harness_env_); }
  task<void> close() override { co_await env_.close(); }  // best effort: a dead service has no session to close
  simservice::RemoteEnv<Clock>& remote() noexcept { return env_; }
  simservice::RemoteOracle<Clock>& oracle() noexcept { return oracle_; }

 private:
  std::unique_ptr<transport::HttpClient> own_http_;  // a virtual-clock lane's own: its io_context is the episode's
  simservice::RemoteEnv<Clock> env_;
  simservice::RemoteOracle<Clock> oracle_;
  OracleRefreshingEnv<Clock> harness_env_;
  CartesianEnvironmentRef<OracleRefreshingEnv<Clock>> ref_;
};

template <class Clock>
task<result<std::unique_ptr<WorldBackend>>> served_world(const WorldSettings& w, Clock& clock, WorldRequest r,
                                                         const Services& services) {
  if (w.url.empty()) co_return fail(errc::invalid_input, "world.kind = \"remote\" needs world.url");
  const duration timeout = from_seconds(w.timeout_s);
  simservice::RemoteOptions options;
  options.url = w.url;
  options.timeout = timeout;
  options.record_frames = r.cameras;
  // The run's client, or one of the episode's own on a virtual-clock lane (its io_context is the episode's).
  std::unique_ptr<transport::HttpClient> own_http;
  if (services.http == nullptr) own_http = std::make_unique<transport::HttpClient>(clock.context().get_executor());
  transport::HttpClient& http = services.http != nullptr ? *services.http : *own_http;
  auto info = co_await simservice::fetch_info(http, clock, w.url, timeout);
  if (!info) co_return unexpected{info.error()};
  auto spec = detail::remote_task(*info, r.task);
  if (!spec) co_return unexpected{spec.error()};
  auto made = std::make_unique<ServedWorld<Clock>>(std::move(own_http), http, clock, options, *info, w.oracle_url);
  ServedWorld<Clock>& world = *made;
  if (auto opened = co_await world.remote().open(r.task, r.seed, r.episode, options.record_frames); !opened) {
    co_await world.close();  // a session the service opened before the failure is closed too
    co_return unexpected{opened.error()};
  }
  if (auto refreshed = co_await world.oracle().refresh(); !refreshed) {
    co_await world.close();
    co_return unexpected{refreshed.error()};
  }
  made->spec = *spec;
  made->env_seed = sim::environment_seed(r.seed, r.episode);
  WorldHooks& hooks = made->hooks;
  const auto truth = [&world]() -> task<result<policy::TabletopTruth>> { co_return co_await world.oracle().truth(); };
  hooks.policy_truth = truth;
  hooks.detector_truth = truth;
  hooks.succeeded = [&world] { return world.oracle().task_succeeded(); };
  hooks.final_success = [&world]() -> task<result<bool>> {
    auto success = co_await world.oracle().refresh();
    co_return success ? *success : false;  // a service gone by now scores the episode as failed (its line says why)
  };
  hooks.limits = sim::executor_limits(*spec);
  hooks.limits.workspace = info->workspace;
  for (const auto& camera : info->cameras)
    hooks.cameras.push_back(CameraInfo{camera.name, camera.width, camera.height});
  co_return std::unique_ptr<WorldBackend>(std::move(made));
}

}  // namespace

template <class Clock>
task<result<std::unique_ptr<WorldBackend>>> make_world(const WorldSettings& settings, Clock& clock,
                                                       WorldRequest request, const Services& services) {
  switch (settings.kind) {
    case WorldKind::tabletop:
      co_return co_await embedded_world(settings, clock, std::move(request));
    case WorldKind::remote:
      co_return co_await served_world(settings, clock, std::move(request), services);
  }
  co_return fail(errc::invalid_input, "unknown world.kind");
}

template task<result<std::unique_ptr<WorldBackend>>> make_world(const WorldSettings&, VirtualClock&, WorldRequest,
                                                                const Services&);
template task<result<std::unique_ptr<WorldBackend>>> make_world(const WorldSettings&, RealClock&, WorldRequest,
                                                                const Services&);

namespace detail {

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

}  // namespace detail

}  // namespace spotter::eval
