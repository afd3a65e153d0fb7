#pragma once
// A simulator behind the simulator-service protocol (docs/simulator-protocol.md) as a spotter Environment with
// CartesianControl and DepthSensing — `world.kind = "remote"` — over the async HTTP client of spotter::vlm.
// The service reports raw per-step state; the ChunkRecord is made here by the same ChunkRecorder the embedded
// world uses, so one chunk makes the same record either way. The success predicate lives on the service's other
// port and only RemoteOracle (the harness's) reads it.
//
// Failures: a transport error or a 5xx on observe/depth/success/truth is retried once (they are idempotent); a
// step or a servo is never resent (the arm may have moved). A dead service or a lost session ends the episode
// with env_failure and a message naming the method and the URL.
//
// On a VirtualClock, time stands still while a request is in flight (it counts as an offloaded job), so an
// evaluation through the protocol follows the same virtual schedule as the in-process world.
#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <map>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "spotter/backends/simservice/protocol.hpp"
#include "spotter/codec/json_escape.hpp"
#include "spotter/concepts.hpp"
#include "spotter/runtime/clock.hpp"
#include "spotter/transport/http.hpp"

namespace spotter::simservice {

struct RemoteOptions {
  std::string url;                              // the protocol's port: http://host:port
  duration timeout = std::chrono::seconds(30);  // one request, a whole chunk's physics and renders included
  bool record_frames = true;                    // frames at the middle and the end of every chunk
  bool pace_robot_time = true;                  // sleep steps / control rate after each chunk and servo step
  std::vector<std::string> depth_cameras;       // observe() also brings these cameras' depth
};

/// Counts what the protocol cost: requests, bytes and time on the wire (round trips, on the client's steady clock).
struct ProtocolStats {
  std::size_t requests = 0;
  std::size_t bytes_sent = 0;
  std::size_t bytes_received = 0;
  std::chrono::nanoseconds round_trips{0};
};

namespace detail {
/// Tells a clock that a request is in flight, for as long as it lives.
template <class Clock>
struct InFlight {
  Clock& clock;
  explicit InFlight(Clock& c) : clock(c) { clock.job_started(); }
  ~InFlight() { clock.job_finished(); }
  InFlight(const InFlight&) = delete;
  InFlight& operator=(const InFlight&) = delete;
};

/// One exchange with the service: the request, the status check, the decoded message. Errors name the method.
/// `Clock` is told the request is in flight (a virtual clock does not jump meanwhile).
template <class Clock>
task<result<Message>> exchange(transport::HttpClient& http, Clock& clock, transport::HttpRequest request,
                               std::string_view method, bool idempotent, ProtocolStats* stats,
                               bool json_reply = false) {
  const InFlight<Clock> in_flight(clock);
  for (int attempt = 0;; ++attempt) {
    const auto started = std::chrono::steady_clock::now();
    result<transport::HttpResponse> response = co_await http.send(request);
    if (stats != nullptr) {
      ++stats->requests;
      stats->bytes_sent += request.body.size();
      stats->round_trips += std::chrono::steady_clock::now() - started;
      if (response) stats->bytes_received += response->body.size();
    }
    const bool server_error = response && response->status >= 500;
    if ((!response || server_error) && idempotent && attempt == 0) continue;
    if (!response)
      co_return fail(errc::unavailable, fmt::format("simulator service, {}: {} ({}; has the service stopped?)", method,
                                                    request.url, response.error().message));
    if (response->status != 200) co_return unexpected{error_of_reply(method, response->status, response->body)};
    if (json_reply) {
      Message m;
      auto parsed = json::parse(response->body);
      if (!parsed || !parsed->is_object())
        co_return fail(errc::invalid_reply,
                       fmt::format("simulator service, {}: the reply is not a JSON object", method));
      if (const json::Value* v = parsed->find("version");
          v != nullptr && (!v->is_number() || v->number() != protocol_version))
        co_return fail(errc::invalid_reply,
                       fmt::format("simulator service, {}: the reply is not of version {}", method, protocol_version));
      m.meta = std::move(*parsed);
      co_return m;
    }
    co_return decode_message(method, response->body);
  }
}
}  // namespace detail

/// GET /v1/info, checking the protocol name and version.
template <class Clock>
task<result<WorldInfo>> fetch_info(transport::HttpClient& http, Clock& clock, std::string url, duration timeout) {
  transport::HttpRequest request;
  request.method = "GET";
  request.url = url + "/v1/info";
  request.timeout = timeout;
  const detail::InFlight<Clock> in_flight(clock);
  result<transport::HttpResponse> response = co_await http.send(request);
  if (!response)
    co_return fail(errc::unavailable,
                   fmt::format("simulator service, info: {} ({})", request.url, response.error().message));
  if (response->status != 200) co_return unexpected{error_of_reply("info", response->status, response->body)};
  co_return parse_info(response->body);
}

template <class Clock>
class RemoteEnv {
 public:
  RemoteEnv(transport::HttpClient& http, Clock& clock, RemoteOptions options, WorldInfo info)
      : http_(http), clock_(clock), options_(std::move(options)), info_(std::move(info)) {}
  RemoteEnv(const RemoteEnv&) = delete;
  RemoteEnv& operator=(const RemoteEnv&) = delete;

  /// Opens a session: the scene of TASK:SEED:EPISODE. `render` false: physics only (no images, no depth).
  task<result<void>> open(std::string_view task, std::uint64_t seed, std::uint64_t episode, bool render = true) {
    std::string fields = "\"task\":";
    append_json_string(fields, task);
    fields += fmt::format(",\"seed\":{},\"episode\":{},\"render\":{},\"images\":false", seed, episode,
                          render ? "true" : "false");
    auto m = co_await post("/v1/sessions", "reset", encode_message(fields, {}), false);
    if (!m) co_return unexpected{m.error()};
    const json::Value* id = m->field("session");
    if (id == nullptr || !id->is_string() || id->string().empty() || id->string().size() > 64 ||
        !std::all_of(id->string().begin(), id->string().end(),
                     [](char c) { return std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-'; }))
      co_return fail(errc::invalid_reply, "simulator service, reset: the reply names no valid 'session'");
    session_ = id->string();
    co_return remember_cameras(*m, "reset");
  }

  /// Closes the session (the service frees its world). Safe to call when none is open.
  task<result<void>> close() {
    if (session_.empty()) co_return ok();
    transport::HttpRequest request;
    request.method = "DELETE";
    request.url = options_.url + "/v1/sessions/" + session_;
    request.timeout = options_.timeout;
    session_.clear();
    auto m = co_await detail::exchange(http_, clock_, std::move(request), "close", true, &stats_, true);
    if (!m) co_return unexpected{m.error()};
    co_return ok();
  }

  task<result<Observation>> observe() {
    std::string fields = fmt::format("\"images\":{},\"depth\":[", options_.record_frames ? "true" : "false");
    for (std::size_t i = 0; i < options_.depth_cameras.size(); ++i) {
      if (i > 0) fields += ",";
      append_json_string(fields, options_.depth_cameras[i]);
    }
    fields += "]";
    auto m = co_await post(session_path("observe"), "observe", encode_message(fields, {}), true);
    if (!m) co_return unexpected{m.error()};
    if (auto ok = remember_cameras(*m, "observe"); !ok) co_return unexpected{ok.error()};
    Observation o;
    auto step = integer_field(*m, "step", "observe");
    if (!step) co_return unexpected{step.error()};
    o.step = *step;
    for (int a = 0; a < info_.arms; ++a) {
      auto arm = get_arm(*m, a, "observe");
      if (!arm) co_return unexpected{arm.error()};
      o.arms.push_back(arm->state);
    }
    if (options_.record_frames)
      for (const auto& camera : info_.cameras) {
        const npz::Array* image = m->find("image/" + camera.name);
        if (image == nullptr) continue;  // a service that does not render
        auto decoded = image_of(*image, "image/" + camera.name);
        if (!decoded) co_return unexpected{decoded.error()};
        o.images.push_back(NamedImage{camera.name, std::move(*decoded)});
      }
    for (const auto& camera : options_.depth_cameras) {
      const npz::Array* depth = m->find("depth/" + camera);
      if (depth == nullptr)
        co_return fail(errc::invalid_reply,
                       fmt::format("simulator service, observe: no depth of camera \"{}\"", camera));
      auto decoded = depth_of(*depth, "depth/" + camera);
      if (!decoded) co_return unexpected{decoded.error()};
      o.depths.push_back(NamedDepth{camera, std::move(*decoded)});
    }
    co_return o;
  }

  task<result<ChunkRecord>> execute(const ActionChunk& chunk) {
    constexpr std::string_view method = "step";
    if (chunk.actions.cols() < 7 * info_.arms)
      co_return fail(errc::invalid_input, fmt::format("the service's actions are {}-D", 7 * info_.arms));
    const int n = std::clamp(chunk.execute_steps, 0, static_cast<int>(chunk.actions.rows()));
    std::vector<double> rows;
    rows.reserve(static_cast<std::size_t>(n) * 7);
    for (int i = 0; i < n; ++i)
      for (int j = 0; j < 7; ++j) rows.push_back(chunk.actions(i, j));
    std::string fields = "\"frames_after\":[";
    if (options_.record_frames) {
      const std::vector<int> frames = ChunkRecorder::frame_steps(n);
      for (std::size_t k = 0; k < frames.size(); ++k) fields += fmt::format("{}{}", k == 0 ? "" : ",", frames[k]);
    }
    fields += "]";
    std::vector<npz::NamedArray> arrays;
    arrays.push_back({"actions", npz::Array::from_doubles(rows, {n, 7})});
    if (n > 0) gripper_ = chunk.actions(n - 1, 6);  // what the hand was last told: a hold keeps it
    auto m = co_await post(session_path("step"), method, encode_message(fields, std::move(arrays)), false);
    if (!m) co_return unexpected{m.error()};
    auto record = chunk_record(*m, rows, n);
    if (!record) co_return unexpected{record.error()};
    if (auto ok = remember_cameras(*m, method); !ok) co_return unexpected{ok.error()};
    if (options_.pace_robot_time) co_await clock_.sleep_for(steps_to_duration(record->steps(), info_.control_rate_hz));
    co_return std::move(*record);
  }

  /// After a cancellation: the service's servo-hold, one control step that keeps the arm where it is and the
  /// gripper as last commanded (an arm the protocol's servo leaves out would get a zero gripper command).
  task<result<void>> hold() {
    ServoCommand still;
    ArmCommand arm;  // zero motion
    arm.gripper = gripper_;
    still.arms.push_back(arm);
    auto held = co_await servo(still);
    if (!held) co_return unexpected{held.error()};
    co_return ok();
  }

  task<result<std::vector<ArmState>>> servo(const ServoCommand& command) {
    std::vector<npz::NamedArray> arrays;
    for (const auto& arm : command.arms) {
      if (arm.arm == 0) gripper_ = arm.gripper;
      const std::string p = fmt::format("arm/{}/", arm.arm);
      const Eigen::Vector3d& dp = arm.delta_position_m;
      const Eigen::Vector3d& dr = arm.delta_rotation_rad;
      arrays.push_back({p + "delta_position_m", npz::Array::from_doubles({dp.x(), dp.y(), dp.z()}, {3})});
      arrays.push_back({p + "delta_rotation_rad", npz::Array::from_doubles({dr.x(), dr.y(), dr.z()}, {3})});
      arrays.push_back({p + "gripper", npz::Array::from_doubles({arm.gripper}, {})});
    }
    auto m = co_await post(session_path("servo"), "servo", encode_message("", std::move(arrays)), false);
    if (!m) co_return unexpected{m.error()};
    if (auto ok = remember_cameras(*m, "servo"); !ok) co_return unexpected{ok.error()};
    std::vector<ArmState> arms;
    for (int a = 0; a < info_.arms; ++a) {
      auto arm = get_arm(*m, a, "servo");
      if (!arm) co_return unexpected{arm.error()};
      arms.push_back(arm->state);
    }
    if (options_.pace_robot_time) co_await clock_.sleep_for(steps_to_duration(1, info_.control_rate_hz));
    co_return arms;
  }

  task<result<DepthImage>> depth(std::string_view camera) {
    std::string fields = "\"camera\":";
    append_json_string(fields, camera);
    auto m = co_await post(session_path("depth"), "depth", encode_message(fields, {}), true);
    if (!m) co_return unexpected{m.error()};
    if (auto ok = remember_cameras(*m, "depth"); !ok) co_return unexpected{ok.error()};
    const std::string name = "depth/" + std::string(camera);
    const npz::Array* d = m->find(name);
    if (d == nullptr) co_return fail(errc::invalid_reply, fmt::format("simulator service, depth: no '{}'", name));
    co_return depth_of(*d, name);
  }

  /// The camera's model as of the last reply (the wrist camera moves with the arm; every reply carries them).
  result<CameraModel> camera_model(std::string_view camera) {
    auto it = cameras_.find(std::string(camera));
    if (it == cameras_.end())
      return fail(errc::invalid_input, fmt::format("the simulator service has no camera \"{}\"", camera));
    return it->second;
  }

  /// Snapshot and restore of the whole scene (learning and experiments; the method never resets the scene).
  task<result<std::string>> snapshot() {
    auto m = co_await post(session_path("snapshot"), "snapshot", encode_message("", {}), false);
    if (!m) co_return unexpected{m.error()};
    const json::Value* id = m->field("snapshot");
    if (id == nullptr || !id->is_string()) co_return fail(errc::invalid_reply, "simulator service, snapshot: no id");
    co_return id->string();
  }
  task<result<void>> restore(std::string_view snapshot_id) {
    std::string fields = "\"snapshot\":";
    append_json_string(fields, snapshot_id);
    auto m = co_await post(session_path("restore"), "restore", encode_message(fields, {}), false);
    if (!m) co_return unexpected{m.error()};
    co_return remember_cameras(*m, "restore");
  }

  const std::string& session() const noexcept { return session_; }
  /// Whether observe() brings images and execute() frames (an experiment looks only at some states).
  void set_record_frames(bool on) noexcept { options_.record_frames = on; }
  const WorldInfo& info() const noexcept { return info_; }
  const ProtocolStats& stats() const noexcept { return stats_; }

 private:
  std::string session_path(std::string_view method) const {
    return fmt::format("/v1/sessions/{}/{}", session_.empty() ? "none" : session_, method);
  }

  task<result<Message>> post(std::string path, std::string_view method, std::string body, bool idempotent) {
    transport::HttpRequest request;
    request.url = options_.url + path;
    request.headers = {{"content-type", std::string(npz_content_type)}};
    request.body = std::move(body);
    request.timeout = options_.timeout;
    co_return co_await detail::exchange(http_, clock_, std::move(request), method, idempotent, &stats_);
  }

  result<void> remember_cameras(const Message& m, std::string_view method) {
    for (const auto& camera : info_.cameras) {
      if (m.find("camera/" + camera.name + "/intrinsics") == nullptr) continue;
      auto model = get_camera(m, camera.name, method);
      if (!model) return unexpected{model.error()};
      cameras_[camera.name] = *model;
    }
    return ok();
  }

  // The record of a chunk from the step reply's per-step rows (row 0: before the first action).
  result<ChunkRecord> chunk_record(const Message& m, const std::vector<double>& actions, int n) const {
    const auto rows = static_cast<std::int64_t>(n) + 1;
    const npz::Array* poses = m.find("ee_pose");
    const npz::Array* apertures = m.find("aperture_mm");
    const npz::Array* forces = m.find("force_n");
    const npz::Array* commands = m.find("gripper_command");
    const npz::Array* steps = m.find("step");
    const auto is = [rows](const npz::Array* a, npz::DType t, std::int64_t per_row) {
      return a != nullptr && a->dtype == t && !a->shape.empty() && a->shape[0] == rows &&
             a->elements() == rows * per_row;
    };
    if (!is(poses, npz::DType::f8, 16) || !is(apertures, npz::DType::f8, 1) || !is(forces, npz::DType::f8, 1) ||
        !is(commands, npz::DType::f8, 1) || !is(steps, npz::DType::i8, 1))
      return fail(errc::invalid_reply,
                  fmt::format("simulator service, step: the reply lacks ee_pose [{0}, 4, 4], aperture_mm, force_n, "
                              "gripper_command (float64 [{0}]) or step (int64 [{0}])",
                              rows));
    const auto arm_at = [&](std::int64_t r) -> result<ArmState> {
      npz::Array pose =
          npz::Array::from_bytes(npz::DType::f8, {4, 4}, poses->bytes.substr(static_cast<std::size_t>(r) * 128, 128));
      auto ee = pose_of(pose, fmt::format("ee_pose[{}]", r));
      if (!ee) return unexpected{error{errc::invalid_reply, "simulator service, step: " + ee.error().message}};
      ArmState s;
      s.ee_pose = *ee;
      s.aperture_mm = apertures->number(r);
      s.contact_force_n = forces->number(r);
      return s;
    };
    auto start = arm_at(0);
    if (!start) return unexpected{start.error()};
    ChunkRecorder recorder(*start, commands->number(0), static_cast<std::int64_t>(steps->number(0)), info_.scales);
    for (std::int64_t r = 1; r < rows; ++r) {
      auto now = arm_at(r);
      if (!now) return unexpected{now.error()};
      Eigen::Matrix<double, 7, 1> a;
      for (int j = 0; j < 7; ++j) a[j] = actions[static_cast<std::size_t>((r - 1) * 7 + j)];
      recorder.stepped(a, *now, commands->number(r), static_cast<std::int64_t>(steps->number(r)));
    }
    const json::Value* frames = m.field("frames");
    if (frames != nullptr && frames->is_array())
      for (std::size_t k = 0; k < frames->array().size(); ++k) {
        const json::Value* at = frames->array()[k].find("step");
        Frame frame;
        frame.step = at != nullptr && at->is_number() ? static_cast<std::int64_t>(at->number()) : 0;
        for (const auto& camera : info_.cameras) {
          const std::string name = fmt::format("frame/{}/image/{}", k, camera.name);
          const npz::Array* image = m.find(name);
          if (image == nullptr) continue;
          auto decoded = image_of(*image, name);
          if (!decoded)
            return unexpected{error{errc::invalid_reply, "simulator service, step: " + decoded.error().message}};
          frame.images.push_back(NamedImage{camera.name, std::move(*decoded)});
        }
        recorder.add_frame(std::move(frame));
      }
    auto end = arm_at(rows - 1);
    if (!end) return unexpected{end.error()};
    return std::move(recorder).finish(*end, commands->number(rows - 1),
                                      static_cast<std::int64_t>(steps->number(rows - 1)));
  }

  transport::HttpClient& http_;
  Clock& clock_;
  RemoteOptions options_;
  WorldInfo info_;
  std::string session_;
  double gripper_ = -1;  // arm 0's last gripper command (-1 open, as a session starts)
  std::map<std::string, CameraModel> cameras_;
  ProtocolStats stats_;
};

/// The success predicate of a remote session, for the evaluation harness only (the oracle port): refresh() after
/// every chunk and servo step, task_succeeded() reads the last answer. Also the scripted stand-in's privileged
/// state (`spotter serve-world` only), and the task object's grasp (a service whose info says "grasp").
template <class Clock>
class RemoteOracle {
 public:
  RemoteOracle(transport::HttpClient& http, Clock& clock, std::string oracle_url, const std::string& session,
               duration timeout = std::chrono::seconds(10))
      : http_(http), clock_(clock), url_(std::move(oracle_url)), session_(session), timeout_(timeout) {}

  bool task_succeeded() const noexcept { return succeeded_; }

  task<result<bool>> refresh() {
    auto m = co_await get("success", true);
    if (!m) co_return unexpected{m.error()};
    const json::Value* v = m->field("success");
    if (v == nullptr || !v->is_bool()) co_return fail(errc::invalid_reply, "simulator service, success: no boolean");
    succeeded_ = v->boolean();
    co_return succeeded_;
  }

  task<result<policy::TabletopTruth>> truth() {
    auto m = co_await get("truth", false);
    if (!m) co_return unexpected{m.error()};
    co_return get_truth(*m);
  }

  /// The task's object and whether it is held, with the `arms` arms' state (a service whose info says "grasp").
  task<result<GraspReading>> grasp(int arms) {
    auto m = co_await get("grasp", false);
    if (!m) co_return unexpected{m.error()};
    co_return get_grasp(*m, arms);
  }

 private:
  task<result<Message>> get(std::string_view method, bool json_reply) {
    transport::HttpRequest request;
    request.method = "GET";
    request.url = fmt::format("{}/v1/sessions/{}/{}", url_, session_.empty() ? "none" : session_, method);
    request.timeout = timeout_;
    co_return co_await detail::exchange(http_, clock_, std::move(request), method, true, nullptr, json_reply);
  }

  transport::HttpClient& http_;
  Clock& clock_;
  std::string url_;
  const std::string& session_;
  duration timeout_;
  bool succeeded_ = false;
};

static_assert(CartesianControl<RemoteEnv<VirtualClock>> && DepthSensing<RemoteEnv<VirtualClock>>);
static_assert(!Oracle<RemoteEnv<VirtualClock>>);

}  // namespace spotter::simservice
