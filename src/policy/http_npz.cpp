#include <fmt/format.h>

#include <cmath>
#include <cstring>

#include "spotter/backends/policy/http_npz_policy.hpp"
#include "spotter/backends/policy/npz.hpp"
#include "spotter/codec/json.hpp"
#include "spotter/codec/json_escape.hpp"

namespace spotter::policy {

namespace {

Array image_array(const Image& image) {
  return Array::from_bytes(DType::u1, {image.height, image.width, 3},
                           std::string(reinterpret_cast<const char*>(image.rgb.get()), image.size_bytes()));
}

/// A scalar or one-element integer array.
std::optional<std::int64_t> integer_of(const Array& a) {
  if (a.elements() != 1 || a.dtype == DType::f4 || a.dtype == DType::f8) return std::nullopt;
  return static_cast<std::int64_t>(a.number(0));
}

}  // namespace

result<std::string> encode_infer_request(const NpzInferRequest& r, bool deflate) {
  if (r.request_id.empty() || r.request_id.size() > 128)
    return fail(errc::invalid_input, fmt::format("request_id must be 1-128 characters (is {})", r.request_id.size()));
  if (r.task_description.empty() || r.task_description.size() > 4096)
    return fail(errc::invalid_input,
                fmt::format("task_description must be 1-4096 characters (is {})", r.task_description.size()));
  if (r.num_queries < 1 || r.num_queries > 32)
    return fail(errc::invalid_input, fmt::format("num_queries must be 1-32 (is {})", r.num_queries));
  std::string metadata = fmt::format("{{\"protocol_version\":{},\"request_id\":", npz_protocol_version);
  append_json_string(metadata, r.request_id);
  metadata += ",\"task_description\":";
  append_json_string(metadata, r.task_description);
  metadata +=
      fmt::format(",\"seed\":{},\"num_queries\":{},\"num_denoising_steps_action\":{},\"return_future_images\":false}}",
                  r.seed, r.num_queries, r.denoising_steps);
  std::vector<NamedArray> arrays;
  arrays.push_back({"__metadata__", Array::from_text(metadata)});
  arrays.push_back({"primary_image", image_array(r.primary)});
  arrays.push_back({"secondary_image", image_array(r.secondary)});
  arrays.push_back({"wrist_image", image_array(r.wrist)});
  arrays.push_back({"proprio", Array::from_doubles(r.proprio, {static_cast<std::int64_t>(r.proprio.size())})});
  return write_npz(arrays, deflate);
}

result<NpzInferReply> decode_infer_reply(std::string_view body, const NpzReplyCheck& check) {
  const auto bad = [&](std::string what) {
    return fail(errc::invalid_reply, fmt::format("{}: {}", check.server, what));
  };
  auto arrays = read_npz(body);
  if (!arrays) return bad("the reply is not a valid NPZ archive: " + arrays.error_value().message);
  NpzInferReply reply;
  std::optional<std::int64_t> selected;
  // Metadata: the protocol version and the request it answers (either may be absent; neither may disagree).
  if (const Array* m = find(*arrays, "__metadata__")) {
    if (m->dtype != DType::u1) return bad("__metadata__ is not a uint8 array");
    if (m->bytes.size() > 64u << 10) return bad("__metadata__ is larger than 64 KB");
    json::Limits limits;
    limits.max_bytes = 64u << 10;
    auto meta = json::parse(m->text(), limits);
    if (!meta || !meta->is_object()) return bad("__metadata__ is not a JSON object");
    if (const json::Value* v = meta->find("protocol_version"))
      if (!v->is_number() || v->number() != npz_protocol_version)
        return bad(fmt::format("the reply speaks protocol version {}, not {}",
                               v->is_number() ? fmt::format("{}", v->number()) : std::string("?"),
                               npz_protocol_version));
    if (const json::Value* v = meta->find("request_id"))
      if (!v->is_string() || v->string() != check.request_id)
        return bad(fmt::format("the reply answers request '{}', not '{}'; not executed",
                               v->is_string() ? printable_excerpt(v->string(), 130) : std::string("?"),
                               check.request_id));
    if (const json::Value* v = meta->find("selected_index"); v != nullptr && v->is_number())
      selected = static_cast<std::int64_t>(v->number());
    if (const json::Value* v = meta->find("elapsed_seconds"); v != nullptr && v->is_number())
      reply.elapsed_s = v->number();
  }
  const Array* actions = find(*arrays, "actions");
  if (actions == nullptr) return bad("the reply has no 'actions' array");
  if (actions->dtype != DType::f8 && actions->dtype != DType::f4)
    return bad(fmt::format("'actions' is {}, not float64", descr(actions->dtype)));
  if (actions->shape.size() != 3)
    return bad(fmt::format("'actions' has {} dimensions; [N, chunk, D] was expected", actions->shape.size()));
  const std::int64_t n = actions->shape[0], horizon = actions->shape[1], dims = actions->shape[2];
  if (n < 1 || n > check.num_queries)
    return bad(fmt::format("'actions' holds {} candidates for {} queries", n, check.num_queries));
  if (dims != check.action_dims)
    return bad(fmt::format("'actions' are {}-D; {}-D were expected", dims, check.action_dims));
  if (horizon < 1 || horizon > 4096) return bad(fmt::format("'actions' has a chunk of {} steps", horizon));
  if (const Array* v = find(*arrays, "values")) {
    if (v->elements() != n || v->shape.size() != 1) return bad("'values' does not hold one value per candidate");
    for (std::int64_t i = 0; i < n; ++i) reply.values.push_back(v->number(i));
  }
  if (const Array* s = find(*arrays, "seeds")) {
    if (s->elements() != n || s->shape.size() != 1 || (s->dtype != DType::i8 && s->dtype != DType::i4))
      return bad("'seeds' is not an integer array with one seed per candidate");
    for (std::int64_t i = 0; i < n; ++i) reply.seeds.push_back(static_cast<std::int64_t>(s->number(i)));
  }
  if (const Array* s = find(*arrays, "selected_index")) {
    selected = integer_of(*s);
    if (!selected) return bad("'selected_index' is not one integer");
  }
  if (const Array* e = find(*arrays, "elapsed_seconds"); e != nullptr && e->elements() == 1)
    reply.elapsed_s = e->number(0);
  if (!selected) {
    // No selection: the candidate of highest value (the server's rule), or the only one.
    selected = 0;
    for (std::size_t i = 1; i < reply.values.size(); ++i)
      if (reply.values[i] > reply.values[static_cast<std::size_t>(*selected)]) selected = static_cast<std::int64_t>(i);
  }
  if (*selected < 0 || *selected >= n)
    return bad(fmt::format("'selected_index' {} is outside the {} candidates", *selected, n));
  reply.selected_index = static_cast<int>(*selected);
  if (reply.elapsed_s && (!std::isfinite(*reply.elapsed_s) || *reply.elapsed_s < 0)) reply.elapsed_s.reset();
  reply.actions.resize(horizon, dims);
  const std::int64_t base = *selected * horizon * dims;
  for (std::int64_t r = 0; r < horizon; ++r)
    for (std::int64_t c = 0; c < dims; ++c) reply.actions(r, c) = actions->number(base + r * dims + c);
  return reply;
}

}  // namespace spotter::policy
