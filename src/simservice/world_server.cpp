// `spotter serve-world` (include/spotter/backends/simservice/world_server.hpp): the protocol's routes over the
// asynchronous HTTP/1.1 server of src/simservice/http_server.cpp (one io thread reads and writes every connection
// under whole-header and whole-body deadlines; each request runs on a worker thread, since every call of a simulator
// is CPU-bound and may block). Why that server is hand-written rather than cpp-httplib: see its header comment.
#include "spotter/backends/simservice/world_server.hpp"

#include <fmt/format.h>
#include <malloc.h>

#include <asio/post.hpp>
#include <asio/thread_pool.hpp>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <future>
#include <map>
#include <mutex>
#include <thread>

#include "http_server.hpp"
#include "spotter/backends/policy/scripted_tabletop_policy.hpp"
#include "spotter/backends/sim/tabletop_env.hpp"
#include "spotter/backends/simservice/protocol.hpp"
#include "spotter/codec/json_escape.hpp"
#include "spotter/codec/utf8.hpp"

namespace spotter::simservice {
namespace {

using npz::Array;
using npz::DType;
using npz::NamedArray;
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

void set_content(http::Response& res, std::string body, std::string_view content_type) {
  res.body = std::move(body);
  res.content_type = std::string(content_type);
}

void reply_error(http::Response& res, std::string_view method, const Refusal& r) {
  res.status = r.status;
  set_content(res, error_json(method, r.code, r.message), "application/json");
}

void reply_npz(http::Response& res, std::string_view meta_fields, std::vector<NamedArray> arrays) {
  res.status = 200;
  set_content(res, encode_message(meta_fields, std::move(arrays)), npz_content_type);
}

/// "/v1/sessions/<id>" (verb "") or "/v1/sessions/<id>/<verb>", the id of [A-Za-z0-9_-]+; nullopt otherwise.
struct SessionPath {
  std::string id;
  std::string_view verb;
};
std::optional<SessionPath> session_path(std::string_view path) {
  constexpr std::string_view prefix = "/v1/sessions/";
  if (path.substr(0, prefix.size()) != prefix) return std::nullopt;
  path.remove_prefix(prefix.size());
  const auto slash = path.find('/');
  const std::string_view id = path.substr(0, slash);
  if (id.empty() || id.find_first_not_of("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_-") !=
                        std::string_view::npos)
    return std::nullopt;
  if (slash == std::string_view::npos) return SessionPath{std::string(id), {}};
  const std::string_view verb = path.substr(slash + 1);
  if (verb.empty() || verb.find_first_not_of("abcdefghijklmnopqrstuvwxyz") != std::string_view::npos)
    return std::nullopt;
  return SessionPath{std::string(id), verb};
}

void put_cameras(std::vector<NamedArray>& out, const sim::TabletopWorld& world) {
  for (const char* camera : sim::TabletopWorld::cameras)
    if (auto model = world.camera_model(camera)) put_camera(out, camera, *model);
}

void put_state(std::vector<NamedArray>& out, const sim::TabletopWorld& world) {
  put_arm(out, 0, world.arm(), world.gripper_command());
  put_cameras(out, world);
}

/// Runs `f` on `thread` (a pool of one thread) and waits for it; inline when called there.
template <class F>
void run_on(asio::thread_pool& thread, F f) {
  if (thread.get_executor().running_in_this_thread()) return f();
  std::packaged_task<void()> job(std::move(f));
  auto done = job.get_future();
  asio::post(thread, std::move(job));
  done.get();  // the calling worker waits: its request needs what `f` does
}

/// A camera's view, rendered on the world thread (see WorldServer::Impl::world_thread).
result<sim::RenderedView> render_on(asio::thread_pool& world_thread, sim::TabletopWorld& w, std::string_view camera) {
  std::optional<result<sim::RenderedView>> view;
  run_on(world_thread, [&] { view.emplace(w.render(camera)); });
  return std::move(*view);
}

/// An observation: the arm, the camera models and, when asked and rendered, the three cameras' images and the
/// depth of the cameras named in the request's "depth" list.
result<std::vector<NamedArray>> observation(asio::thread_pool& world_thread, Session& s, const Message& request) {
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
    auto view = render_on(world_thread, *s.world, camera);
    if (!view) return unexpected{view.error()};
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
  int port = 0, oracle_port = 0;
  mutable std::mutex sessions_mutex;
  std::map<std::string, std::shared_ptr<Session>> sessions;
  std::atomic<std::uint64_t> next_session{1};
  std::atomic<std::size_t> requests{0};

  // Every world is created, rendered and destroyed on this one thread; its physics steps on the workers. GL work
  // is serialised process-wide by the world anyway (tabletop_world.cpp's gl_lock), so no rendering that ran in
  // parallel before is serialised now. Why: glibc gives each thread a malloc arena of its own, and a world's GL
  // context and buffers (~20 MB) allocated and freed by whichever workers served its requests left each worker's
  // arena holding that much free memory, fragmented differently from one session to the next. RSS rose by 80 MB
  // over 5,000 sessions opened and closed, by 110 MB over 2,000 that also observed and stepped, with nothing
  // leaked (LeakSanitizer: only Mesa's own ~160 bytes per GL context, suppressed in tests/sanitizers/lsan.supp;
  // mallinfo2: ~1-2 MB in use between sessions). With one arena for what worlds hold, their free memory is reused
  // session after session. Measured by tests/simservice/hostile_clients_test.cpp, "[rss]".
  asio::thread_pool world_thread{1};
  template <class F>
  void on_world_thread(F f) {
    run_on(world_thread, std::move(f));
  }
  // And after a world is destroyed, the free memory of every arena goes back to the system (malloc_trim(0), on the
  // world thread before the close is answered: ~10 ms per session). Without it RSS still crept up by ~15 MB over
  // 5,000 sessions (pages pinned by what outlives a world, such as Mesa's bytes); trimming at most once a second
  // instead let it rise by 30%. With both, RSS stays within 0-5% of its level after the first 100 sessions.
  static void world_destroyed() {
#if defined(__GLIBC__)
    malloc_trim(0);
#endif
  }

  std::shared_ptr<Session> find(const std::string& id) {
    std::lock_guard lock(sessions_mutex);
    auto it = sessions.find(id);
    return it == sessions.end() ? nullptr : it->second;
  }

  // Runs `body` on the session named in the path, with the session's lock held; errors become replies.
  template <class Body>
  void with_session(const std::string& id, http::Response& res, std::string_view method, Body body) {
    ++requests;
    std::shared_ptr<Session> s = find(id);
    std::unique_lock lock = s == nullptr ? std::unique_lock<std::mutex>() : std::unique_lock(s->mutex);
    if (s == nullptr || s->world == nullptr)  // none, or closed while this request waited for it
      return reply_error(res, method,
                         Refusal{404, "unknown_session",
                                 fmt::format("no session '{}' (closed, idle too long, or the server restarted)", id)});
    s->last_used = steady::now();
    std::optional<Refusal> refused = body(*s);
    if (refused) reply_error(res, method, *refused);
  }

  // Decodes a request body; a refusal when it is not a valid message.
  static result<Message> request(const http::Request& req, std::string_view method) {
    auto m = decode_message(method, req.body);
    if (!m) return fail(errc::invalid_input, m.error().message);
    return m;
  }

  void info(http::Response& res) {
    ++requests;
    WorldInfo info;
    info.simulator = "spotter-tabletop";
    for (const char* camera : sim::TabletopWorld::cameras)
      info.cameras.push_back(CameraSpec{camera, options.image_px, options.image_px});
    info.control_rate_hz = sim::TabletopWorld::control_rate_hz;
    info.scales = sim::action_scales();
    for (const auto& t : sim::builtin_tasks())  // one-arm tasks: the protocol's per-step rows carry arm 0
      if (t.arms == 1) info.tasks.push_back(TaskInfo{t.id, t.instruction, t.official_steps, t.object});
    if (!sim::builtin_tasks().empty()) info.workspace = sim::executor_limits(sim::builtin_tasks().front()).workspace;
    info.max_sessions = options.max_sessions;
    info.truth = true;
    info.grasp = true;
    set_content(res, info_json(info), "application/json");
  }

  void reset(const http::Request& req, http::Response& res) {
    ++requests;
    constexpr std::string_view method = "reset";
    auto m = request(req, method);
    if (!m) return reply_error(res, method, Refusal{400, "invalid_input", m.error().message});
    const json::Value* task = m->field("task");
    auto seed = integer_field(*m, "seed", method);
    auto episode = integer_field(*m, "episode", method);
    if (task == nullptr || !task->is_string())
      return reply_error(res, method, Refusal{400, "invalid_input", "__metadata__ has no string 'task'"});
    if (!seed || !episode || *seed < 0 || *episode < 0)
      return reply_error(res, method, Refusal{400, "invalid_input", "'seed' and 'episode' must be integers >= 0"});
    auto spec = sim::find_task(task->string());
    if (!spec) return reply_error(res, method, Refusal{400, "unknown_task", spec.error().message});
    if (spec->arms != 1)
      return reply_error(res, method,
                         Refusal{400, "unknown_task",
                                 fmt::format("task {} has {} arms; this server serves one-arm tasks (its /v1/info "
                                             "lists them); run it in-process",
                                             spec->id, spec->arms)});
    std::vector<std::shared_ptr<Session>> idle;
    {
      std::lock_guard lock(sessions_mutex);
      const auto now = steady::now();
      std::erase_if(sessions, [&](const auto& entry) {
        std::unique_lock session_lock(entry.second->mutex, std::try_to_lock);
        const bool unused = session_lock.owns_lock() && now - entry.second->last_used > options.idle_timeout;
        if (unused) idle.push_back(entry.second);
        return unused;
      });
      if (static_cast<int>(sessions.size()) >= options.max_sessions)
        return reply_error(
            res, method,
            Refusal{503, "too_many_sessions", fmt::format("{} sessions are open (--max-sessions)", sessions.size())});
    }
    for (const auto& closed : idle) {  // as close() does
      std::lock_guard lock(closed->mutex);
      on_world_thread([&] {
        closed->world.reset();
        world_destroyed();
      });
    }
    auto session = std::make_shared<Session>();
    session->render = boolean_field(*m, "render", true);
    sim::WorldOptions world_options;
    world_options.image_px = options.image_px;
    world_options.render = session->render;
    std::optional<Refusal> refused;
    std::optional<std::vector<NamedArray>> arrays;
    on_world_thread([&] {  // the world and its first images (its GL context) come from the world thread's arena
      auto world = sim::TabletopWorld::create(
          *spec, sim::environment_seed(static_cast<std::uint64_t>(*seed), static_cast<std::uint64_t>(*episode)),
          world_options);
      if (!world) {
        refused = Refusal{500, "simulator_error", world.error().message};
        return;
      }
      session->world = std::move(*world);
      auto observed = observation(world_thread, *session, *m);
      if (!observed) {
        session->world.reset();
        refused = Refusal{500, "simulator_error", observed.error().message};
        return;
      }
      arrays = std::move(*observed);
    });
    if (refused) return reply_error(res, method, *refused);
    const std::string id = fmt::format("s{}", next_session++);
    const std::int64_t step = session->world->steps();
    {
      std::lock_guard lock(sessions_mutex);
      sessions.emplace(id, std::move(session));
    }
    reply_npz(res, fmt::format("\"session\":\"{}\",\"step\":{}", id, step), std::move(*arrays));
  }

  void close(const std::string& id, http::Response& res) {
    ++requests;
    std::shared_ptr<Session> closed;
    {
      std::lock_guard lock(sessions_mutex);
      auto it = sessions.find(id);
      if (it == sessions.end())
        return reply_error(res, "close", Refusal{404, "unknown_session", fmt::format("no session '{}'", id)});
      closed = std::move(it->second);
      sessions.erase(it);
    }
    std::lock_guard lock(closed->mutex);  // the world goes once no request uses it
    on_world_thread([&] {
      closed->world.reset();
      world_destroyed();
    });
    set_content(res, R"({"closed":true})", "application/json");
  }

  void observe(const http::Request& req, const std::string& id, http::Response& res) {
    auto m = request(req, "observe");
    if (!m) return reply_error(res, "observe", Refusal{400, "invalid_input", m.error().message});
    with_session(id, res, "observe", [&](Session& s) -> std::optional<Refusal> {
      auto arrays = observation(world_thread, s, *m);
      if (!arrays) return Refusal{500, "simulator_error", arrays.error().message};
      reply_npz(res, fmt::format("\"step\":{}", s.world->steps()), std::move(*arrays));
      return std::nullopt;
    });
  }

  void step(const http::Request& req, const std::string& id, http::Response& res) {
    constexpr std::string_view method = "step";
    auto m = request(req, method);
    if (!m) return reply_error(res, method, Refusal{400, "invalid_input", m.error().message});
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
              res, method, Refusal{400, "invalid_input", fmt::format("'frames_after' holds a step outside 0..{}", n)});
        frames_after.push_back(static_cast<std::int64_t>(k.number()));
      }
    }
    with_session(id, res, method, [&](Session& s) -> std::optional<Refusal> {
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
          auto view = render_on(world_thread, w, camera);
          if (!view) return Refusal{500, "simulator_error", view.error().message};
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
  }

  void servo(const http::Request& req, const std::string& id, http::Response& res) {
    constexpr std::string_view method = "servo";
    auto m = request(req, method);
    if (!m) return reply_error(res, method, Refusal{400, "invalid_input", m.error().message});
    // The same conversion as the in-process TabletopEnv::servo (one arm; a command for another arm is refused).
    Eigen::Matrix<double, 7, 1> action = Eigen::Matrix<double, 7, 1>::Zero();
    for (const auto& entry : m->arrays) {
      if (entry.name == "__metadata__") continue;
      if (entry.name.rfind("arm/0/", 0) != 0)
        return reply_error(
            res, method, Refusal{400, "invalid_input", fmt::format("'{}': this world has one arm, arm 0", entry.name)});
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
    with_session(id, res, method, [&](Session& s) -> std::optional<Refusal> {
      s.world->step(action);
      std::vector<NamedArray> out;
      put_state(out, *s.world);
      reply_npz(res, fmt::format("\"step\":{}", s.world->steps()), std::move(out));
      return std::nullopt;
    });
  }

  void depth(const http::Request& req, const std::string& id, http::Response& res) {
    constexpr std::string_view method = "depth";
    auto m = request(req, method);
    if (!m) return reply_error(res, method, Refusal{400, "invalid_input", m.error().message});
    const json::Value* camera = m->field("camera");
    if (camera == nullptr || !camera->is_string())
      return reply_error(res, method, Refusal{400, "invalid_input", "__metadata__ has no string 'camera'"});
    with_session(id, res, method, [&](Session& s) -> std::optional<Refusal> {
      if (!s.render) return Refusal{409, "not_rendering", "the session was opened with render = false"};
      auto view = render_on(world_thread, *s.world, camera->string());
      if (!view) return Refusal{400, "unknown_camera", view.error().message};
      std::vector<NamedArray> out;
      out.push_back({"depth/" + camera->string(), depth_array(view->depth)});
      put_state(out, *s.world);
      reply_npz(res, fmt::format("\"step\":{}", s.world->steps()), std::move(out));
      return std::nullopt;
    });
  }

  void snapshot(const std::string& id, http::Response& res) {
    with_session(id, res, "snapshot", [&](Session& s) -> std::optional<Refusal> {
      if (s.snapshots.size() >= 64) return Refusal{409, "too_many_snapshots", "a session keeps at most 64 snapshots"};
      const std::string id = fmt::format("snap{}", s.next_snapshot++);
      s.snapshots[id] = s.world->snapshot();
      reply_npz(res, fmt::format("\"snapshot\":\"{}\"", id), {});
      return std::nullopt;
    });
  }

  void restore(const http::Request& req, const std::string& id, http::Response& res) {
    auto m = request(req, "restore");
    if (!m) return reply_error(res, "restore", Refusal{400, "invalid_input", m.error().message});
    const json::Value* snap = m->field("snapshot");
    if (snap == nullptr || !snap->is_string())
      return reply_error(res, "restore", Refusal{400, "invalid_input", "__metadata__ has no string 'snapshot'"});
    with_session(id, res, "restore", [&](Session& s) -> std::optional<Refusal> {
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
  }

  // The oracle port: the harness's success predicate, and the scripted stand-in's privileged state.
  void success(const std::string& id, http::Response& res) {
    with_session(id, res, "success", [&](Session& s) -> std::optional<Refusal> {
      set_content(res,
                  fmt::format(R"({{"protocol":"{}","version":{},"success":{}}})", protocol_name, protocol_version,
                              s.world->task_succeeded() ? "true" : "false"),
                  "application/json");
      return std::nullopt;
    });
  }
  void truth(const std::string& id, http::Response& res) {
    with_session(id, res, "truth", [&](Session& s) -> std::optional<Refusal> {
      std::vector<NamedArray> out;
      put_truth(out, policy::truth_of(*s.world));
      reply_npz(res, fmt::format("\"step\":{}", s.world->steps()), std::move(out));
      return std::nullopt;
    });
  }

  void grasp(const std::string& id, http::Response& res) {
    with_session(id, res, "grasp", [&](Session& s) -> std::optional<Refusal> {
      const sim::TaskSpec& task = s.world->task();
      if (task.object.empty()) return Refusal{409, "no_object", fmt::format("task {} has no object to grasp", task.id)};
      std::vector<NamedArray> out;
      put_grasp(out, s.world->object_position(task.object), s.world->object_held(task.object, 0));
      put_arm(out, 0, s.world->arm(), s.world->gripper_command());
      std::string meta = fmt::format("\"step\":{},\"object\":", s.world->steps());
      append_json_string(meta, task.object);
      reply_npz(res, meta, std::move(out));
      return std::nullopt;
    });
  }

  // An unknown path or method: the reply cpp-httplib's error handler gave before.
  http::Response not_found(const http::Request& req) {
    ++requests;
    http::Response res;
    res.status = 404;
    set_content(res, error_json(req.path, "unknown_method", fmt::format("{} {}: HTTP 404", req.method, req.path)),
                "application/json");
    return res;
  }

  http::Response route_main(const http::Request& req) {
    http::Response res;
    const bool get = req.method == "GET" || req.method == "HEAD", post = req.method == "POST";
    if (req.path == "/v1/info" && get) {
      info(res);
    } else if (req.path == "/v1/sessions" && post) {
      reset(req, res);
    } else if (auto p = session_path(req.path); p && p->verb.empty() && req.method == "DELETE") {
      close(p->id, res);
    } else if (p && post && p->verb == "observe") {
      observe(req, p->id, res);
    } else if (p && post && p->verb == "step") {
      step(req, p->id, res);
    } else if (p && post && p->verb == "servo") {
      servo(req, p->id, res);
    } else if (p && post && p->verb == "depth") {
      depth(req, p->id, res);
    } else if (p && post && p->verb == "snapshot") {
      snapshot(p->id, res);
    } else if (p && post && p->verb == "restore") {
      restore(req, p->id, res);
    } else {
      return not_found(req);
    }
    return res;
  }

  http::Response route_oracle(const http::Request& req) {
    http::Response res;
    const bool get = req.method == "GET" || req.method == "HEAD";
    if (auto p = session_path(req.path); p && get && p->verb == "success") {
      success(p->id, res);
    } else if (p && get && p->verb == "truth") {
      truth(p->id, res);
    } else if (p && get && p->verb == "grasp") {
      grasp(p->id, res);
    } else {
      return not_found(req);
    }
    return res;
  }

  // Declared last: it stops (and its workers finish their requests) before the sessions above go.
  std::unique_ptr<http::Server> server;
};

WorldServer::WorldServer(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

result<std::unique_ptr<WorldServer>> WorldServer::start(const WorldServerOptions& options) {
  if (options.max_sessions < 1 || options.threads < 1 || (options.image_px != 128 && options.image_px != 256))
    return fail(errc::invalid_input, "serve-world: max_sessions and threads must be >= 1, image_px 128 or 256");
  if (options.max_connections < 1 || options.header_timeout.count() <= 0 || options.body_timeout.count() <= 0)
    return fail(errc::invalid_input, "serve-world: max_connections must be >= 1, header and body timeouts > 0");
  auto impl = std::make_unique<Impl>();
  impl->options = options;
  http::Limits limits;
  limits.header_timeout = options.header_timeout;
  limits.body_timeout = options.body_timeout;
  limits.max_body_bytes = max_body_bytes;
  limits.max_connections = options.max_connections;
  http::Logger logger;
  if (options.log_requests)
    logger = [](const http::Request& q, const http::Response& r) {
      std::fprintf(stderr, "%s %s -> %d (%zu bytes in, %zu out)\n", q.method.c_str(), q.path.c_str(), r.status,
                   q.body.size(), r.body.size());
    };
  impl->server = std::make_unique<http::Server>(
      limits,
      [](std::string_view method, std::string_view code, std::string_view message) {
        return error_json(method, code, message);
      },
      std::move(logger));
  Impl* raw = impl.get();
  auto port = impl->server->listen(
      options.host, options.port, [raw](const http::Request& q) { return raw->route_main(q); }, options.threads,
      "the protocol's port");
  if (!port) return unexpected{port.error()};
  auto oracle_port = impl->server->listen(
      options.host, options.oracle_port, [raw](const http::Request& q) { return raw->route_oracle(q); },
      options.threads, "the oracle port");
  if (!oracle_port) return unexpected{oracle_port.error()};
  impl->port = *port;
  impl->oracle_port = *oracle_port;
  impl->server->start();
  return std::unique_ptr<WorldServer>(new WorldServer(std::move(impl)));
}

WorldServer::~WorldServer() {
  impl_->server->stop();  // no request runs from here on
  impl_->on_world_thread([this] {
    std::lock_guard lock(impl_->sessions_mutex);
    impl_->sessions.clear();
  });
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
