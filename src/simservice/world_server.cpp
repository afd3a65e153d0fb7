// `spotter serve-world` (include/spotter/backends/simservice/world_server.hpp), on cpp-httplib: a blocking server
// with a thread per request, which suits a simulator whose every call is CPU-bound.
#include "spotter/backends/simservice/world_server.hpp"

#include <fmt/format.h>

#include <atomic>
#include <cmath>
#include <cstdio>
#include <map>
#include <mutex>
#include <thread>

#include "spotter/backends/sim/tabletop_env.hpp"
#include "spotter/backends/simservice/protocol.hpp"
#include "spotter/codec/utf8.hpp"
// Last: it pulls in OpenSSL and system headers whose macros Eigen's templates must not see.
#include <httplib.h>

namespace spotter::simservice {
namespace {

using policy::Array;
using policy::DType;
using policy::NamedArray;
using steady = std::chrono::steady_clock;

struct Session {
  std::mutex mutex;  // one request at a time uses the world
  std::unique_ptr<sim::TabletopWorld> world;
  bool render = true;
  steady::time_point last_used = steady::now();
  std::map<std::string, std::vector<double>> snapshots;
  int next_snapshot = 0;
};

/// A failed request: its HTTP status, error code and message.
struct Refusal {
  int status = 400;
  std::string code = "invalid_input";
  std::string message;
};

void reply_error(httplib::Response& res, std::string_view method, const Refusal& r) {
  res.status = r.status;
  res.set_content(error_json(method, r.code, r.message), "application/json");
}

void reply_npz(httplib::Response& res, std::string_view meta_fields, std::vector<NamedArray> arrays) {
  res.status = 200;
  res.set_content(encode_message(meta_fields, std::move(arrays)), std::string(npz_content_type));
}

void put_cameras(std::vector<NamedArray>& out, const sim::TabletopWorld& world) {
  for (const char* camera : sim::TabletopWorld::cameras)
    if (auto model = world.camera_model(camera)) put_camera(out, camera, *model);
}

void put_state(std::vector<NamedArray>& out, const sim::TabletopWorld& world) {
  put_arm(out, 0, world.arm(), world.gripper_command());
  put_cameras(out, world);
}

/// An observation: the arm, the camera models and, when asked and rendered, the three cameras' images and the
/// depth of the cameras named in the request's "depth" list.
result<std::vector<NamedArray>> observation(Session& s, const Message& request) {
  const json::Value* images = request.field("images");
  const json::Value* depth = request.field("depth");
  std::vector<std::string> depth_cameras;
  if (depth != nullptr && depth->is_array())
    for (const auto& name : depth->array())
      if (name.is_string()) depth_cameras.push_back(name.string());
  std::vector<NamedArray> out;
  put_state(out, *s.world);
  if (!s.render) return out;
  for (const char* camera : sim::TabletopWorld::cameras) {
    const bool wants_depth = std::find(depth_cameras.begin(), depth_cameras.end(), camera) != depth_cameras.end();
    if (!(images == nullptr || (images->is_bool() && images->boolean())) && !wants_depth) continue;
    auto view = s.world->render(camera);
    if (!view) return unexpected{view.error_value()};
    if (images == nullptr || (images->is_bool() && images->boolean()))
      out.push_back({fmt::format("image/{}", camera), image_array(view->rgb)});
    if (wants_depth) out.push_back({fmt::format("depth/{}", camera), depth_array(view->depth)});
  }
  return out;
}

bool boolean_field(const Message& m, std::string_view name, bool otherwise) {
  const json::Value* v = m.field(name);
  return v != nullptr && v->is_bool() ? v->boolean() : otherwise;
}

}  // namespace

struct WorldServer::Impl {
  WorldServerOptions options;
  httplib::Server main, oracle;
  std::thread main_thread, oracle_thread;
  int port = 0, oracle_port = 0;
  mutable std::mutex sessions_mutex;
  std::map<std::string, std::shared_ptr<Session>> sessions;
  std::atomic<std::uint64_t> next_session{1};
  std::atomic<std::size_t> requests{0};

  std::shared_ptr<Session> find(const std::string& id) {
    std::lock_guard lock(sessions_mutex);
    auto it = sessions.find(id);
    return it == sessions.end() ? nullptr : it->second;
  }

  // Runs `body` on the session named in the path, with the session's lock held; errors become replies.
  template <class Body>
  void with_session(const httplib::Request& req, httplib::Response& res, std::string_view method, Body body) {
    ++requests;
    const std::string id = req.matches[1];
    std::shared_ptr<Session> s = find(id);
    if (s == nullptr)
      return reply_error(res, method,
                         Refusal{404, "unknown_session",
                                 fmt::format("no session '{}' "
                                             "(closed, idle too "
                                             "long, or the server "
                                             "restarted)",
                                             id)});
    std::lock_guard lock(s->mutex);
    s->last_used = steady::now();
    std::optional<Refusal> refused = body(*s);
    if (refused) reply_error(res, method, *refused);
  }

  // Decodes a request body; a refusal when it is not a valid message.
  static result<Message> request(const httplib::Request& req, std::string_view method) {
    auto m = decode_message(method, req.body);
    if (!m) return fail(errc::invalid_input, m.error_value().message);
    return m;
  }

  void routes() {
    main.Get("/v1/info", [this](const httplib::Request&, httplib::Response& res) {
      ++requests;
      WorldInfo info;
      info.simulator = "spotter-tabletop";
      for (const char* camera : sim::TabletopWorld::cameras)
        info.cameras.push_back(CameraSpec{camera, options.image_px, options.image_px});
      info.control_rate_hz = sim::TabletopWorld::control_rate_hz;
      info.scales = sim::action_scales();
      for (const auto& t : sim::builtin_tasks())  // one-arm tasks: the protocol's per-step rows carry arm 0
        if (t.arms == 1) info.tasks.push_back(TaskInfo{t.id, t.instruction, t.official_steps});
      if (!sim::builtin_tasks().empty()) info.workspace = sim::executor_limits(sim::builtin_tasks().front()).workspace;
      info.max_sessions = options.max_sessions;
      info.truth = true;
      res.set_content(info_json(info), "application/json");
    });

    main.Post("/v1/sessions", [this](const httplib::Request& req, httplib::Response& res) {
      ++requests;
      constexpr std::string_view method = "reset";
      auto m = request(req, method);
      if (!m) return reply_error(res, method, Refusal{400, "invalid_input", m.error_value().message});
      const json::Value* task = m->field("task");
      auto seed = integer_field(*m, "seed", method);
      auto episode = integer_field(*m, "episode", method);
      if (task == nullptr || !task->is_string())
        return reply_error(res, method, Refusal{400, "invalid_input", "__metadata__ has no string 'task'"});
      if (!seed || !episode || *seed < 0 || *episode < 0)
        return reply_error(res, method, Refusal{400, "invalid_input", "'seed' and 'episode' must be integers >= 0"});
      auto spec = sim::find_task(task->string());
      if (!spec) return reply_error(res, method, Refusal{400, "unknown_task", spec.error_value().message});
      if (spec->arms != 1)
        return reply_error(res, method,
                           Refusal{400, "unknown_task",
                                   fmt::format("task {} has {} arms; this server serves one-arm tasks (its /v1/info "
                                               "lists them); run it in-process",
                                               spec->id, spec->arms)});
      {
        std::lock_guard lock(sessions_mutex);
        const auto now = steady::now();
        std::erase_if(sessions, [&](const auto& entry) {
          std::unique_lock session_lock(entry.second->mutex, std::try_to_lock);
          return session_lock.owns_lock() && now - entry.second->last_used > options.idle_timeout;
        });
        if (static_cast<int>(sessions.size()) >= options.max_sessions)
          return reply_error(
              res, method,
              Refusal{503, "too_many_sessions", fmt::format("{} sessions are open (--max-sessions)", sessions.size())});
      }
      auto session = std::make_shared<Session>();
      session->render = boolean_field(*m, "render", true);
      sim::WorldOptions world_options;
      world_options.image_px = options.image_px;
      world_options.render = session->render;
      auto world = sim::TabletopWorld::create(
          *spec, sim::environment_seed(static_cast<std::uint64_t>(*seed), static_cast<std::uint64_t>(*episode)),
          world_options);
      if (!world) return reply_error(res, method, Refusal{500, "simulator_error", world.error_value().message});
      session->world = std::move(*world);
      auto arrays = observation(*session, *m);
      if (!arrays) return reply_error(res, method, Refusal{500, "simulator_error", arrays.error_value().message});
      const std::string id = fmt::format("s{}", next_session++);
      const std::int64_t step = session->world->steps();
      {
        std::lock_guard lock(sessions_mutex);
        sessions.emplace(id, std::move(session));
      }
      reply_npz(res, fmt::format("\"session\":\"{}\",\"step\":{}", id, step), std::move(*arrays));
    });

    main.Delete(R"(/v1/sessions/([A-Za-z0-9_-]+))", [this](const httplib::Request& req, httplib::Response& res) {
      ++requests;
      std::shared_ptr<Session> closed;
      {
        std::lock_guard lock(sessions_mutex);
        auto it = sessions.find(req.matches[1]);
        if (it == sessions.end())
          return reply_error(
              res, "close",
              Refusal{404, "unknown_session", fmt::format("no session '{}'", std::string(req.matches[1]))});
        closed = std::move(it->second);
        sessions.erase(it);
      }
      std::lock_guard lock(closed->mutex);  // the world goes once no request uses it
      closed->world.reset();
      res.set_content(R"({"closed":true})", "application/json");
    });

    main.Post(R"(/v1/sessions/([A-Za-z0-9_-]+)/observe)", [this](const httplib::Request& req, httplib::Response& res) {
      auto m = request(req, "observe");
      if (!m) return reply_error(res, "observe", Refusal{400, "invalid_input", m.error_value().message});
      with_session(req, res, "observe", [&](Session& s) -> std::optional<Refusal> {
        auto arrays = observation(s, *m);
        if (!arrays) return Refusal{500, "simulator_error", arrays.error_value().message};
        reply_npz(res, fmt::format("\"step\":{}", s.world->steps()), std::move(*arrays));
        return std::nullopt;
      });
    });

    main.Post(R"(/v1/sessions/([A-Za-z0-9_-]+)/step)", [this](const httplib::Request& req, httplib::Response& res) {
      constexpr std::string_view method = "step";
      auto m = request(req, method);
      if (!m) return reply_error(res, method, Refusal{400, "invalid_input", m.error_value().message});
      const Array* actions = m->find("actions");
      if (actions == nullptr || actions->dtype != DType::f8 || actions->shape.size() != 2 || actions->shape[1] != 7 ||
          actions->shape[0] < 0 || actions->shape[0] > 4096)
        return reply_error(res, method, Refusal{400, "invalid_input", "'actions' is not float64 [n <= 4096, 7]"});
      for (std::int64_t i = 0; i < actions->elements(); ++i)
        if (!std::isfinite(actions->number(i)))
          return reply_error(res, method,
                             Refusal{400, "invalid_input", fmt::format("'actions' row {} holds NaN or inf", i / 7)});
      const std::int64_t n = actions->shape[0];
      std::vector<std::int64_t> frames_after;
      if (const json::Value* f = m->field("frames_after")) {
        if (!f->is_array() || f->array().size() > 16)
          return reply_error(res, method, Refusal{400, "invalid_input", "'frames_after' is not a list of <= 16 steps"});
        for (const auto& k : f->array()) {
          if (!k.is_number() || k.number() < 0 || k.number() > static_cast<double>(n) ||
              k.number() != std::floor(k.number()))
            return reply_error(
                res, method,
                Refusal{400, "invalid_input", fmt::format("'frames_after' holds a step outside 0..{}", n)});
          frames_after.push_back(static_cast<std::int64_t>(k.number()));
        }
      }
      with_session(req, res, method, [&](Session& s) -> std::optional<Refusal> {
        sim::TabletopWorld& w = *s.world;
        std::vector<double> poses, apertures, forces, commands;
        std::string steps;
        std::vector<NamedArray> out;
        std::string frames_meta;
        int frame_count = 0;
        auto record = [&](std::int64_t after) -> std::optional<Refusal> {
          const ArmState a = w.arm();
          const Eigen::Matrix4d p = a.ee_pose.matrix();
          for (int r = 0; r < 4; ++r)
            for (int c = 0; c < 4; ++c) poses.push_back(p(r, c));
          apertures.push_back(a.aperture_mm);
          forces.push_back(a.contact_force_n);
          commands.push_back(w.gripper_command());
          const std::int64_t step = w.steps();
          steps.append(reinterpret_cast<const char*>(&step), sizeof step);
          if (std::find(frames_after.begin(), frames_after.end(), after) == frames_after.end() || !s.render)
            return std::nullopt;
          const int k = frame_count++;
          frames_meta += fmt::format("{}{{\"after\":{},\"step\":{}}}", frames_meta.empty() ? "" : ",", after, step);
          for (const char* camera : sim::TabletopWorld::cameras) {
            auto view = w.render(camera);
            if (!view) return Refusal{500, "simulator_error", view.error_value().message};
            out.push_back({fmt::format("frame/{}/image/{}", k, camera), image_array(view->rgb)});
          }
          return std::nullopt;
        };
        if (auto refused = record(0)) return refused;
        for (std::int64_t i = 0; i < n; ++i) {
          Eigen::Matrix<double, 7, 1> a;
          for (int j = 0; j < 7; ++j) a[j] = actions->number(i * 7 + j);
          w.step(a);
          if (auto refused = record(i + 1)) return refused;
        }
        out.push_back({"ee_pose", Array::from_doubles(poses, {n + 1, 4, 4})});
        out.push_back({"aperture_mm", Array::from_doubles(apertures, {n + 1})});
        out.push_back({"force_n", Array::from_doubles(forces, {n + 1})});
        out.push_back({"gripper_command", Array::from_doubles(commands, {n + 1})});
        out.push_back({"step", Array::from_bytes(DType::i8, {n + 1}, std::move(steps))});
        put_state(out, w);
        reply_npz(res, fmt::format("\"step\":{},\"frames\":[{}]", w.steps(), frames_meta), std::move(out));
        return std::nullopt;
      });
    });

    main.Post(R"(/v1/sessions/([A-Za-z0-9_-]+)/servo)", [this](const httplib::Request& req, httplib::Response& res) {
      constexpr std::string_view method = "servo";
      auto m = request(req, method);
      if (!m) return reply_error(res, method, Refusal{400, "invalid_input", m.error_value().message});
      // The same conversion as the in-process TabletopEnv::servo (one arm; a command for another arm is refused).
      Eigen::Matrix<double, 7, 1> action = Eigen::Matrix<double, 7, 1>::Zero();
      for (const auto& entry : m->arrays) {
        if (entry.name == "__metadata__") continue;
        if (entry.name.rfind("arm/0/", 0) != 0)
          return reply_error(
              res, method,
              Refusal{400, "invalid_input", fmt::format("'{}': this world has one arm, arm 0", entry.name)});
      }
      const Array* dp = m->find("arm/0/delta_position_m");
      const Array* dr = m->find("arm/0/delta_rotation_rad");
      const Array* g = m->find("arm/0/gripper");
      if (dp == nullptr || dr == nullptr || g == nullptr || dp->dtype != DType::f8 || dr->dtype != DType::f8 ||
          g->dtype != DType::f8 || dp->elements() != 3 || dr->elements() != 3 || g->elements() != 1)
        return reply_error(res, method,
                           Refusal{400, "invalid_input",
                                   "servo needs float64 arm/0/delta_position_m [3], arm/0/delta_rotation_rad [3] and "
                                   "arm/0/gripper []"});
      for (int i = 0; i < 3; ++i) action[i] = dp->number(i) / sim::TabletopWorld::translation_scale_m;
      action[5] = dr->number(2) / sim::TabletopWorld::rotation_scale_rad;
      action[6] = g->number(0);
      if (!action.allFinite())
        return reply_error(res, method, Refusal{400, "invalid_input", "the command holds NaN or inf"});
      with_session(req, res, method, [&](Session& s) -> std::optional<Refusal> {
        s.world->step(action);
        std::vector<NamedArray> out;
        put_state(out, *s.world);
        reply_npz(res, fmt::format("\"step\":{}", s.world->steps()), std::move(out));
        return std::nullopt;
      });
    });

    main.Post(R"(/v1/sessions/([A-Za-z0-9_-]+)/depth)", [this](const httplib::Request& req, httplib::Response& res) {
      constexpr std::string_view method = "depth";
      auto m = request(req, method);
      if (!m) return reply_error(res, method, Refusal{400, "invalid_input", m.error_value().message});
      const json::Value* camera = m->field("camera");
      if (camera == nullptr || !camera->is_string())
        return reply_error(res, method, Refusal{400, "invalid_input", "__metadata__ has no string 'camera'"});
      with_session(req, res, method, [&](Session& s) -> std::optional<Refusal> {
        if (!s.render) return Refusal{409, "not_rendering", "the session was opened with render = false"};
        auto view = s.world->render(camera->string());
        if (!view) return Refusal{400, "unknown_camera", view.error_value().message};
        std::vector<NamedArray> out;
        out.push_back({"depth/" + camera->string(), depth_array(view->depth)});
        put_state(out, *s.world);
        reply_npz(res, fmt::format("\"step\":{}", s.world->steps()), std::move(out));
        return std::nullopt;
      });
    });

    main.Post(R"(/v1/sessions/([A-Za-z0-9_-]+)/snapshot)", [this](const httplib::Request& req, httplib::Response& res) {
      with_session(req, res, "snapshot", [&](Session& s) -> std::optional<Refusal> {
        if (s.snapshots.size() >= 64) return Refusal{409, "too_many_snapshots", "a session keeps at most 64 snapshots"};
        const std::string id = fmt::format("snap{}", s.next_snapshot++);
        s.snapshots[id] = s.world->snapshot();
        reply_npz(res, fmt::format("\"snapshot\":\"{}\"", id), {});
        return std::nullopt;
      });
    });

    main.Post(R"(/v1/sessions/([A-Za-z0-9_-]+)/restore)", [this](const httplib::Request& req, httplib::Response& res) {
      auto m = request(req, "restore");
      if (!m) return reply_error(res, "restore", Refusal{400, "invalid_input", m.error_value().message});
      const json::Value* snap = m->field("snapshot");
      if (snap == nullptr || !snap->is_string())
        return reply_error(res, "restore", Refusal{400, "invalid_input", "__metadata__ has no string 'snapshot'"});
      with_session(req, res, "restore", [&](Session& s) -> std::optional<Refusal> {
        auto it = s.snapshots.find(snap->string());
        if (it == s.snapshots.end())
          return Refusal{404, "unknown_snapshot",
                         fmt::format("no snapshot '{}' in this session", printable_excerpt(snap->string(), 60))};
        s.world->restore(it->second);
        std::vector<NamedArray> out;
        put_state(out, *s.world);
        reply_npz(res, fmt::format("\"step\":{}", s.world->steps()), std::move(out));
        return std::nullopt;
      });
    });

    // The oracle port: the harness's success predicate, and the scripted stand-in's privileged state.
    oracle.Get(R"(/v1/sessions/([A-Za-z0-9_-]+)/success)", [this](const httplib::Request& req, httplib::Response& res) {
      with_session(req, res, "success", [&](Session& s) -> std::optional<Refusal> {
        res.set_content(fmt::format(R"({{"protocol":"{}","version":{},"success":{}}})", protocol_name, protocol_version,
                                    s.world->task_succeeded() ? "true" : "false"),
                        "application/json");
        return std::nullopt;
      });
    });
    oracle.Get(R"(/v1/sessions/([A-Za-z0-9_-]+)/truth)", [this](const httplib::Request& req, httplib::Response& res) {
      with_session(req, res, "truth", [&](Session& s) -> std::optional<Refusal> {
        std::vector<NamedArray> out;
        put_truth(out, sim::truth_of(*s.world));
        reply_npz(res, fmt::format("\"step\":{}", s.world->steps()), std::move(out));
        return std::nullopt;
      });
    });

    for (httplib::Server* server : {&main, &oracle}) {
      server->set_payload_max_length(max_body_bytes);
      server->set_tcp_nodelay(true);  // replies are written as headers, then body: Nagle would hold the body ~40 ms
      if (options.log_requests)
        server->set_logger([](const httplib::Request& q, const httplib::Response& r) {
          std::fprintf(stderr, "%s %s -> %d (%zu bytes in, %zu out)\n", q.method.c_str(), q.path.c_str(), r.status,
                       q.body.size(), r.body.size());
        });
      server->set_error_handler([this](const httplib::Request& req, httplib::Response& res) {
        if (!res.body.empty()) return;  // a handler's own error reply
        ++requests;
        res.set_content(error_json(req.path, res.status == 404 ? "unknown_method" : "http_error",
                                   fmt::format("{} {}: HTTP {}", req.method, req.path, res.status)),
                        "application/json");
      });
      server->set_exception_handler([](const httplib::Request& req, httplib::Response& res, std::exception_ptr e) {
        std::string what = "unknown exception";
        try {
          std::rethrow_exception(e);
        } catch (const std::exception& x) {
          what = x.what();
        } catch (...) {
        }
        res.status = 500;
        res.set_content(error_json(req.path, "simulator_error", what), "application/json");
      });
      const int threads = options.threads;
      server->new_task_queue = [threads] { return new httplib::ThreadPool(static_cast<std::size_t>(threads)); };
    }
  }
};

WorldServer::WorldServer(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

result<std::unique_ptr<WorldServer>> WorldServer::start(const WorldServerOptions& options) {
  if (options.max_sessions < 1 || options.threads < 1 || (options.image_px != 128 && options.image_px != 256))
    return fail(errc::invalid_input, "serve-world: max_sessions and threads must be >= 1, image_px 128 or 256");
  auto impl = std::make_unique<Impl>();
  impl->options = options;
  impl->routes();
  const auto bind = [&](httplib::Server& s, int port, std::string_view what) -> result<int> {
    const int bound = port == 0 ? s.bind_to_any_port(options.host) : (s.bind_to_port(options.host, port) ? port : -1);
    if (bound <= 0)
      return fail(errc::unavailable, fmt::format("serve-world: cannot listen on {}:{} ({})", options.host, port, what));
    return bound;
  };
  auto port = bind(impl->main, options.port, "the protocol's port");
  if (!port) return unexpected{port.error_value()};
  auto oracle_port = bind(impl->oracle, options.oracle_port, "the oracle port");
  if (!oracle_port) return unexpected{oracle_port.error_value()};
  impl->port = *port;
  impl->oracle_port = *oracle_port;
  Impl* raw = impl.get();
  impl->main_thread = std::thread([raw] { raw->main.listen_after_bind(); });
  impl->oracle_thread = std::thread([raw] { raw->oracle.listen_after_bind(); });
  return std::unique_ptr<WorldServer>(new WorldServer(std::move(impl)));
}

WorldServer::~WorldServer() {
  impl_->main.stop();
  impl_->oracle.stop();
  if (impl_->main_thread.joinable()) impl_->main_thread.join();
  if (impl_->oracle_thread.joinable()) impl_->oracle_thread.join();
  std::lock_guard lock(impl_->sessions_mutex);
  impl_->sessions.clear();
}

int WorldServer::port() const noexcept { return impl_->port; }
int WorldServer::oracle_port() const noexcept { return impl_->oracle_port; }
std::string WorldServer::url() const { return fmt::format("http://{}:{}", impl_->options.host, impl_->port); }
std::string WorldServer::oracle_url() const {
  return fmt::format("http://{}:{}", impl_->options.host, impl_->oracle_port);
}
std::size_t WorldServer::sessions() const {
  std::lock_guard lock(impl_->sessions_mutex);
  return impl_->sessions.size();
}
std::size_t WorldServer::requests() const { return impl_->requests.load(); }

}  // namespace spotter::simservice
