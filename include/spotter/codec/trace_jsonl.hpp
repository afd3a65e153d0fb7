#pragma once
// Writes a trace as JSON Lines, one event per line, for tools and the report.
#include <fmt/format.h>

#include <ostream>
#include <string>
#include <string_view>

#include "spotter/codec/json_escape.hpp"
#include "spotter/core/trace.hpp"

namespace spotter {

inline std::string to_json(const TraceEvent& e, std::string_view episode_id = {}) {
  std::string line = "{";
  if (!episode_id.empty()) {
    line += "\"episode\":";
    append_json_string(line, episode_id);
    line += ',';
  }
  line += fmt::format(
      "\"kind\":\"{}\",\"t0_s\":{:.6f},\"t1_s\":{:.6f},\"wall0_s\":{:.6f},\"wall1_s\":{:.6f},\"chunks\":[{},{}],"
      "\"steps\":{},\"lead\":{},\"in_repair\":{},\"attempt\":{},\"risk\":{},\"http_status\":{},\"failed\":{},"
      "\"tokens\":{{\"in\":{},\"out\":{},"
      "\"cached\":{}}}",
      to_string(e.kind), to_seconds(e.start), to_seconds(e.end), to_seconds(e.wall_start), to_seconds(e.wall_end),
      e.chunk_first, e.chunk_last, e.steps, e.lead, e.in_repair, e.attempt, e.risk, e.http_status, e.failed,
      e.usage.input_tokens, e.usage.output_tokens, e.usage.cached_tokens);
  if (e.server_s >= 0) line += fmt::format(",\"server_s\":{:.6f}", e.server_s);  // inference by a policy server
  if (e.cancelled) line += ",\"cancelled\":true";      // a span cut short by a cancellation or the episode's end
  if (e.overlapped) line += ",\"overlapped\":true";    // an inference beside the previous chunk's execution
  if (e.speculative) line += ",\"speculative\":true";  // a judge call on a first flag
  line += ",\"detail\":";
  append_json_string(line, e.detail);
  line += '}';
  return line;
}

inline void write_jsonl(std::ostream& out, const Trace& trace, std::string_view episode_id = {}) {
  for (const auto& event : trace.events()) out << to_json(event, episode_id) << '\n';
}

}  // namespace spotter
