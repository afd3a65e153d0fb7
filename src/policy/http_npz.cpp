#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <memory>

#include "spotter/backends/policy/http_npz_policy.hpp"
#include "spotter/codec/json.hpp"
#include "spotter/codec/json_escape.hpp"
#include "spotter/codec/npz.hpp"

namespace spotter::policy {

namespace {

npz::Array image_array(const Image& image) {
  return npz::Array::from_bytes(npz::DType::u1, {image.height, image.width, 3},
                                std::string(reinterpret_cast<const char*>(image.rgb.get()), image.size_bytes()));
}

/// A metadata member that must be there, with its name in the error.
result<const json::Value*> member(const json::Value& meta, std::string_view key) {
  const json::Value* v = meta.find(key);
  if (v == nullptr) return fail(errc::invalid_reply, fmt::format("the reply's metadata has no '{}'", key));
  return v;
}

/// The first element of an array that is not finite, or -1.
std::int64_t first_not_finite(const npz::Array& a) {
  for (std::int64_t i = 0; i < a.elements(); ++i)
    if (!std::isfinite(a.number(i))) return i;
  return -1;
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
  if (r.denoising_steps < 1 || r.denoising_steps > 100)
    return fail(errc::invalid_input,
                fmt::format("num_denoising_steps_action must be 1-100 (is {})", r.denoising_steps));
  // The server's seeds are seed .. seed + K - 1, each an int64.
  if (r.seed > std::uint64_t(INT64_MAX) - static_cast<std::uint64_t>(r.num_queries))
    return fail(errc::invalid_input, fmt::format("seed must be at most 2^63 - 1 - {} for {} queries (is {})",
                                                 r.num_queries, r.num_queries, r.seed));
  if (!valid_utf8(r.task_description))
    return fail(errc::invalid_input,
                fmt::format("task_description is not valid UTF-8 (byte {})", first_invalid_utf8(r.task_description)));
  for (std::size_t i = 0; i < r.proprio.size(); ++i)
    if (!std::isfinite(r.proprio[i]))
      return fail(errc::invalid_input, fmt::format("proprio[{}] is not finite: the arm's state is unknown", i));
  std::string metadata =
      fmt::format(R"({{"kind":"inference_request","protocol_version":{},"request_id":)", npz_protocol_version);
  append_json_string(metadata, r.request_id);
  metadata += ",\"task_description\":";
  append_json_string(metadata, r.task_description);
  metadata +=
      fmt::format(",\"seed\":{},\"num_queries\":{},\"num_denoising_steps_action\":{},\"return_future_images\":{}",
                  r.seed, r.num_queries, r.denoising_steps, r.return_future_images);
  if (r.prefix) {
    const auto& p = *r.prefix;
    if (p.inference_delay < 0 || p.inference_delay > p.left_over.rows() || p.left_over.rows() < 1)
      return fail(errc::invalid_input, fmt::format("inference_delay {} is outside 0..{} (the left-over rows)",
                                                   p.inference_delay, p.left_over.rows()));
    metadata += fmt::format(",\"inference_delay\":{}", p.inference_delay);
  }
  metadata += '}';
  std::vector<npz::NamedArray> arrays;
  arrays.push_back({"__metadata__", npz::Array::from_text(metadata)});
  arrays.push_back({"primary_image", image_array(r.primary)});
  arrays.push_back({"secondary_image", image_array(r.secondary)});
  arrays.push_back({"wrist_image", image_array(r.wrist)});
  arrays.push_back({"proprio", npz::Array::from_doubles(r.proprio, {static_cast<std::int64_t>(r.proprio.size())})});
  if (r.prefix) {
    const Eigen::MatrixXd& m = r.prefix->left_over;
    std::vector<double> rows(static_cast<std::size_t>(m.size()));
    for (Eigen::Index i = 0; i < m.rows(); ++i)
      for (Eigen::Index c = 0; c < m.cols(); ++c) rows[static_cast<std::size_t>(i * m.cols() + c)] = m(i, c);
    arrays.push_back({"prev_chunk_left_over", npz::Array::from_doubles(rows, {m.rows(), m.cols()})});
  }
  return npz::write_npz(arrays, deflate);
}

bool declares_rtc_prefix(std::string_view health_body) {
  json::Limits limits;
  limits.max_bytes = 64u << 10;
  auto body = json::parse(health_body, limits);
  if (!body || !body->is_object()) return false;
  const json::Value* v = body->find("rtc_prefix");
  return v != nullptr && v->is_bool() && v->boolean();
}

result<NpzInferReply> decode_infer_reply(std::string_view body, const NpzReplyCheck& check) {
  const auto bad = [&](std::string what) {
    return fail(errc::invalid_reply, fmt::format("{}: {}; not executed", check.server, what));
  };
  // The arrays the client uses are inflated; the rest (the servers' future images, unless asked for) only counted
  // in the limits.
  static const std::vector<std::string_view> used{"__metadata__", "actions", "values", "seeds"};
  auto arrays = npz::read_npz(body, {}, check.keep_futures ? nullptr : &used);
  if (!arrays) return bad("the reply is not a valid NPZ archive: " + arrays.error().message);
  // Metadata, as the reference's validator reads it: every field present and of its type.
  const npz::Array* m = find(*arrays, "__metadata__");
  if (m == nullptr) return bad("the reply has no '__metadata__'");
  if (m->dtype != npz::DType::u1 || m->shape.size() != 1) return bad("'__metadata__' is not a 1-D uint8 array");
  if (m->bytes.size() > 64u << 10) return bad("'__metadata__' is larger than 64 KB");
  json::Limits limits;
  limits.max_bytes = 64u << 10;
  auto meta = json::parse(m->text(), limits);
  if (!meta) return bad("'__metadata__' is not JSON: " + meta.error().message);
  if (!meta->is_object()) return bad("'__metadata__' is not a JSON object");
  auto kind = member(*meta, "kind");
  auto version = member(*meta, "protocol_version");
  auto request_id = member(*meta, "request_id");
  auto selected = member(*meta, "selected_index");
  auto elapsed = member(*meta, "elapsed_seconds");
  for (const auto* field : {&kind, &version, &request_id, &selected, &elapsed})
    if (!*field) return bad(field->error().message);
  if (!(*kind)->is_string() || (*kind)->string() != "inference_response")
    return bad(fmt::format("the reply's 'kind' is {}, not \"inference_response\"",
                           (*kind)->is_string() ? '"' + printable_excerpt((*kind)->string(), 60) + '"'
                                                : std::string(json::type_name(**kind))));
  if ((*version)->int64() != npz_protocol_version)
    return bad(fmt::format(
        "the reply's 'protocol_version' is {}, not {}",
        (*version)->is_number() ? fmt::format("{}", (*version)->number()) : std::string(json::type_name(**version)),
        npz_protocol_version));
  if (!(*request_id)->is_string()) return bad("the reply's 'request_id' is not a string");
  if ((*request_id)->string() != check.request_id)
    return bad(fmt::format("the reply answers request '{}', not '{}'", printable_excerpt((*request_id)->string(), 130),
                           check.request_id));
  if (!(*selected)->int64()) return bad("the reply's 'selected_index' is not an integer");
  if (!(*elapsed)->is_number() || !std::isfinite((*elapsed)->number()) || (*elapsed)->number() < 0)
    return bad("the reply's 'elapsed_seconds' is not a finite number >= 0");
  // Arrays: float64 actions [N, chunk, D], float64 values [N], int64 seeds [N], all finite.
  const npz::Array* actions = find(*arrays, "actions");
  if (actions == nullptr) return bad("the reply has no 'actions' array");
  if (actions->dtype != npz::DType::f8)
    return bad(fmt::format("'actions' is {}, not float64 (<f8)", descr(actions->dtype)));
  if (actions->shape.size() != 3)
    return bad(fmt::format("'actions' has {} dimensions; [N, chunk, D] was expected", actions->shape.size()));
  const std::int64_t n = actions->shape[0], horizon = actions->shape[1], dims = actions->shape[2];
  if (n < 1 || n > check.num_queries)
    return bad(fmt::format("'actions' holds {} candidates for {} queries", n, check.num_queries));
  if (dims != check.action_dims)
    return bad(fmt::format("'actions' are {}-D; {}-D were expected", dims, check.action_dims));
  if (horizon < 1 || horizon > 4096) return bad(fmt::format("'actions' has a chunk of {} steps", horizon));
  if (const std::int64_t i = first_not_finite(*actions); i >= 0)  // any candidate's, as the reference refuses it
    return bad(fmt::format("non-finite action (candidate {}, step {}, dimension {})", i / (horizon * dims),
                           i / dims % horizon, i % dims));
  const npz::Array* values = find(*arrays, "values");
  if (values == nullptr) return bad("the reply has no 'values' array");
  if (values->dtype != npz::DType::f8 || values->shape != std::vector<std::int64_t>{n})
    return bad(fmt::format("'values' is not float64[{}] (one value per candidate)", n));
  if (const std::int64_t i = first_not_finite(*values); i >= 0)
    return bad(fmt::format("'values' holds a value that is not finite (candidate {})", i));
  const npz::Array* seeds = find(*arrays, "seeds");
  if (seeds == nullptr) return bad("the reply has no 'seeds' array");
  if (seeds->dtype != npz::DType::i8 || seeds->shape != std::vector<std::int64_t>{n})
    return bad(fmt::format("'seeds' is not int64[{}] (one seed per candidate)", n));
  const std::int64_t index = *(*selected)->int64();
  if (index < 0 || index >= n) return bad(fmt::format("'selected_index' {} is outside the {} candidates", index, n));
  NpzInferReply reply;
  reply.selected_index = static_cast<int>(index);
  reply.elapsed_s = (*elapsed)->number();
  for (std::int64_t i = 0; i < n; ++i) {
    reply.values.push_back(values->number(i));
    std::int64_t seed = 0;
    std::memcpy(&seed, seeds->bytes.data() + i * 8, 8);  // exact: a double holds 53 bits
    reply.seeds.push_back(seed);
  }
  for (std::int64_t k = 0; k < n; ++k) {
    Eigen::MatrixXd candidate(horizon, dims);
    const std::int64_t base = k * horizon * dims;
    for (std::int64_t r = 0; r < horizon; ++r)
      for (std::int64_t c = 0; c < dims; ++c) candidate(r, c) = actions->number(base + r * dims + c);
    reply.candidates.push_back(std::move(candidate));
  }
  reply.actions = reply.candidates[static_cast<std::size_t>(index)];
  if (!check.keep_futures) return reply;
  std::vector<const npz::NamedArray*> futures;
  for (const auto& a : *arrays)
    if (a.name.rfind("future_", 0) == 0) futures.push_back(&a);
  if (futures.empty()) return reply;  // a server that imagines nothing: no futures, not n empty ones
  std::sort(futures.begin(), futures.end(), [](auto* x, auto* y) { return x->name < y->name; });
  reply.futures.resize(static_cast<std::size_t>(n));
  for (const auto* f : futures) {
    const npz::Array& a = f->array;
    if (a.dtype != npz::DType::u1 || a.shape.size() != 4 || a.shape[0] != n || a.shape[3] != 3 || a.shape[1] < 1 ||
        a.shape[2] < 1)
      return bad(fmt::format("'{}' is not uint8 [{}, H, W, 3] (one imagined image per candidate)", f->name, n));
    const std::size_t frame = static_cast<std::size_t>(a.shape[1] * a.shape[2] * 3);
    if (a.bytes.size() != frame * static_cast<std::size_t>(n)) return bad(fmt::format("'{}' is truncated", f->name));
    for (std::int64_t k = 0; k < n; ++k) {
      auto rgb = std::make_shared<std::uint8_t[]>(frame);
      std::memcpy(rgb.get(), a.bytes.data() + static_cast<std::size_t>(k) * frame, frame);
      reply.futures[static_cast<std::size_t>(k)].push_back(
          Image{static_cast<int>(a.shape[2]), static_cast<int>(a.shape[1]), std::move(rgb)});
    }
    reply.future_names.push_back(f->name);
  }
  return reply;
}

}  // namespace spotter::policy
