// The simulator-service protocol's codec (include/spotter/backends/simservice/protocol.hpp).
#include "spotter/backends/simservice/protocol.hpp"

#include <fmt/format.h>

#include <cmath>
#include <cstring>
#include <memory>

#include "spotter/codec/json_escape.hpp"
#include "spotter/codec/utf8.hpp"

namespace spotter::simservice {
namespace {

using npz::Array;
using npz::DType;
using npz::NamedArray;

error bad(std::string_view method, std::string what) {
  return error{errc::invalid_reply, fmt::format("simulator service, {}: {}", method, what)};
}

std::string quoted(std::string_view text) {
  std::string out;
  append_json_string(out, text);
  return out;
}

result<double> number_field(const json::Value& object, std::string_view name, std::string_view where) {
  const json::Value* v = object.find(name);
  if (v == nullptr || !v->is_number())
    return fail(errc::invalid_reply, fmt::format("simulator service, info: {} has no number '{}'", where, name));
  return v->number();
}

result<std::string> string_field(const json::Value& object, std::string_view name, std::string_view where) {
  const json::Value* v = object.find(name);
  if (v == nullptr || !v->is_string())
    return fail(errc::invalid_reply, fmt::format("simulator service, info: {} has no string '{}'", where, name));
  return v->string();
}

result<Eigen::Vector3d> vector3(const json::Value* v, std::string_view name) {
  if (v == nullptr || !v->is_array() || v->array().size() != 3)
    return fail(errc::invalid_reply, fmt::format("simulator service, info: '{}' is not [x, y, z]", name));
  Eigen::Vector3d out;
  for (int i = 0; i < 3; ++i) {
    const json::Value& e = v->array()[static_cast<std::size_t>(i)];
    if (!e.is_number() || !std::isfinite(e.number()))
      return fail(errc::invalid_reply, fmt::format("simulator service, info: '{}' holds a non-number", name));
    out[i] = e.number();
  }
  return out;
}

// A float64 array of exactly `count` elements under `name`.
result<const Array*> doubles(const Message& m, const std::string& name, std::int64_t count, std::string_view method) {
  const Array* a = m.find(name);
  if (a == nullptr) return unexpected{bad(method, fmt::format("the reply has no '{}'", name))};
  if (a->dtype != DType::f8)
    return unexpected{bad(method, fmt::format("'{}' is {}, not float64", name, descr(a->dtype)))};
  if (a->elements() != count)
    return unexpected{bad(method, fmt::format("'{}' has {} elements, not {}", name, a->elements(), count))};
  for (std::int64_t i = 0; i < count; ++i)
    if (!std::isfinite(a->number(i))) return unexpected{bad(method, fmt::format("'{}' holds NaN or inf", name))};
  return a;
}

}  // namespace

// ---- info ------------------------------------------------------------------------------------------------------

std::string info_json(const WorldInfo& info) {
  std::string out = fmt::format("{{\"protocol\":{},\"version\":{},\"simulator\":{},\"cameras\":[",
                                quoted(protocol_name), protocol_version, quoted(info.simulator));
  for (std::size_t i = 0; i < info.cameras.size(); ++i)
    out += fmt::format("{}{{\"name\":{},\"width\":{},\"height\":{}}}", i == 0 ? "" : ",", quoted(info.cameras[i].name),
                       info.cameras[i].width, info.cameras[i].height);
  const auto& lo = info.workspace.min();
  const auto& hi = info.workspace.max();
  out += fmt::format(
      "],\"arms\":{},\"action_dims\":{},\"control_rate_hz\":{},\"translation_scale_m\":{},\"rotation_scale_rad\":{},"
      "\"gripper_settle_steps\":{},\"workspace\":[[{},{},{}],[{},{},{}]],\"max_sessions\":{},\"truth\":{},\"grasp\":{},"
      "\"tasks\":[",
      info.arms, info.action_dims, info.control_rate_hz, info.scales.translation_m, info.scales.rotation_rad,
      info.scales.gripper_settle_steps, lo.x(), lo.y(), lo.z(), hi.x(), hi.y(), hi.z(), info.max_sessions,
      info.truth ? "true" : "false", info.grasp ? "true" : "false");
  for (std::size_t i = 0; i < info.tasks.size(); ++i)
    out += fmt::format("{}{{\"id\":{},\"instruction\":{},\"official_steps\":{},\"object\":{}}}", i == 0 ? "" : ",",
                       quoted(info.tasks[i].id), quoted(info.tasks[i].instruction), info.tasks[i].official_steps,
                       quoted(info.tasks[i].object));
  return out + "]}";
}

result<WorldInfo> parse_info(std::string_view body) {
  auto parsed = json::parse(body);
  if (!parsed || !parsed->is_object())
    return fail(errc::invalid_reply, "simulator service, info: the reply is not a JSON object" +
                                         (parsed ? std::string() : ": " + parsed.error().message));
  const json::Value& v = *parsed;
  auto protocol = string_field(v, "protocol", "the reply");
  if (!protocol || *protocol != protocol_name)
    return fail(errc::invalid_reply,
                fmt::format("simulator service, info: the server does not speak {}", protocol_name));
  auto version = number_field(v, "version", "the reply");
  if (!version) return unexpected{version.error()};
  if (*version != protocol_version)
    return fail(errc::invalid_reply,
                fmt::format("simulator service, info: the server speaks version {}, this client {}", *version,
                            protocol_version));
  WorldInfo info;
  auto simulator = string_field(v, "simulator", "the reply");
  if (!simulator) return unexpected{simulator.error()};
  info.simulator = *simulator;
  const json::Value* cameras = v.find("cameras");
  if (cameras == nullptr || !cameras->is_array())
    return fail(errc::invalid_reply, "simulator service, info: no 'cameras'");
  for (const auto& c : cameras->array()) {
    CameraSpec spec;
    auto name = string_field(c, "name", "a camera");
    auto w = number_field(c, "width", "a camera");
    auto h = number_field(c, "height", "a camera");
    if (!name || !w || !h) return unexpected{(!name ? name.error() : !w ? w.error() : h.error())};
    if (*w < 1 || *h < 1 || *w > 4096 || *h > 4096)
      return fail(errc::invalid_reply, fmt::format("simulator service, info: camera '{}' is {}x{} px", *name, *w, *h));
    info.cameras.push_back(CameraSpec{*name, static_cast<int>(*w), static_cast<int>(*h)});
  }
  struct NumberInto {
    std::string_view name;
    double* target;
  };
  double arms = 1, dims = 7, settle = 8, sessions = 1;
  for (const NumberInto& n : {NumberInto{"arms", &arms}, NumberInto{"action_dims", &dims},
                              NumberInto{"control_rate_hz", &info.control_rate_hz},
                              NumberInto{"translation_scale_m", &info.scales.translation_m},
                              NumberInto{"rotation_scale_rad", &info.scales.rotation_rad},
                              NumberInto{"gripper_settle_steps", &settle}, NumberInto{"max_sessions", &sessions}}) {
    auto x = number_field(v, n.name, "the reply");
    if (!x) return unexpected{x.error()};
    *n.target = *x;
  }
  if (arms < 1 || arms > 2 || dims < 7 || dims > 64 || !(info.control_rate_hz > 0) || settle < 0 || sessions < 1)
    return fail(errc::invalid_reply,
                "simulator service, info: arms, action_dims, control_rate_hz, "
                "gripper_settle_steps or max_sessions is out of range");
  info.arms = static_cast<int>(arms);
  info.action_dims = static_cast<int>(dims);
  info.scales.gripper_settle_steps = static_cast<std::int64_t>(settle);
  info.max_sessions = static_cast<int>(sessions);
  const json::Value* box = v.find("workspace");
  if (box == nullptr || !box->is_array() || box->array().size() != 2)
    return fail(errc::invalid_reply, "simulator service, info: 'workspace' is not [[x0, y0, z0], [x1, y1, z1]]");
  auto lo = vector3(&box->array()[0], "workspace");
  auto hi = vector3(&box->array()[1], "workspace");
  if (!lo || !hi) return unexpected{!lo ? lo.error() : hi.error()};
  info.workspace = Eigen::AlignedBox3d(*lo, *hi);
  if (const json::Value* t = v.find("truth"); t != nullptr && t->is_bool()) info.truth = t->boolean();
  if (const json::Value* g = v.find("grasp"); g != nullptr && g->is_bool()) info.grasp = g->boolean();
  const json::Value* tasks = v.find("tasks");
  if (tasks == nullptr || !tasks->is_array()) return fail(errc::invalid_reply, "simulator service, info: no 'tasks'");
  for (const auto& t : tasks->array()) {
    auto id = string_field(t, "id", "a task");
    auto instruction = string_field(t, "instruction", "a task");
    auto steps = number_field(t, "official_steps", "a task");
    if (!id || !instruction || !steps)
      return unexpected{!id ? id.error() : !instruction ? instruction.error() : steps.error()};
    std::string object;  // (optional: a service without the grasp method need not say)
    if (const json::Value* o = t.find("object"); o != nullptr && o->is_string()) object = o->string();
    info.tasks.push_back(TaskInfo{*id, *instruction, static_cast<int>(*steps), std::move(object)});
  }
  return info;
}

// ---- messages --------------------------------------------------------------------------------------------------

std::string encode_message(std::string_view meta_fields, std::vector<NamedArray> arrays) {
  std::string meta = fmt::format("{{\"protocol\":{},\"version\":{}{}{}}}", quoted(protocol_name), protocol_version,
                                 meta_fields.empty() ? "" : ",", meta_fields);
  arrays.insert(arrays.begin(), NamedArray{"__metadata__", Array::from_text(meta)});
  // Stored, not deflated: on loopback bytes are cheap and deflate costs ~3 ms per 128 px image (bench).
  auto body = npz::write_npz(arrays, /*deflate=*/false);
  return body ? std::move(*body) : std::string();  // only an impossible archive fails (names are ours)
}

result<Message> decode_message(std::string_view method, std::string_view body) {
  npz::NpzLimits limits;
  limits.max_archive_bytes = max_body_bytes;
  limits.max_uncompressed_bytes = max_body_bytes;
  limits.max_entries = 256;
  auto arrays = npz::read_npz(body, limits);
  if (!arrays) return unexpected{bad(method, "the body is not a valid NPZ archive: " + arrays.error().message)};
  Message m;
  const Array* meta = npz::find(*arrays, "__metadata__");
  if (meta == nullptr) return unexpected{bad(method, "the body has no __metadata__")};
  if (meta->dtype != DType::u1 || meta->shape.size() != 1)
    return unexpected{bad(method, "__metadata__ is not a uint8 vector")};
  json::Limits json_limits;
  json_limits.max_bytes = 256u << 10;
  auto parsed = json::parse(meta->text(), json_limits);
  if (!parsed || !parsed->is_object())
    return unexpected{
        bad(method, "__metadata__ is not a JSON object" + (parsed ? std::string() : ": " + parsed.error().message))};
  const json::Value* protocol = parsed->find("protocol");
  const json::Value* version = parsed->find("version");
  if (protocol == nullptr || !protocol->is_string() || protocol->string() != protocol_name)
    return unexpected{bad(method, fmt::format("__metadata__ does not name the protocol {}", protocol_name))};
  if (version == nullptr || !version->is_number() || version->number() != protocol_version)
    return unexpected{
        bad(method, fmt::format("the message speaks version {}, this side speaks {}",
                                version != nullptr && version->is_number() ? fmt::format("{}", version->number())
                                                                           : std::string("?"),
                                protocol_version))};
  m.meta = std::move(*parsed);
  m.arrays = std::move(*arrays);
  return m;
}

std::string error_json(std::string_view method, std::string_view code, std::string_view message) {
  return fmt::format("{{\"error\":{{\"method\":{},\"code\":{},\"message\":{}}}}}", quoted(method), quoted(code),
                     quoted(message));
}

error error_of_reply(std::string_view method, long status, std::string_view body) {
  const errc code =
      status == 404 || status == 400 || status == 409 || status == 413 ? errc::invalid_input : errc::unavailable;
  if (auto parsed = json::parse(body); parsed && parsed->is_object())
    if (const json::Value* e = parsed->find("error"); e != nullptr && e->is_object()) {
      const json::Value* m = e->find("message");
      const json::Value* c = e->find("code");
      return error{code, fmt::format("simulator service, {}: HTTP {} {}: {}", method, status,
                                     c != nullptr && c->is_string() ? printable_excerpt(c->string(), 60) : "",
                                     m != nullptr && m->is_string() ? printable_excerpt(m->string(), 400) : "")};
    }
  return error{code, fmt::format("simulator service, {}: HTTP {}: {}", method, status, printable_excerpt(body, 200))};
}

// ---- arrays ----------------------------------------------------------------------------------------------------

Array pose_array(const Eigen::Isometry3d& pose) { return Array::from_matrix(pose.matrix()); }

result<Eigen::Isometry3d> pose_of(const Array& a, std::string_view name) {
  if (a.dtype != DType::f8 || a.shape != std::vector<std::int64_t>{4, 4})
    return fail(errc::invalid_reply, fmt::format("'{}' is not a float64 4x4 pose", name));
  Eigen::Isometry3d pose;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) {
      const double x = a.number(r * 4 + c);
      if (!std::isfinite(x)) return fail(errc::invalid_reply, fmt::format("'{}' holds NaN or inf", name));
      pose.matrix()(r, c) = x;
    }
  if (!pose.matrix().row(3).isApprox(Eigen::RowVector4d(0, 0, 0, 1)) ||
      !(pose.linear().transpose() * pose.linear()).isApprox(Eigen::Matrix3d::Identity(), 1e-6))
    return fail(errc::invalid_reply, fmt::format("'{}' is not a rigid transform", name));
  return pose;
}

void put_arm(std::vector<NamedArray>& out, int arm, const ArmState& s, double gripper_command) {
  const std::string p = fmt::format("arm/{}/", arm);
  out.push_back({p + "ee_pose", pose_array(s.ee_pose)});
  out.push_back({p + "aperture_mm", Array::from_doubles({s.aperture_mm}, {})});
  out.push_back({p + "force_n", Array::from_doubles({s.contact_force_n}, {})});
  out.push_back({p + "gripper_command", Array::from_doubles({gripper_command}, {})});
  out.push_back(
      {p + "joints", Array::from_doubles(std::vector<double>(s.joints.data(), s.joints.data() + s.joints.size()),
                                         {static_cast<std::int64_t>(s.joints.size())})});
}

result<ArmReading> get_arm(const Message& m, int arm, std::string_view method) {
  const std::string p = fmt::format("arm/{}/", arm);
  const Array* pose = m.find(p + "ee_pose");
  if (pose == nullptr) return unexpected{bad(method, fmt::format("the reply has no '{}ee_pose'", p))};
  auto ee = pose_of(*pose, p + "ee_pose");
  if (!ee) return unexpected{bad(method, ee.error().message)};
  ArmReading r;
  r.state.ee_pose = *ee;
  auto aperture = doubles(m, p + "aperture_mm", 1, method);
  auto force = doubles(m, p + "force_n", 1, method);
  auto command = doubles(m, p + "gripper_command", 1, method);
  if (!aperture || !force || !command)
    return unexpected{!aperture ? aperture.error() : !force ? force.error() : command.error()};
  r.state.aperture_mm = (*aperture)->number(0);
  r.state.contact_force_n = (*force)->number(0);
  r.gripper_command = (*command)->number(0);
  if (const Array* joints = m.find(p + "joints")) {
    if (joints->dtype != DType::f8 || joints->shape.size() != 1 || joints->elements() > 64)
      return unexpected{bad(method, fmt::format("'{}joints' is not a float64 vector", p))};
    r.state.joints.resize(joints->elements());
    for (std::int64_t i = 0; i < joints->elements(); ++i) r.state.joints[i] = joints->number(i);
  }
  return r;
}

void put_camera(std::vector<NamedArray>& out, std::string_view name, const CameraModel& model) {
  const std::string p = fmt::format("camera/{}/", name);
  out.push_back({p + "intrinsics", Array::from_matrix(model.intrinsics)});
  out.push_back({p + "extrinsics", pose_array(model.world_from_camera)});
  out.push_back({p + "far_m", Array::from_doubles({model.far_m}, {})});
  std::string size(16, '\0');
  const std::int64_t hw[2] = {model.height, model.width};
  std::memcpy(size.data(), hw, sizeof hw);
  out.push_back({p + "size", Array::from_bytes(DType::i8, {2}, std::move(size))});
}

result<CameraModel> get_camera(const Message& m, std::string_view name, std::string_view method) {
  const std::string p = fmt::format("camera/{}/", name);
  CameraModel model;
  auto k = doubles(m, p + "intrinsics", 9, method);
  auto far = doubles(m, p + "far_m", 1, method);
  const Array* pose = m.find(p + "extrinsics");
  const Array* size = m.find(p + "size");
  if (!k || !far) return unexpected{!k ? k.error() : far.error()};
  if (pose == nullptr || size == nullptr)
    return unexpected{bad(method, fmt::format("the reply has no model of camera '{}'", name))};
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) model.intrinsics(r, c) = (*k)->number(r * 3 + c);
  auto extrinsics = pose_of(*pose, p + "extrinsics");
  if (!extrinsics) return unexpected{bad(method, extrinsics.error().message)};
  model.world_from_camera = *extrinsics;
  model.far_m = (*far)->number(0);
  if (size->elements() != 2 || (size->dtype != DType::i8 && size->dtype != DType::i4))
    return unexpected{bad(method, fmt::format("'{}size' is not [height, width]", p))};
  model.height = static_cast<int>(size->number(0));
  model.width = static_cast<int>(size->number(1));
  if (model.width < 1 || model.height < 1 || model.width > 4096 || model.height > 4096 ||
      !(model.intrinsics(0, 0) > 0) || !(model.intrinsics(1, 1) > 0))
    return unexpected{bad(method, fmt::format("camera '{}' has an impossible model", name))};
  return model;
}

Array image_array(const Image& image) {
  std::string bytes(image.size_bytes(), '\0');
  if (!image.empty()) std::memcpy(bytes.data(), image.rgb.get(), bytes.size());
  return Array::from_bytes(DType::u1, {image.height, image.width, 3}, std::move(bytes));
}

result<Image> image_of(const Array& a, std::string_view name) {
  if (a.dtype != DType::u1 || a.shape.size() != 3 || a.shape[2] != 3 || a.shape[0] < 1 || a.shape[1] < 1 ||
      a.shape[0] > 4096 || a.shape[1] > 4096)
    return fail(errc::invalid_reply, fmt::format("'{}' is not a uint8 [H, W, 3] image", name));
  auto pixels = std::make_shared<std::uint8_t[]>(a.bytes.size());
  std::memcpy(pixels.get(), a.bytes.data(), a.bytes.size());
  return Image{static_cast<int>(a.shape[1]), static_cast<int>(a.shape[0]), std::move(pixels)};
}

Array depth_array(const DepthImage& depth) {
  const std::size_t n = depth.empty() ? 0 : static_cast<std::size_t>(depth.width) * depth.height;
  std::string bytes(n * sizeof(float), '\0');
  if (n > 0) std::memcpy(bytes.data(), depth.metres.get(), bytes.size());
  return Array::from_bytes(DType::f4, {depth.height, depth.width}, std::move(bytes));
}

result<DepthImage> depth_of(const Array& a, std::string_view name) {
  if (a.dtype != DType::f4 || a.shape.size() != 2 || a.shape[0] < 1 || a.shape[1] < 1 || a.shape[0] > 4096 ||
      a.shape[1] > 4096)
    return fail(errc::invalid_reply, fmt::format("'{}' is not a float32 [H, W] depth image", name));
  auto metres = std::make_shared<float[]>(static_cast<std::size_t>(a.elements()));
  std::memcpy(metres.get(), a.bytes.data(), a.bytes.size());
  return DepthImage{static_cast<int>(a.shape[1]), static_cast<int>(a.shape[0]), std::move(metres)};
}

result<std::int64_t> integer_field(const Message& m, std::string_view name, std::string_view method) {
  const json::Value* v = m.field(name);
  if (v == nullptr || !v->is_number() || v->number() != std::floor(v->number()))
    return unexpected{bad(method, fmt::format("__metadata__ has no integer '{}'", name))};
  return static_cast<std::int64_t>(v->number());
}

void put_truth(std::vector<NamedArray>& out, const policy::TabletopTruth& t) {
  put_arm(out, 0, t.arm, t.gripper_command);
  out.push_back({"truth/plate", Array::from_doubles({t.plate.x(), t.plate.y(), t.plate.z()}, {3})});
  out.push_back({"truth/handle", Array::from_doubles({t.handle.x(), t.handle.y(), t.handle.z()}, {3})});
  std::vector<double> objects, held;
  for (std::size_t i = 0; i < t.objects.size(); ++i) {
    objects.insert(objects.end(), {t.objects[i].x(), t.objects[i].y(), t.objects[i].z()});
    held.push_back(t.held[i] ? 1.0 : 0.0);
  }
  out.push_back({"truth/objects", Array::from_doubles(objects, {static_cast<std::int64_t>(t.objects.size()), 3})});
  out.push_back({"truth/held", Array::from_doubles(held, {static_cast<std::int64_t>(t.held.size())})});
}

result<policy::TabletopTruth> get_truth(const Message& m) {
  constexpr std::string_view method = "truth";
  policy::TabletopTruth t;
  auto arm = get_arm(m, 0, method);
  if (!arm) return unexpected{arm.error()};
  t.arm = arm->state;
  t.gripper_command = arm->gripper_command;
  const auto n = static_cast<std::int64_t>(t.objects.size());
  auto plate = doubles(m, "truth/plate", 3, method);
  auto handle = doubles(m, "truth/handle", 3, method);
  // Object positions are not checked for finiteness: a body a scene lacks is NaN in the world, and the stand-in
  // never reads it.
  const Array* objects = m.find("truth/objects");
  auto held = doubles(m, "truth/held", n, method);
  if (!plate || !handle || !held) return unexpected{!plate ? plate.error() : !handle ? handle.error() : held.error()};
  if (objects == nullptr || objects->dtype != DType::f8 || objects->elements() != 3 * n)
    return unexpected{bad(method, "'truth/objects' is not float64 [3, 3]")};
  t.plate = Eigen::Vector3d((*plate)->number(0), (*plate)->number(1), (*plate)->number(2));
  t.handle = Eigen::Vector3d((*handle)->number(0), (*handle)->number(1), (*handle)->number(2));
  for (std::int64_t i = 0; i < n; ++i) {
    t.objects[static_cast<std::size_t>(i)] =
        Eigen::Vector3d(objects->number(3 * i), objects->number(3 * i + 1), objects->number(3 * i + 2));
    t.held[static_cast<std::size_t>(i)] = (*held)->number(i) != 0;
  }
  return t;
}

void put_grasp(std::vector<NamedArray>& out, const Eigen::Vector3d& position, bool held) {
  out.push_back({"grasp/position", Array::from_doubles({position.x(), position.y(), position.z()}, {3})});
  out.push_back({"grasp/held", Array::from_doubles({held ? 1.0 : 0.0}, {})});
}

result<GraspReading> get_grasp(const Message& m, int arms) {
  constexpr std::string_view method = "grasp";
  GraspReading g;
  const json::Value* object = m.field("object");
  if (object == nullptr || !object->is_string() || object->string().empty())
    return unexpected{bad(method, "the reply names no 'object'")};
  g.object = object->string();
  auto position = doubles(m, "grasp/position", 3, method);
  auto held = doubles(m, "grasp/held", 1, method);
  if (!position || !held) return unexpected{!position ? position.error() : held.error()};
  g.position = Eigen::Vector3d((*position)->number(0), (*position)->number(1), (*position)->number(2));
  const double h = (*held)->number(0);
  if (h != 0 && h != 1) return unexpected{bad(method, "'grasp/held' is neither 0 nor 1")};
  g.held = h == 1;
  for (int a = 0; a < arms; ++a) {
    auto arm = get_arm(m, a, method);
    if (!arm) return unexpected{arm.error()};
    g.arms.push_back(*arm);
  }
  return g;
}

}  // namespace spotter::simservice
