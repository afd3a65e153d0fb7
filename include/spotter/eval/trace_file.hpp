#pragma once
// Reads an episode's JSONL trace (codec/trace_jsonl.hpp writes it) back into events, for the tables and the report.
#include <string>
#include <string_view>
#include <vector>

#include "spotter/core/error.hpp"
#include "spotter/core/trace.hpp"

namespace spotter::eval {

/// One line of a trace; the message names the field that is missing or of the wrong type.
result<TraceEvent> parse_trace_event(std::string_view line);

/// Every event of a trace file, in order; an error names the file and the line.
result<std::vector<TraceEvent>> read_trace(const std::string& path);

}  // namespace spotter::eval
