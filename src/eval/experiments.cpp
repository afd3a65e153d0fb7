// Correction by resampling on the embedded world: the policy alone until the oracle's first failed grasp, then the
// world and the policy restored to that chunk's start and the policy asked again with new seeds.
#include "spotter/eval/experiments.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <map>
#include <memory>

#include "json_fields.hpp"
#include "spotter/backends/policy/scripted_tabletop_policy.hpp"
#include "spotter/backends/sim/tabletop_world.hpp"
#include "spotter/codec/json.hpp"
#include "spotter/codec/json_escape.hpp"
#include "spotter/eval/results.hpp"
#include "spotter/io/read_file.hpp"
#include "spotter/version.hpp"

namespace spotter::eval {

bool grasp_attempted(const ChunkGrasp& g, double near_m) {
  return g.closest_m <= near_m && g.aperture_change_mm >= 8.0;
}

bool grasp_failed(const ChunkGrasp& g, double near_m) {
  // "Not held at the end, or held at the middle and dropped by the end": both leave it not held at the end.
  return grasp_attempted(g, near_m) && !g.held_at_end && !g.task_done;
}

bool CorrectionLine::corrected() const noexcept {
  return std::any_of(attempts.begin(), attempts.end(), [](const CorrectionAttempt& a) { return a.lifted; });
}

namespace {

constexpr double lift_m = 0.05;  // "lifted": held and this much above where it rested

/// The world and the stand-in of one episode, and what the oracle watches: the carrying arm and the object.
struct Episode {
  std::unique_ptr<sim::TabletopWorld> world;
  std::unique_ptr<policy::ScriptedTabletopPolicy> policy;
  std::int64_t budget = 0;
  int carrier = 0;  // the arm that carries the object (the right one, 1, on the bimanual task)
  std::string object;
  double rest_z = 0;  // the object's height at the start [m]

  bool held() const { return world->object_held(object, carrier); }
  bool lifted() const { return held() && world->object_position(object).z() >= rest_z + lift_m; }
  double distance() const {
    return (world->arm(carrier).ee_pose.translation() - world->object_position(object)).norm();
  }

  /// Executes up to `steps` rows of `chunk`: what the oracle saw; `lifted_any` is set when the object is lifted at
  /// a step from `lift_counts_from` on.
  ChunkGrasp execute(const ActionChunk& chunk, std::int64_t steps, bool& lifted_any, std::int64_t lift_counts_from) {
    ChunkGrasp g;
    const Eigen::Index columns = 7 * world->arm_count();
    double smallest = world->arm(carrier).aperture_mm, largest = smallest;
    g.closest_m = distance();
    const std::int64_t rows = std::min<std::int64_t>(steps, chunk.actions.rows());
    for (std::int64_t i = 0; i < rows; ++i) {
      world->step_arms(chunk.actions.row(static_cast<Eigen::Index>(i)).head(columns).transpose());
      const double aperture = world->arm(carrier).aperture_mm;
      smallest = std::min(smallest, aperture);
      largest = std::max(largest, aperture);
      g.closest_m = std::min(g.closest_m, distance());
      lifted_any = lifted_any || (world->steps() >= lift_counts_from && lifted());
      if (world->task_succeeded()) break;  // the episode ends between steps when the task is done
    }
    g.aperture_change_mm = largest - smallest;
    g.held_at_end = held();
    g.task_done = world->task_succeeded();
    return g;
  }
};

/// The policy's seed for attempt k (1-based) of an episode: new, and the same on every run.
std::uint64_t attempt_seed(std::uint64_t env_seed, int k) {
  return static_cast<std::uint64_t>(policy::keyed_draw(env_seed, 0x5eed, static_cast<std::uint64_t>(k)) * 0x1.0p53);
}

/// Runs the policy from where the world is to the end of the budget: whether it lifted the object once the failed
/// chunk would have ended (after a drop the object is still up when the chunk begins), and the task's end.
CorrectionAttempt roll_out(Episode& e, policy::ScriptedTabletopPolicy& p, std::int64_t lift_counts_from) {
  CorrectionAttempt a;
  while (e.world->steps() < e.budget && !e.world->task_succeeded()) {
    const ActionChunk chunk = p.next_chunk(policy::truth_of(*e.world));
    const std::int64_t steps = std::min<std::int64_t>(chunk.execute_steps, e.budget - e.world->steps());
    if (steps <= 0) break;
    e.execute(chunk, steps, a.lifted, lift_counts_from);
  }
  a.succeeded = e.world->task_succeeded();
  a.lifted = a.lifted || a.succeeded;  // a placement lifted it, however soon after the restore it was done
  a.steps = e.world->steps();
  return a;
}

std::string line_text(const CorrectionLine& l) { return to_json(l) + "\n"; }

}  // namespace

result<CorrectionRun> run_correction(const EvalConfig& c, const std::vector<EpisodeId>& episodes,
                                     const CorrectionOptions& options) {
  if (c.world.kind != WorldKind::tabletop || c.policy.kind != PolicyKind::scripted)
    return fail(
        errc::invalid_input,
        "spotter experiment correction runs the scripted policy on the embedded world (world.kind = "
        "\"tabletop\", policy.kind = \"scripted\"); a policy server or a simulator service is not supported yet");
  if (options.attempts < 1 || options.attempts > 16)
    return fail(errc::invalid_input, fmt::format("--attempts {}: 1 to 16", options.attempts));
  if (!(options.near_m > 0 && options.near_m <= 0.5))
    return fail(errc::invalid_input, fmt::format("--near-m {}: more than 0 and at most 0.5 m", options.near_m));
  CorrectionRun run;
  const std::string dir = options.out.empty() ? c.run.out : options.out;
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) return fail(errc::invalid_input, fmt::format("cannot make {}: {}", dir, ec.message()));
  run.path = (std::filesystem::path(dir) / "correction.jsonl").string();
  const std::string partial = run.path + ".partial";
  std::unique_ptr<std::FILE, int (*)(std::FILE*)> out(std::fopen(partial.c_str(), "w"), std::fclose);
  if (!out) return fail(errc::invalid_input, fmt::format("cannot write {}", partial));

  const PolicyPreset preset = preset_of(c.episode.policy);
  policy::FailureRates rates;
  rates.missed_grasp = c.policy.missed_grasp;
  rates.premature_release = c.policy.premature_release;
  rates.wrong_object = c.policy.wrong_object;
  rates.stops_early = c.policy.stops_early;
  rates.retry_by_chance = c.policy.retry_by_chance;
  for (const auto& id : episodes) {
    auto spec = sim::find_task(id.task);
    if (!spec) return unexpected{spec.error()};
    if (spec->object.empty()) {  // the drawer tasks grasp no object
      ++run.skipped_tasks;
      continue;
    }
    const std::uint64_t env_seed = sim::environment_seed(id.seed, id.episode);
    sim::WorldOptions world_options;
    world_options.render = false;  // the stand-in and the oracle read the state; nothing looks
    auto world = sim::TabletopWorld::create(*spec, env_seed, world_options);
    if (!world) return unexpected{world.error()};
    Episode e;
    e.world = std::move(*world);
    // The evaluation's stand-in for this episode: its seed and rates, so that its failures are the policy alone's.
    e.policy = std::make_unique<policy::ScriptedTabletopPolicy>(*e.world, env_seed + 7, preset.horizon_steps,
                                                                preset.chunk_steps, rates);
    e.budget = static_cast<std::int64_t>(c.episode.budget_factor * spec->official_steps + 0.5);
    e.carrier = spec->arms == 2 ? 1 : 0;
    e.object = spec->object;
    e.rest_z = e.world->object_position(e.object).z();
    ++run.episodes;

    // The policy alone, a chunk at a time, until the oracle sees a failed grasp.
    std::vector<double> saved_world;
    std::optional<policy::ScriptedTabletopPolicy> saved_policy;
    CorrectionLine line;
    line.id = id;
    line.budget_steps = e.budget;
    bool failed = false, lifted = false;
    std::int64_t failed_chunk_end = 0;
    for (int chunk_no = 1; !failed && e.world->steps() < e.budget && !e.world->task_succeeded(); ++chunk_no) {
      saved_world = e.world->snapshot();
      saved_policy.emplace(*e.policy);
      line.failed_at_step = e.world->steps();
      const ActionChunk chunk = e.policy->next_chunk(policy::truth_of(*e.world));
      const std::int64_t steps = std::min<std::int64_t>(chunk.execute_steps, e.budget - e.world->steps());
      failed = grasp_failed(e.execute(chunk, steps, lifted, 0), options.near_m);
      line.failed_chunk = chunk_no;
      failed_chunk_end = e.world->steps();
    }
    if (!failed) continue;
    const auto& drawn = e.policy->failures(e.carrier == 1 ? 1 : 0);
    const auto last = std::find_if(drawn.rbegin(), drawn.rend(),
                                   [](auto f) { return f != policy::ScriptedTabletopPolicy::Failure::none; });
    line.failure = last == drawn.rend() ? "none" : std::string(to_string(*last));
    for (int k = 1; k <= options.attempts; ++k) {
      e.world->restore(saved_world);
      policy::ScriptedTabletopPolicy resampled = *saved_policy;
      const std::uint64_t seed = attempt_seed(env_seed, k);
      resampled.reseed(seed);
      CorrectionAttempt attempt = roll_out(e, resampled, failed_chunk_end);
      attempt.seed = seed;
      line.attempts.push_back(attempt);
    }
    const std::string text = line_text(line);
    if (std::fwrite(text.data(), 1, text.size(), out.get()) != text.size() || std::fflush(out.get()) != 0)
      return fail(errc::invalid_input, fmt::format("cannot write {}", partial));
    run.lines.push_back(std::move(line));
  }
  if (std::fclose(out.release()) != 0) return fail(errc::invalid_input, fmt::format("cannot write {}", partial));
  std::filesystem::rename(partial, run.path, ec);
  if (ec) return fail(errc::invalid_input, fmt::format("cannot name {}: {}", run.path, ec.message()));
  return run;
}

Bootstrap correction_rate(const std::vector<CorrectionLine>& lines, std::uint64_t seed) {
  std::vector<double> corrected;
  for (const auto& l : lines) corrected.push_back(l.corrected() ? 1.0 : 0.0);
  return bootstrap_mean(corrected, seed);
}

std::string to_json(const CorrectionLine& l) {
  std::string out = "{\"task\":";
  append_json_string(out, l.id.task);
  out += fmt::format(R"(,"seed":{},"episode":{},"failed_chunk":{},"failed_at_step":{},"budget_steps":{},"failure":)",
                     l.id.seed, l.id.episode, l.failed_chunk, l.failed_at_step, l.budget_steps);
  append_json_string(out, l.failure);
  out += ",\"attempts\":[";
  for (std::size_t k = 0; k < l.attempts.size(); ++k) {
    const auto& a = l.attempts[k];
    out += fmt::format(R"({}{{"seed":{},"lifted":{},"success":{},"steps":{}}})", k == 0 ? "" : ",", a.seed, a.lifted,
                       a.succeeded, a.steps);
  }
  out += fmt::format(R"(],"corrected":{},"spotter":)", l.corrected());
  append_json_string(out, version_string);
  return out + "}";
}

result<CorrectionLine> parse_correction_line(std::string_view text) {
  auto value = json::parse(text);
  if (!value) return unexpected{value.error()};
  if (!value->is_object()) return fail(errc::invalid_input, "a correction line must be a JSON object");
  detail::Fields f{*value, {}};
  CorrectionLine l;
  l.id.task = f.text("task");
  l.id.seed = f.whole("seed");
  l.id.episode = f.whole("episode");
  l.failed_chunk = static_cast<int>(f.whole("failed_chunk"));
  l.failed_at_step = static_cast<std::int64_t>(f.whole("failed_at_step"));
  l.budget_steps = static_cast<std::int64_t>(f.whole("budget_steps"));
  l.failure = f.text("failure");
  const bool corrected = f.boolean("corrected");
  const json::Value* attempts = f.get("attempts");
  if (f.problem.empty() && !attempts->is_array()) f.problem = "\"attempts\" must be an array";
  if (f.problem.empty())
    for (const auto& a : attempts->array()) {
      if (!a.is_object()) {
        f.problem = "an attempt must be an object";
        break;
      }
      detail::Fields t{a, {}};
      CorrectionAttempt attempt;
      attempt.seed = t.whole("seed");
      attempt.lifted = t.boolean("lifted");
      attempt.succeeded = t.boolean("success");
      attempt.steps = static_cast<std::int64_t>(t.whole("steps"));
      if (!t.problem.empty()) {
        f.problem = "attempt: " + t.problem;
        break;
      }
      l.attempts.push_back(attempt);
    }
  if (!f.problem.empty()) return fail(errc::invalid_input, f.problem);
  if (l.attempts.empty()) return fail(errc::invalid_input, "\"attempts\" is empty");
  if (corrected != l.corrected())
    return fail(errc::invalid_input, "\"corrected\" disagrees with the attempts (corrected = any attempt lifted)");
  return l;
}

result<std::vector<CorrectionLine>> read_correction(const std::string& path) {
  auto text = io::read_text(path);
  if (!text) return unexpected{text.error()};
  std::vector<CorrectionLine> lines;
  std::size_t at = 0;
  for (int number = 1; at < text->size(); ++number) {
    std::size_t end = text->find('\n', at);
    if (end == std::string::npos) end = text->size();
    const std::string_view line(text->data() + at, end - at);
    at = end + 1;
    if (line.empty()) continue;
    auto parsed = parse_correction_line(line);
    if (!parsed) return fail(errc::invalid_input, fmt::format("{}:{}: {}", path, number, parsed.error().message));
    lines.push_back(std::move(*parsed));
  }
  return lines;
}

std::string render_correction(const std::vector<CorrectionLine>& lines) {
  if (lines.empty()) return "Correction by resampling: no oracle-detected failure\n";
  const Bootstrap cr = correction_rate(lines);
  const std::size_t attempts = lines.front().attempts.size();
  std::string out = fmt::format(
      "Correction by resampling (the paper's Section 3.1): {} oracle-detected failures, {} new seeds each, every "
      "attempt run to the end of the budget\n",
      lines.size(), attempts);
  out += fmt::format("  CR = {:.1f}% [{:.1f}, {:.1f}] (95% bootstrap over failures, 1,000 resamples)\n", 100 * cr.mean,
                     100 * cr.interval.low, 100 * cr.interval.high);
  // Per attempt: whether the first seed alone, or any of the first k, would have done (the curve of k).
  std::string by_k;
  for (std::size_t k = 1; k <= attempts; ++k) {
    int any = 0;
    for (const auto& l : lines)
      any += std::any_of(l.attempts.begin(),
                         l.attempts.begin() + static_cast<std::ptrdiff_t>(std::min(k, l.attempts.size())),
                         [](const CorrectionAttempt& a) { return a.lifted; })
                 ? 1
                 : 0;
    by_k += fmt::format("{}k <= {}: {:.1f}%", k == 1 ? "" : ", ", k, 100.0 * any / static_cast<double>(lines.size()));
  }
  out += "  lifted within the first k attempts: " + by_k + "\n";
  int done = 0;
  for (const auto& l : lines)
    done += std::any_of(l.attempts.begin(), l.attempts.end(), [](const CorrectionAttempt& a) { return a.succeeded; });
  out += fmt::format("  the task done in some attempt: {:.1f}% of failures\n",
                     100.0 * done / static_cast<double>(lines.size()));
  std::map<std::string, std::pair<int, int>> by_task, by_failure;
  for (const auto& l : lines) {
    auto& t = by_task[l.id.task];
    auto& f = by_failure[l.failure];
    t.first += l.corrected() ? 1 : 0, t.second += 1;
    f.first += l.corrected() ? 1 : 0, f.second += 1;
  }
  out += "  per task:";
  for (const auto& [task, n] : by_task) out += fmt::format(" {} {}/{}", task, n.first, n.second);
  out += "\n  per drawn failure:";
  for (const auto& [failure, n] : by_failure) out += fmt::format(" {} {}/{}", failure, n.first, n.second);
  return out + "\n";
}

}  // namespace spotter::eval
