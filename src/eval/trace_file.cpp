// Reads an episode's JSONL trace back into events.
#include "spotter/eval/trace_file.hpp"

#include <fmt/format.h>

#include <fstream>

#include "spotter/codec/json.hpp"
#include "spotter/codec/utf8.hpp"

namespace spotter::eval {

namespace {

result<const json::Value*> field(const json::Value& v, std::string_view key) {
  const json::Value* f = v.find(key);
  if (f == nullptr) return fail(errc::invalid_input, fmt::format("no '{}'", key));
  return f;
}
result<double> number(const json::Value& v, std::string_view key) {
  auto f = field(v, key);
  if (!f) return unexpected{f.error()};
  if (!(*f)->is_number()) return fail(errc::invalid_input, fmt::format("'{}' is not a number", key));
  return (*f)->number();
}
template <class Int>
result<Int> integer(const json::Value& v, std::string_view key) {
  auto f = field(v, key);
  if (!f) return unexpected{f.error()};
  const auto i = (*f)->int64();
  if (!i) return fail(errc::invalid_input, fmt::format("'{}' is not an integer", key));
  return static_cast<Int>(*i);
}
result<bool> boolean(const json::Value& v, std::string_view key, bool absent) {
  const json::Value* f = v.find(key);
  if (f == nullptr) return absent;
  if (!f->is_bool()) return fail(errc::invalid_input, fmt::format("'{}' is not true or false", key));
  return f->boolean();
}

}  // namespace

result<TraceEvent> parse_trace_event(std::string_view line) {
  auto v = json::parse(line);
  if (!v) return fail(errc::invalid_input, "not JSON: " + v.error().message);
  if (!v->is_object()) return fail(errc::invalid_input, "not a JSON object");
  TraceEvent e;
  auto kind = field(*v, "kind");
  if (!kind) return unexpected{kind.error()};
  if (!(*kind)->is_string()) return fail(errc::invalid_input, "'kind' is not a string");
  const auto parsed = from_string<EventKind>((*kind)->string());
  if (!parsed)
    return fail(errc::invalid_input, fmt::format("unknown kind \"{}\"", printable_excerpt((*kind)->string(), 40)));
  e.kind = *parsed;
  auto t0 = number(*v, "t0_s"), t1 = number(*v, "t1_s");
  if (!t0) return unexpected{t0.error()};
  if (!t1) return unexpected{t1.error()};
  e.start = from_seconds(*t0);
  e.end = from_seconds(*t1);
  if (auto w = number(*v, "wall0_s")) e.wall_start = from_seconds(*w);
  if (auto w = number(*v, "wall1_s")) e.wall_end = from_seconds(*w);
  auto chunks = field(*v, "chunks");
  if (!chunks) return unexpected{chunks.error()};
  if (!(*chunks)->is_array() || (*chunks)->array().size() != 2 || !(*chunks)->array()[0].int64() ||
      !(*chunks)->array()[1].int64())
    return fail(errc::invalid_input, "'chunks' is not [first, last]");
  e.chunk_first = static_cast<int>(*(*chunks)->array()[0].int64());
  e.chunk_last = static_cast<int>(*(*chunks)->array()[1].int64());
  auto steps = integer<std::int64_t>(*v, "steps");
  auto lead = integer<int>(*v, "lead");
  auto attempt = integer<int>(*v, "attempt");
  auto risk = integer<int>(*v, "risk");
  auto status = integer<int>(*v, "http_status");
  for (auto* r : {&lead, &attempt, &risk, &status})
    if (!*r) return unexpected{r->error()};
  if (!steps) return unexpected{steps.error()};
  e.steps = *steps;
  e.lead = *lead;
  e.attempt = *attempt;
  e.risk = *risk;
  e.http_status = *status;
  auto in_repair = boolean(*v, "in_repair", false), failed = boolean(*v, "failed", false);
  auto cancelled = boolean(*v, "cancelled", false), overlapped = boolean(*v, "overlapped", false);
  auto speculative = boolean(*v, "speculative", false);
  for (auto* r : {&in_repair, &failed, &cancelled, &overlapped, &speculative})
    if (!*r) return unexpected{r->error()};
  e.in_repair = *in_repair;
  e.failed = *failed;
  e.cancelled = *cancelled;
  e.overlapped = *overlapped;
  e.speculative = *speculative;
  if (const json::Value* tokens = v->find("tokens"); tokens != nullptr && tokens->is_object()) {
    auto in = integer<std::int64_t>(*tokens, "in"), out = integer<std::int64_t>(*tokens, "out");
    auto cached = integer<std::int64_t>(*tokens, "cached");
    if (in && out && cached) {
      e.usage.input_tokens = *in;
      e.usage.output_tokens = *out;
      e.usage.cached_tokens = *cached;
    }
  }
  if (const json::Value* s = v->find("server_s"); s != nullptr && s->is_number()) e.server_s = s->number();
  if (const json::Value* d = v->find("detail"); d != nullptr && d->is_string()) e.detail = d->string();
  return e;
}

result<std::vector<TraceEvent>> read_trace(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return fail(errc::invalid_input, fmt::format("{}: cannot read the trace", path));
  std::vector<TraceEvent> events;
  int number = 0;
  for (std::string line; std::getline(in, line);) {
    ++number;
    if (line.empty()) continue;
    auto e = parse_trace_event(line);
    if (!e) return fail(errc::invalid_input, fmt::format("{}:{}: {}", path, number, e.error().message));
    events.push_back(std::move(*e));
  }
  return events;
}

}  // namespace spotter::eval
