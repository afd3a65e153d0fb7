// openpi's wire format with Debian's msgpack-cxx: observations packed as openpi's msgpack_numpy packs them, replies
// unpacked under size and depth limits, then checked before any action is used.
#include "spotter/backends/policy/openpi_policy.hpp"

#include <fmt/format.h>

#define MSGPACK_NO_BOOST 1
#include <Eigen/Geometry>
#include <algorithm>
#include <asio/redirect_error.hpp>
#include <asio/steady_timer.hpp>
#include <asio/use_awaitable.hpp>
#include <cmath>
#include <cstring>
#include <msgpack.hpp>
#include <sstream>

#include "spotter/backends/policy/layout.hpp"
#include "spotter/codec/npz.hpp"
#include "spotter/codec/utf8.hpp"
#include "spotter/runtime/offload.hpp"

// g++ 12's false -Wmismatched-new-delete on coroutine frames (see src/transport/websocket.cpp).
#if defined(__GNUC__) && !defined(__clang__) && __GNUC__ < 13
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
#endif

namespace spotter::policy {

namespace {

constexpr double max_aperture_mm = 80.0;  // a Franka hand's full opening: the 0..1 gripper scale's 1

using Packer = msgpack::packer<msgpack::sbuffer>;

void pack_bin_key(Packer& p, std::string_view key) {
  p.pack_bin(static_cast<std::uint32_t>(key.size()));
  p.pack_bin_body(key.data(), static_cast<std::uint32_t>(key.size()));
}
void pack_str(Packer& p, std::string_view s) {
  p.pack_str(static_cast<std::uint32_t>(s.size()));
  p.pack_str_body(s.data(), static_cast<std::uint32_t>(s.size()));
}

/// An array as openpi's msgpack_numpy packs it: a map of four bin keys.
void pack_ndarray(Packer& p, npz::DType dtype, const std::vector<std::int64_t>& shape, std::string_view bytes) {
  p.pack_map(4);
  pack_bin_key(p, "__ndarray__");
  p.pack_true();
  pack_bin_key(p, "data");
  p.pack_bin(static_cast<std::uint32_t>(bytes.size()));
  p.pack_bin_body(bytes.data(), static_cast<std::uint32_t>(bytes.size()));
  pack_bin_key(p, "dtype");
  pack_str(p, descr(dtype));
  pack_bin_key(p, "shape");
  p.pack_array(static_cast<std::uint32_t>(shape.size()));
  for (const std::int64_t d : shape) p.pack(d);
}

void pack_image(Packer& p, const Image& image, bool chw) {
  const std::string_view hwc(reinterpret_cast<const char*>(image.rgb.get()), image.size_bytes());
  if (!chw) {
    pack_ndarray(p, npz::DType::u1, {image.height, image.width, 3}, hwc);
    return;
  }
  std::string planes(hwc.size(), '\0');
  const std::size_t plane = static_cast<std::size_t>(image.width) * static_cast<std::size_t>(image.height);
  for (std::size_t i = 0; i < plane; ++i)
    for (std::size_t c = 0; c < 3; ++c) planes[c * plane + i] = hwc[i * 3 + c];
  pack_ndarray(p, npz::DType::u1, {3, image.height, image.width}, planes);
}

void pack_floats(Packer& p, const std::vector<double>& values) {
  std::string bytes(values.size() * sizeof(float), '\0');
  for (std::size_t i = 0; i < values.size(); ++i) {
    const auto f = static_cast<float>(values[i]);
    std::memcpy(bytes.data() + i * sizeof f, &f, sizeof f);
  }
  pack_ndarray(p, npz::DType::f4, {static_cast<std::int64_t>(values.size())}, bytes);
}

/// Per arm: 6 joints, then the gripper's opening on a 0 (closed) .. 1 (open) scale, for `arms` arms.
result<std::vector<double>> bimanual_state(const Observation& o, std::string_view layout) {
  if (o.arms.size() < 2)
    return fail(errc::invalid_input,
                fmt::format("the {} layout needs two arms; the observation has {}", layout, o.arms.size()));
  std::vector<double> state;
  for (std::size_t a = 0; a < 2; ++a) {
    if (o.arms[a].joints.size() < 6)
      return fail(errc::invalid_input, fmt::format("the {} layout needs 6 joints of arm {}; it reports {}", layout, a,
                                                   o.arms[a].joints.size()));
    for (Eigen::Index j = 0; j < 6; ++j) state.push_back(o.arms[a].joints[j]);
    state.push_back(std::clamp(o.arms[a].aperture_mm / max_aperture_mm, 0.0, 1.0));
  }
  return state;
}

bool key_is(const msgpack::object& key, std::string_view name) {
  if (key.type == msgpack::type::STR) return std::string_view(key.via.str.ptr, key.via.str.size) == name;
  if (key.type == msgpack::type::BIN) return std::string_view(key.via.bin.ptr, key.via.bin.size) == name;
  return false;
}
const msgpack::object* member(const msgpack::object& map, std::string_view name) {
  if (map.type != msgpack::type::MAP) return nullptr;
  for (std::uint32_t i = 0; i < map.via.map.size; ++i)
    if (key_is(map.via.map.ptr[i].key, name)) return &map.via.map.ptr[i].val;
  return nullptr;
}
std::optional<double> number_of(const msgpack::object& o) {
  switch (o.type) {
    case msgpack::type::POSITIVE_INTEGER:
      return static_cast<double>(o.via.u64);
    case msgpack::type::NEGATIVE_INTEGER:
      return static_cast<double>(o.via.i64);
    case msgpack::type::FLOAT32:
    case msgpack::type::FLOAT64:
      return o.via.f64;
    default:
      return std::nullopt;
  }
}
std::string_view string_of(const msgpack::object& o) {
  if (o.type == msgpack::type::STR) return {o.via.str.ptr, o.via.str.size};
  if (o.type == msgpack::type::BIN) return {o.via.bin.ptr, o.via.bin.size};
  return {};
}

/// An ndarray map back into an Array (any supported dtype; shape and size checked).
result<npz::Array> unpack_ndarray(const msgpack::object& o, std::string_view what) {
  const msgpack::object* flag = member(o, "__ndarray__");
  const msgpack::object* data = member(o, "data");
  const msgpack::object* dtype = member(o, "dtype");
  const msgpack::object* shape = member(o, "shape");
  if (flag == nullptr || data == nullptr || dtype == nullptr || shape == nullptr || data->type != msgpack::type::BIN ||
      shape->type != msgpack::type::ARRAY)
    return fail(errc::invalid_reply, fmt::format("'{}' is not a numpy array as openpi encodes one", what));
  bool big = false;
  auto type = npz::parse_descr(string_of(*dtype), &big);
  if (!type) return fail(errc::invalid_reply, fmt::format("'{}': {}", what, type.error().message));
  npz::Array a;
  a.dtype = *type;
  std::uint64_t count = 1;
  for (std::uint32_t i = 0; i < shape->via.array.size; ++i) {
    const msgpack::object& d = shape->via.array.ptr[i];
    if (d.type != msgpack::type::POSITIVE_INTEGER || d.via.u64 > (1u << 30))
      return fail(errc::invalid_reply, fmt::format("'{}' has a malformed shape", what));
    a.shape.push_back(static_cast<std::int64_t>(d.via.u64));
    count *= d.via.u64;
    if (count > (1ull << 32)) return fail(errc::invalid_reply, fmt::format("'{}' is too large", what));
  }
  if (count * item_size(a.dtype) != data->via.bin.size)
    return fail(errc::invalid_reply, fmt::format("'{}' holds {} bytes; its shape and dtype need {}", what,
                                                 data->via.bin.size, count * item_size(a.dtype)));
  a.bytes.assign(data->via.bin.ptr, data->via.bin.size);
  if (big) swap_bytes(a.bytes, a.dtype);
  return a;
}

/// The backoff between reconnections (real time: a network server).
task<void> pause(asio::any_io_executor executor, duration d) {
  asio::steady_timer timer(executor, d);
  asio::error_code ignored;
  co_await timer.async_wait(asio::redirect_error(asio::use_awaitable, ignored));
}

result<msgpack::object_handle> unpack(std::string_view message, std::size_t max_bin) {
  try {
    const msgpack::unpack_limit limits(1u << 16, 1024, 1u << 20, max_bin, 0, 16);
    return msgpack::unpack(message.data(), message.size(), nullptr, nullptr, limits);
  } catch (const std::exception& e) {
    return fail(errc::invalid_reply, fmt::format("the message is not valid msgpack: {}", e.what()));
  }
}

}  // namespace

result<OpenpiLayout> parse_openpi_layout(std::string_view name) {
  for (const OpenpiLayout l : {OpenpiLayout::libero, OpenpiLayout::droid, OpenpiLayout::aloha, OpenpiLayout::robotwin})
    if (to_string(l) == name) return l;
  return fail(errc::invalid_input, fmt::format("unknown openpi layout \"{}\" (libero, droid, aloha or robotwin)",
                                               printable_excerpt(name, 64)));
}

std::string_view to_string(OpenpiLayout layout) noexcept {
  switch (layout) {
    case OpenpiLayout::libero:
      return "libero";
    case OpenpiLayout::droid:
      return "droid";
    case OpenpiLayout::aloha:
      return "aloha";
    case OpenpiLayout::robotwin:
      return "robotwin";
  }
  return "libero";
}

std::vector<std::string> image_roles(OpenpiLayout layout) {
  switch (layout) {
    case OpenpiLayout::libero:
      return {"image", "wrist_image"};
    case OpenpiLayout::droid:
      return {"exterior_image_1_left", "wrist_image_left"};
    case OpenpiLayout::aloha:
      return {"cam_high", "cam_low", "cam_left_wrist", "cam_right_wrist"};
    case OpenpiLayout::robotwin:
      return {"head", "right", "left"};
  }
  return {};
}

result<std::string> encode_openpi_observation(const Observation& o, std::string_view instruction,
                                              const OpenpiOptions& options, bool first_call,
                                              const PrefixOnWire* prefix) {
  const auto roles = image_roles(options.layout);
  std::vector<Image> images;
  for (std::size_t i = 0; i < roles.size(); ++i) {
    std::string camera;
    if (i < options.cameras.size())
      camera = options.cameras[i];
    else if (i < o.images.size())
      camera = o.images[i].camera;
    else
      return fail(errc::invalid_input, fmt::format("the {} layout's image '{}' has no camera (the observation has {})",
                                                   to_string(options.layout), roles[i], o.images.size()));
    auto image = camera_image(o, camera, options.image_px);
    if (!image) return unexpected{image.error()};
    images.push_back(*image);
  }
  msgpack::sbuffer buffer;
  Packer p(buffer);
  const std::uint32_t extra = prefix != nullptr ? 2 : 0;  // prev_chunk_left_over, inference_delay
  switch (options.layout) {
    case OpenpiLayout::libero: {
      if (o.arms.empty()) return fail(errc::invalid_input, "the libero layout needs an arm's state");
      const ArmState& a = o.arms[0];
      const Eigen::AngleAxisd axis(a.ee_pose.rotation());
      const Eigen::Vector3d rotvec = axis.axis() * axis.angle();
      const Eigen::Vector3d pos = a.ee_pose.translation();
      const double finger_m = a.aperture_mm / 2000.0;
      p.pack_map(4 + extra);
      pack_str(p, "observation/image");
      pack_image(p, images[0], false);
      pack_str(p, "observation/wrist_image");
      pack_image(p, images[1], false);
      pack_str(p, "observation/state");
      pack_floats(p, {pos.x(), pos.y(), pos.z(), rotvec.x(), rotvec.y(), rotvec.z(), finger_m, -finger_m});
      pack_str(p, "prompt");
      pack_str(p, instruction);
      break;
    }
    case OpenpiLayout::droid: {
      if (o.arms.empty() || o.arms[0].joints.size() != 7)
        return fail(errc::invalid_input, fmt::format("the droid layout needs 7 joint positions; the arm reports {}",
                                                     o.arms.empty() ? 0 : o.arms[0].joints.size()));
      const ArmState& a = o.arms[0];
      p.pack_map(5 + extra);
      pack_str(p, "observation/exterior_image_1_left");
      pack_image(p, images[0], false);
      pack_str(p, "observation/wrist_image_left");
      pack_image(p, images[1], false);
      pack_str(p, "observation/joint_position");
      pack_floats(p, std::vector<double>(a.joints.data(), a.joints.data() + 7));
      pack_str(p, "observation/gripper_position");
      pack_floats(p, {std::clamp(1.0 - a.aperture_mm / max_aperture_mm, 0.0, 1.0)});
      pack_str(p, "prompt");
      pack_str(p, instruction);
      break;
    }
    case OpenpiLayout::aloha: {
      auto state = bimanual_state(o, "aloha");
      if (!state) return unexpected{state.error()};
      p.pack_map(3 + extra);
      pack_str(p, "images");
      p.pack_map(4);
      for (std::size_t i = 0; i < 4; ++i) {
        pack_str(p, roles[i]);
        pack_image(p, images[i], true);
      }
      pack_str(p, "state");
      pack_floats(p, *state);
      pack_str(p, "prompt");
      pack_str(p, instruction);
      break;
    }
    case OpenpiLayout::robotwin: {
      auto state = bimanual_state(o, "robotwin");
      if (!state) return unexpected{state.error()};
      p.pack_map(4 + extra);
      pack_str(p, "input_rgb_arr");
      p.pack_array(3);
      for (std::size_t i = 0; i < 3; ++i) pack_image(p, images[i], false);
      pack_str(p, "input_state");
      pack_floats(p, *state);
      pack_str(p, "instruction");
      pack_str(p, instruction);
      pack_str(p, "reset");
      if (first_call)
        p.pack_true();
      else
        p.pack_false();
      break;
    }
  }
  if (prefix != nullptr) {
    const Eigen::MatrixXd& m = prefix->left_over;
    std::string bytes(static_cast<std::size_t>(m.size()) * sizeof(float), '\0');
    for (Eigen::Index r = 0; r < m.rows(); ++r)
      for (Eigen::Index c = 0; c < m.cols(); ++c) {
        const auto f = static_cast<float>(m(r, c));  // openpi's actions are float32
        std::memcpy(bytes.data() + static_cast<std::size_t>(r * m.cols() + c) * sizeof f, &f, sizeof f);
      }
    pack_str(p, "prev_chunk_left_over");
    pack_ndarray(p, npz::DType::f4, {m.rows(), m.cols()}, bytes);
    pack_str(p, "inference_delay");
    p.pack(static_cast<std::int64_t>(prefix->inference_delay));
  }
  return std::string(buffer.data(), buffer.size());
}

result<OpenpiReply> decode_openpi_reply(std::string_view message, const OpenpiOptions& options) {
  auto handle = unpack(message, options.max_message_bytes);
  if (!handle) return unexpected{handle.error()};
  const msgpack::object& root = handle->get();
  if (root.type != msgpack::type::MAP) return fail(errc::invalid_reply, "the reply is not a msgpack map");
  const msgpack::object* actions = member(root, "actions");
  if (actions == nullptr) return fail(errc::invalid_reply, "the reply has no 'actions'");
  auto array = unpack_ndarray(*actions, "actions");
  if (!array) return unexpected{array.error()};
  if (array->dtype != npz::DType::f4 && array->dtype != npz::DType::f8)
    return fail(errc::invalid_reply, fmt::format("'actions' is {}, not a float array", descr(array->dtype)));
  if (array->shape.size() != 2)
    return fail(errc::invalid_reply,
                fmt::format("'actions' has {} dimensions; [H, D] was expected", array->shape.size()));
  Eigen::MatrixXd m(array->shape[0], array->shape[1]);
  for (Eigen::Index r = 0; r < m.rows(); ++r)
    for (Eigen::Index c = 0; c < m.cols(); ++c) m(r, c) = array->number(r * m.cols() + c);
  auto chunk = checked_chunk(m, options.action_dims, options.execute_steps, options.keep_dims, "the openpi server");
  if (!chunk) return unexpected{chunk.error()};
  OpenpiReply reply{std::move(*chunk), std::nullopt};
  if (const msgpack::object* timing = member(root, "server_timing"))
    if (const msgpack::object* infer = member(*timing, "infer_ms"))
      if (const auto ms = number_of(*infer); ms && std::isfinite(*ms) && *ms >= 0)
        reply.server_time = from_seconds(*ms / 1000.0);
  reply.chunk.server_time = reply.server_time;
  return reply;
}

bool openpi_declares_rtc_prefix(std::string_view message) {
  auto handle = unpack(message, 1u << 20);
  if (!handle) return false;
  const msgpack::object* v = member(handle->get(), "rtc_prefix");
  return v != nullptr && v->type == msgpack::type::BOOLEAN && v->via.boolean;
}

result<std::string> describe_openpi_metadata(std::string_view message) {
  auto handle = unpack(message, 1u << 20);
  if (!handle) return unexpected{handle.error()};
  if (handle->get().type != msgpack::type::MAP)
    return fail(errc::invalid_reply, "the server's first frame is not a msgpack map of metadata");
  std::ostringstream out;
  out << handle->get();
  return printable_excerpt(out.str(), 500);
}

// ---- the client -------------------------------------------------------------------------------------------

OpenpiPolicy::OpenpiPolicy(RealClock& clock, OpenpiOptions options, asio::thread_pool* encoder)
    : clock_(clock), executor_(clock.context().get_executor()), options_(std::move(options)), encoder_(encoder) {}
OpenpiPolicy::~OpenpiPolicy() = default;

task<result<void>> OpenpiPolicy::connect_once(std::chrono::steady_clock::time_point until) {
  transport::WsOptions ws;
  ws.max_message_bytes = options_.max_message_bytes;
  if (!options_.api_key.empty()) ws.headers.emplace_back("Authorization", "Api-Key " + options_.api_key);
  auto socket = co_await transport::WebSocket::connect(executor_, options_.url, std::move(ws), until);
  if (!socket) co_return unexpected{socket.error()};
  auto first = co_await (*socket)->receive(until);
  if (!first && (*socket)->close_code() == 1008)  // policy violation (openpi: a wrong API key): trying again won't help
    co_return fail(errc::invalid_input, "the server refused the connection: " + first.error().message);
  if (!first) co_return fail(first.error().code, "reading the metadata frame: " + first.error().message);
  if (first->text)
    co_return fail(errc::unavailable, fmt::format("{}: the server sent an error instead of its metadata: {}",
                                                  options_.url, printable_excerpt(first->payload, 2000)));
  auto metadata = describe_openpi_metadata(first->payload);
  if (!metadata) co_return unexpected{metadata.error()};
  metadata_ = std::move(*metadata);
  declares_prefix_ = openpi_declares_rtc_prefix(first->payload);
  if (connected_before_) ++counters_.reconnects;
  connected_before_ = true;
  socket_ = std::move(*socket);
  co_return ok();
}

task<result<void>> OpenpiPolicy::connect() {
  if (socket_ && socket_->is_open()) co_return ok();
  co_return co_await connect_once(std::chrono::steady_clock::now() + options_.connect_timeout);
}

task<void> OpenpiPolicy::close() {
  if (socket_) co_await socket_->close();
  socket_.reset();
}

task<result<ActionChunk>> OpenpiPolicy::infer(const Observation& observation, std::string_view instruction) {
  co_return co_await counted(observation, instruction, nullptr);
}

task<result<ActionChunk>> OpenpiPolicy::infer(const Observation& observation, std::string_view instruction,
                                              const ActionPrefix& prefix) {
  co_return co_await counted(observation, instruction, conditions_on_prefix() ? &prefix : nullptr);
}

bool OpenpiPolicy::conditions_on_prefix() const noexcept {
  return options_.condition_on_prefix && declares_prefix_ && options_.keep_dims == options_.action_dims;
}

task<result<ActionChunk>> OpenpiPolicy::counted(const Observation& observation, std::string_view instruction,
                                                const ActionPrefix* prefix) {
  ++counters_.calls;
  auto chunk = co_await call(observation, instruction, prefix);
  if (!chunk) ++counters_.failures;
  co_return chunk;
}

task<result<ActionChunk>> OpenpiPolicy::call(const Observation& observation, std::string_view instruction,
                                             const ActionPrefix* prefix) {
  using steady = std::chrono::steady_clock;
  const auto until = steady::now() + options_.timeout;
  // The observation of this call: a resend after a reconnect sends these bytes, never an older observation's.
  result<std::string> request = fail(errc::adapter_failure, "not encoded");
  const bool first = first_call_;
  std::optional<PrefixOnWire> wire;
  if (prefix != nullptr) {
    auto w = prefix_on_wire(*prefix, options_.action_dims, options_.url);
    if (!w) co_return unexpected{w.error()};
    wire = std::move(*w);
  }
  const PrefixOnWire* sent_prefix = wire ? &*wire : nullptr;
  const auto encode = [&] { return encode_openpi_observation(observation, instruction, options_, first, sent_prefix); };
  if (encoder_ != nullptr)
    request = co_await offload(*encoder_, clock_, encode);
  else
    request = encode();
  if (!request) co_return unexpected{request.error()};
  first_call_ = false;
  duration backoff = options_.backoff_initial;
  std::string last_error;
  const auto report = [&](PolicyAttempt a) {
    ++counters_.attempts;
    if (observer_) observer_(a);
  };
  bool reconnected = false;  // this call opened a connection: its next attempt says so
  for (;;) {
    if (steady::now() >= until) {
      PolicyAttempt a;  // the trace shows a call its deadline ended, not only the episode's failure
      a.url = options_.url;
      a.error =
          fmt::format("the inference's deadline passed{}", last_error.empty() ? "" : " (last: " + last_error + ")");
      report(a);
      co_return fail(errc::timeout, fmt::format("{}: {}", options_.url, a.error));
    }
    if (!socket_ || !socket_->is_open()) {
      reconnected = connected_before_;
      auto connected = co_await connect_once(std::min(until, steady::now() + options_.connect_timeout));
      if (!connected) {
        last_error = connected.error().message;
        PolicyAttempt a;
        a.url = options_.url;
        a.error = connected.error().describe();
        a.retried = steady::now() + backoff < until && connected.error().code != errc::invalid_input;
        report(a);
        if (!a.retried) co_return unexpected{connected.error()};
        co_await pause(executor_, backoff);
        backoff = std::min(backoff * 2, options_.backoff_max);
        continue;
      }
      if (sent_prefix != nullptr && !declares_prefix_) {  // the server that answered now does not take the prefix
        sent_prefix = nullptr;
        request = encode();
        if (!request) co_return unexpected{request.error()};
      }
    }
    // Strict alternation is openpi's only pairing: a frame that came while no request was outstanding (a second
    // reply, a reply to a call that timed out) would be read as this observation's answer and run one
    // observation late. Drop the connection with it unread and send this observation on a new one.
    if (socket_->has_unread_input()) {
      ++counters_.refused;
      PolicyAttempt a;
      a.url = options_.url;
      a.error =
          "the server sent a frame while no request was outstanding (a second or late reply); not executed, "
          "reconnecting";
      a.retried = true;
      report(a);
      socket_->abort();
      continue;
    }
    const auto sent = steady::now();
    PolicyAttempt a;
    a.url = options_.url;
    a.reconnected = std::exchange(reconnected, false);
    result<transport::WsMessage> reply = fail(errc::unavailable, "not sent");
    if (auto sent_ok = co_await socket_->send(*request, until); sent_ok)
      reply = co_await socket_->receive(until);
    else
      reply = fail(sent_ok.error().code, sent_ok.error().message);
    a.round_trip = std::chrono::duration_cast<duration>(steady::now() - sent);
    if (reply && reply->text) {
      // The server's exception: its traceback, then (openpi) close 1011. Sending it again would raise it again.
      a.error = "the server raised: " + printable_excerpt(reply->payload, 2000);
      report(a);
      socket_->abort();
      co_return fail(errc::adapter_failure, fmt::format("{}: {}", options_.url, a.error));
    }
    if (!reply) {
      a.error = reply.error().describe();
      last_error = reply.error().message;
      // A close without a traceback before it is a dropped connection, 1011 too: websockets' keepalive closes
      // with 1011 when a pong is late (the traceback case returned above).
      const bool dropped = reply.error().code == errc::unavailable;
      a.retried = dropped && steady::now() + backoff < until;
      report(a);
      socket_->abort();
      if (!a.retried) co_return unexpected{reply.error()};
      co_await pause(executor_, backoff);
      backoff = std::min(backoff * 2, options_.backoff_max);
      continue;  // reconnect, then send this call's observation again
    }
    if (steady::now() > until) {
      ++counters_.refused;
      a.error = "the reply arrived after the call's deadline; not executed";
      report(a);
      socket_->abort();  // the next call starts on a fresh connection, with no reply of this one in it
      co_return fail(errc::timeout, fmt::format("{}: {}", options_.url, a.error));
    }
    auto decoded = decode_openpi_reply(reply->payload, options_);
    if (!decoded) {
      ++counters_.refused;
      a.error = decoded.error().message;
      report(a);
      co_return fail(decoded.error().code, fmt::format("{}: {}", options_.url, decoded.error().message));
    }
    a.server_time = decoded->server_time;
    if (a.server_time_exceeds()) decoded->chunk.server_time.reset();  // reported in the trace, never the call's time
    report(a);
    co_return std::move(decoded->chunk);
  }
}

}  // namespace spotter::policy
