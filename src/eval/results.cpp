// Result lines, durable appends, the manifest.
#include "spotter/eval/results.hpp"

#include <fcntl.h>
#include <fmt/format.h>
#include <fmt/ranges.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>

#include "json_fields.hpp"
#include "spotter/codec/fnv1a.hpp"
#include "spotter/codec/json.hpp"
#include "spotter/codec/json_escape.hpp"
#include "spotter/io/read_file.hpp"

namespace spotter::eval {
namespace {

std::string os_error() { return std::strerror(errno); }

}  // namespace

std::string to_json(const ResultLine& l) {
  std::string out = "{\"task\":";
  append_json_string(out, l.task);
  out += fmt::format(R"(,"seed":{},"episode":{},"arm":"{}","privileged":{},"success":{},"end":)", l.seed, l.episode,
                     to_string(l.arm), l.privileged, l.success);
  append_json_string(out, l.end);
  out += ",\"end_detail\":";
  append_json_string(out, l.end_detail);
  out += fmt::format(
      R"(,"steps":{},"wall_s":{:.3f},"sync_equivalent_s":{:.3f},"interventions":{},"judge_calls":{},"judge_attempts":{},)"
      R"("http_attempts":{},"http_failures":{},"screened_windows":{},"model_s":{:.3f},"screen_s":{:.3f},"stale_steps":{},"stale_ivs":{},)"
      R"("tokens":{{"in":{},"out":{},"cached":{}}},"unchecked_chunks":{},"inferences":{},"inference_s":{:.4f},)"
      R"("inference_server_s":{:.4f},"trace":)",
      l.steps, l.wall_s, l.sync_equivalent_s, l.interventions, l.judge_calls, l.judge_attempts, l.http_attempts,
      l.http_failures, l.screened_windows, l.model_s, l.screen_s, l.stale_steps, l.stale_ivs, l.tokens.input_tokens,
      l.tokens.output_tokens, l.tokens.cached_tokens, l.unchecked_chunks, l.inferences, l.inference_s,
      l.inference_server_s);
  append_json_string(out, l.trace);
  out += ",\"spotter\":";
  append_json_string(out, l.spotter);
  out += ",\"config\":";
  append_json_string(out, l.config);
  // The reference implementation's names for the same figures: control for the policy alone, treatment otherwise.
  out += supervised(l.arm) ? fmt::format(R"(,"treatment_success":{},"treat_s":{:.3f})", l.success, l.wall_s)
                           : fmt::format(R"(,"control_success":{},"ctrl_s":{:.3f})", l.success, l.wall_s);
  if (l.infra_failure) out += R"(,"infra_failure":true)";  // absent otherwise: the lines of a clean run are unchanged
  if (l.seams.seams > 0)
    out += fmt::format(
        R"(,"seams":{{"n":{},"jump_mean":{:.5f},"jump_max":{:.5f},"inside_change_median":{:.5f},"jerk_mean":{:.5f},)"
        R"("inside_jerk_median":{:.5f}}})",
        l.seams.seams, l.seams.jump_mean, l.seams.jump_max, l.seams.inside_change_median, l.seams.jerk_mean,
        l.seams.inside_jerk_median);
  // The schedules beyond the paper's, only where they acted.
  if (l.seam_wait_s > 0 || l.chunks_discarded > 0)
    out += fmt::format(R"(,"seam_wait_s":{:.3f},"chunks_discarded":{})", l.seam_wait_s, l.chunks_discarded);
  if (l.speculative_calls > 0)
    out += fmt::format(R"(,"speculative_calls":{},"speculative_used":{})", l.speculative_calls, l.speculative_used);
  if (!l.video.empty()) {
    out += ",\"video\":";
    append_json_string(out, l.video);
  }
  return out + "}";
}

result<ResultLine> parse_result_line(std::string_view text) {
  auto value = json::parse(text);
  if (!value) return unexpected{value.error()};
  if (!value->is_object()) return fail(errc::invalid_input, "a result line must be a JSON object");
  detail::Fields f{*value, {}};
  ResultLine l;
  l.task = f.text("task");
  l.seed = f.whole("seed");
  l.episode = f.whole("episode");
  const std::string arm = f.text("arm");
  if (auto a = from_string<Arm>(arm))
    l.arm = *a;
  else if (f.problem.empty())
    f.problem = "unknown arm \"" + arm + "\"";
  l.privileged = f.boolean("privileged");
  l.success = f.boolean("success");
  l.end = f.text("end");
  l.end_detail = f.text("end_detail");
  l.steps = static_cast<std::int64_t>(f.number("steps"));
  l.wall_s = f.number("wall_s");
  l.sync_equivalent_s = f.number("sync_equivalent_s");
  l.interventions = static_cast<int>(f.number("interventions"));
  l.judge_calls = static_cast<int>(f.number("judge_calls"));
  l.judge_attempts = static_cast<int>(f.number("judge_attempts"));
  l.http_attempts = static_cast<int>(f.number("http_attempts"));
  l.http_failures = static_cast<int>(f.number("http_failures"));
  l.screened_windows = static_cast<int>(f.number("screened_windows"));
  l.model_s = f.number("model_s");
  l.screen_s = f.number("screen_s");
  l.stale_steps = static_cast<std::int64_t>(f.number("stale_steps"));
  l.stale_ivs = static_cast<int>(f.number("stale_ivs"));
  if (const json::Value* tokens = f.get("tokens")) {
    detail::Fields t{*tokens, {}};
    l.tokens.input_tokens = static_cast<std::int64_t>(t.number("in"));
    l.tokens.output_tokens = static_cast<std::int64_t>(t.number("out"));
    l.tokens.cached_tokens = static_cast<std::int64_t>(t.number("cached"));
    if (f.problem.empty() && !t.problem.empty()) f.problem = "tokens: " + t.problem;
  }
  l.unchecked_chunks = static_cast<int>(f.number("unchecked_chunks"));
  if (value->find("inferences") != nullptr) {  // since 0.4.0: lines written before have no inference timing
    l.inferences = static_cast<int>(f.number("inferences"));
    l.inference_s = f.number("inference_s");
    l.inference_server_s = f.number("inference_server_s");
  }
  l.trace = f.text("trace");
  if (value->find("infra_failure") != nullptr) l.infra_failure = f.boolean("infra_failure");
  if (const json::Value* seams = value->find("seams")) {
    detail::Fields t{*seams, {}};
    l.seams.seams = static_cast<int>(t.number("n"));
    l.seams.jump_mean = t.number("jump_mean");
    l.seams.jump_max = t.number("jump_max");
    l.seams.inside_change_median = t.number("inside_change_median");
    l.seams.jerk_mean = t.number("jerk_mean");
    l.seams.inside_jerk_median = t.number("inside_jerk_median");
    if (f.problem.empty() && !t.problem.empty()) f.problem = "seams: " + t.problem;
  }
  if (value->find("seam_wait_s") != nullptr) {
    l.seam_wait_s = f.number("seam_wait_s");
    l.chunks_discarded = static_cast<int>(f.number("chunks_discarded"));
  }
  if (value->find("speculative_calls") != nullptr) {
    l.speculative_calls = static_cast<int>(f.number("speculative_calls"));
    l.speculative_used = static_cast<int>(f.number("speculative_used"));
  }
  if (value->find("video") != nullptr) l.video = f.text("video");  // absent: not filmed
  l.spotter = f.text("spotter");
  l.config = f.text("config");
  if (!f.problem.empty()) return fail(errc::invalid_input, f.problem);
  return l;
}

result<ResultsFile> read_results(const std::string& path, bool lenient) {
  ResultsFile file;
  if (!std::filesystem::exists(path)) return file;
  auto text = io::read_text(path, std::size_t{1} << 31);
  if (!text) return unexpected{text.error()};
  std::size_t at = 0;
  int number = 0;
  while (at < text->size()) {
    const auto newline = text->find('\n', at);
    if (newline == std::string::npos) {  // a write cut off by a kill: never acknowledged, so never counted
      file.torn_tail = true;
      break;
    }
    ++number;
    const std::string_view line(text->data() + at, newline - at);
    if (!line.empty()) {
      auto parsed = parse_result_line(line);
      if (!parsed && !lenient)
        return fail(errc::invalid_input, fmt::format("{}:{}: {}", path, number, parsed.error().message));
      if (parsed)
        file.lines.push_back(std::move(*parsed));
      else
        file.skipped.push_back(fmt::format("{}:{}: {}", path, number, parsed.error().message));
    }
    at = newline + 1;
    file.complete_bytes = at;
  }
  return file;
}

result<ResultsWriter> ResultsWriter::open(const std::string& path, std::size_t keep_bytes) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_CLOEXEC, 0644);
  if (fd < 0) return fail(errc::invalid_input, fmt::format("cannot write {}: {}", path, os_error()));
  // One writer per results file: a second run into the same directory (two shards given one --out) is refused.
  if (::flock(fd, LOCK_EX | LOCK_NB) != 0) {
    const bool busy = errno == EWOULDBLOCK;
    const std::string why = os_error();
    ::close(fd);
    return fail(errc::invalid_input, busy ? fmt::format("{} is being written by another spotter run", path)
                                          : fmt::format("cannot lock {}: {}", path, why));
  }
  if (::ftruncate(fd, static_cast<off_t>(keep_bytes)) != 0 || ::lseek(fd, 0, SEEK_END) < 0) {
    const std::string why = os_error();
    ::close(fd);
    return fail(errc::invalid_input, fmt::format("cannot write {}: {}", path, why));
  }
  return ResultsWriter(fd, path);
}

ResultsWriter::ResultsWriter(ResultsWriter&& other) noexcept : fd_(other.fd_), path_(std::move(other.path_)) {
  other.fd_ = -1;
}

ResultsWriter::~ResultsWriter() {
  if (fd_ >= 0) ::close(fd_);
}

result<void> ResultsWriter::append(const ResultLine& line) {
  const std::string text = to_json(line) + "\n";
  std::size_t done = 0;
  while (done < text.size()) {
    const ssize_t n = ::write(fd_, text.data() + done, text.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) return fail(errc::invalid_input, fmt::format("cannot write {}: {}", path_, os_error()));
    done += static_cast<std::size_t>(n);
  }
  if (::fsync(fd_) != 0) return fail(errc::invalid_input, fmt::format("cannot write {}: {}", path_, os_error()));
  return ok();
}

std::string to_json(const Manifest& m) {
  std::string arms;
  for (Arm a : m.arms) arms += fmt::format("{}\"{}\"", arms.empty() ? "" : ",", to_string(a));
  std::string out = "{\"spotter\":";
  append_json_string(out, m.spotter);
  out += ",\"config_hash\":";
  append_json_string(out, m.config_hash);
  out += ",\"set\":";
  append_json_string(out, m.set);
  out += ",\"set_hash\":";
  append_json_string(out, m.set_hash);
  out += fmt::format(R"(,"episodes":{},"shard":[{},{}],"arms":[{}],"seeds":[{}])", m.episodes, m.shard_index,
                     m.shard_count, arms, fmt::join(m.seeds, ","));
  out += ",\"sections\":{";
  for (std::size_t i = 0; i < m.sections.size(); ++i) {
    if (i > 0) out += ',';
    append_json_string(out, m.sections[i].first);
    out += ':';
    append_json_string(out, m.sections[i].second);
  }
  out += "}}";
  return out + "\n";
}

result<Manifest> parse_manifest(std::string_view text, const std::string& source) {
  auto value = json::parse(text);
  if (!value || !value->is_object())
    return fail(errc::invalid_input,
                source + ": not a manifest (" + (value ? std::string("not an object") : value.error().message) + ")");
  detail::Fields f{*value, {}};
  Manifest m;
  m.spotter = f.text("spotter");
  m.config_hash = f.text("config_hash");
  m.set = f.text("set");
  m.set_hash = f.text("set_hash");
  m.episodes = static_cast<std::size_t>(f.number("episodes"));
  if (const json::Value* shard = f.get("shard"); shard && shard->is_array() && shard->array().size() == 2 &&
                                                 shard->array()[0].is_number() && shard->array()[1].is_number()) {
    m.shard_index = static_cast<int>(shard->array()[0].number());
    m.shard_count = static_cast<int>(shard->array()[1].number());
  } else if (f.problem.empty()) {
    f.problem = "\"shard\" must be [index, count]";
  }
  if (const json::Value* arms = f.get("arms"); arms && arms->is_array())
    for (const auto& a : arms->array())
      if (auto arm = a.is_string() ? from_string<Arm>(a.string()) : std::nullopt) m.arms.push_back(*arm);
  if (const json::Value* seeds = value->find("seeds"); seeds && seeds->is_array())
    for (const auto& seed : seeds->array()) {
      if (auto exact = seed.uint64())
        m.seeds.push_back(*exact);
      else if (f.problem.empty())
        f.problem = "\"seeds\" must hold whole numbers";
    }
  if (const json::Value* sections = value->find("sections"); sections && sections->is_object())  // since 0.5
    for (const auto& [name, hash] : sections->object())
      if (hash.is_string()) m.sections.emplace_back(name, hash.string());
  if (!f.problem.empty()) return fail(errc::invalid_input, source + ": " + f.problem);
  return m;
}

result<void> write_file_atomically(const std::string& path, std::string_view text) {
  const std::string temporary = path + ".tmp";
  const int fd = ::open(temporary.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) return fail(errc::invalid_input, fmt::format("cannot write {}: {}", temporary, os_error()));
  const bool written = ::write(fd, text.data(), text.size()) == static_cast<ssize_t>(text.size()) && ::fsync(fd) == 0;
  const std::string why = os_error();
  ::close(fd);
  if (!written || std::rename(temporary.c_str(), path.c_str()) != 0)
    return fail(errc::invalid_input, fmt::format("cannot write {}: {}", path, written ? os_error() : why));
  return ok();
}

std::string set_hash(const std::vector<EpisodeId>& set) {
  std::string all;
  for (const auto& id : set) all += id.name() + "\n";
  return fmt::format("{:016x}", fnv1a(all));
}

result<void> claim_directory(const std::string& directory, const Manifest& m) {
  std::error_code ec;
  std::filesystem::create_directories(directory, ec);
  if (ec) return fail(errc::invalid_input, fmt::format("cannot create {}: {}", directory, ec.message()));
  if (!std::filesystem::is_directory(directory)) return fail(errc::invalid_input, directory + " is not a directory");
  const std::string path = directory + "/manifest.json";
  if (std::filesystem::exists(path)) {
    auto text = io::read_text(path, 1u << 20);
    if (!text) return unexpected{text.error()};
    auto earlier = parse_manifest(*text, path);
    if (!earlier) return unexpected{earlier.error()};
    auto refuse = [&](const std::string& what) {
      return fail(errc::invalid_input,
                  fmt::format("{} holds results of {}; use another --out, or the same config and set to resume",
                              directory, what));
    };
    if (earlier->spotter != m.spotter)
      return refuse(fmt::format("spotter {} (this is spotter {})", earlier->spotter, m.spotter));
    if (earlier->set != m.set || earlier->set_hash != m.set_hash)
      return refuse(earlier->set != m.set  ? fmt::format("another episode set ({} here, {} now)", earlier->set, m.set)
                    : earlier->set.empty() ? std::string("another episode set")
                                           : fmt::format("another episode set ({} holds other episodes now)", m.set));
    if (earlier->config_hash != m.config_hash) {
      std::string changed;  // the sections whose settings differ, when the directory recorded them
      for (const auto& [name, hash] : m.sections) {
        const auto before = std::find_if(earlier->sections.begin(), earlier->sections.end(),
                                         [&](const auto& s) { return s.first == name; });
        if (before == earlier->sections.end() || before->second != hash)
          changed += (changed.empty() ? "" : ", ") + ("[" + name + "]");
      }
      return refuse(fmt::format("another config ({}hash {} here, {} now)",
                                earlier->sections.empty() || changed.empty() ? "" : changed + " changed; ",
                                earlier->config_hash, m.config_hash));
    }
    if (earlier->shard_index != m.shard_index || earlier->shard_count != m.shard_count)
      return refuse(fmt::format("shard {}/{}", earlier->shard_index, earlier->shard_count));
    Manifest merged = *earlier;  // arms may be added to a directory
    for (Arm a : m.arms)
      if (std::find(merged.arms.begin(), merged.arms.end(), a) == merged.arms.end()) merged.arms.push_back(a);
    if (merged.arms.size() == earlier->arms.size()) return ok();
    return write_file_atomically(path, to_json(merged));
  }
  return write_file_atomically(path, to_json(m));
}

}  // namespace spotter::eval
