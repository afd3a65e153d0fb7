// Correction by resampling on the embedded world: the policy alone until the oracle's first failed grasp, then the
// world and the policy restored to that chunk's start and the policy asked again with new seeds.
#include "spotter/eval/experiments.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <memory>
#include <optional>
#include <random>
#include <set>

#include "json_fields.hpp"
#include "spotter/backends/heuristic/colour_perception.hpp"
#include "spotter/backends/heuristic/evidence.hpp"
#include "spotter/backends/policy/scripted_tabletop_policy.hpp"
#include "spotter/backends/sim/tabletop_world.hpp"
#include "spotter/codec/fnv1a.hpp"
#include "spotter/codec/json.hpp"
#include "spotter/codec/json_escape.hpp"
#include "spotter/eval/results.hpp"
#include "spotter/io/read_file.hpp"
#include "spotter/primitives/back_projection.hpp"
#include "spotter/version.hpp"

namespace spotter::eval {

bool grasp_attempted(const ChunkGrasp& g, double near_m) {
  return g.closest_m <= near_m && g.aperture_change_mm >= 8.0;
}

bool grasp_failed(const ChunkGrasp& g, double near_m) {
  // "Not held at the end, or held at the middle and dropped by the end": both leave it not held at the end.
  return grasp_attempted(g, near_m) && !g.held_at_end && !g.task_done;
}

bool GraspOracle::failed_after(const ChunkGrasp& g) {
  const bool attempted = pending || grasp_attempted(g, near_m);
  if (!attempted || g.held_at_end || g.task_done) {
    pending = false;
    return false;
  }
  if (g.fingers_moving && !pending) {  // still closing: the next chunk's end decides
    pending = true;
    return false;
  }
  pending = false;
  return true;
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
  std::string instruction;
  std::uint64_t env_seed = 0;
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
    double last_aperture = smallest;
    for (std::int64_t i = 0; i < rows; ++i) {
      last_aperture = world->arm(carrier).aperture_mm;
      world->step_arms(chunk.actions.row(static_cast<Eigen::Index>(i)).head(columns).transpose());
      const double aperture = world->arm(carrier).aperture_mm;
      smallest = std::min(smallest, aperture);
      largest = std::max(largest, aperture);
      g.closest_m = std::min(g.closest_m, distance());
      g.held_any = g.held_any || held();
      lifted_any = lifted_any || (world->steps() >= lift_counts_from && lifted());
      if (world->task_succeeded()) break;  // the episode ends between steps when the task is done
    }
    g.aperture_change_mm = largest - smallest;
    g.fingers_moving = last_aperture - world->arm(carrier).aperture_mm > 0.5;  // still closing
    g.held_at_end = held();
    g.task_done = world->task_succeeded();
    return g;
  }
};

/// The config's stand-in for an episode, its world (rendering when `render`) and what the oracle watches; null for
/// a task without an object to grasp.
result<std::unique_ptr<Episode>> make_episode(const EvalConfig& c, const EpisodeId& id, bool render) {
  auto spec = sim::find_task(id.task);
  if (!spec) return unexpected{spec.error()};
  if (spec->object.empty()) return std::unique_ptr<Episode>{};
  const std::uint64_t env_seed = sim::environment_seed(id.seed, id.episode);
  sim::WorldOptions world_options;
  world_options.image_px = c.world.image_px;
  world_options.render = render;  // the stand-in and the oracle read the state; only an image scorer looks
  auto world = sim::TabletopWorld::create(*spec, env_seed, world_options);
  if (!world) return unexpected{world.error()};
  auto e = std::make_unique<Episode>();
  e->world = std::move(*world);
  e->env_seed = env_seed;
  const PolicyPreset preset = preset_of(c.episode.policy);
  policy::FailureRates rates;
  rates.missed_grasp = c.policy.missed_grasp;
  rates.premature_release = c.policy.premature_release;
  rates.wrong_object = c.policy.wrong_object;
  rates.stops_early = c.policy.stops_early;
  rates.retry_by_chance = c.policy.retry_by_chance;
  // The evaluation's stand-in for this episode: its seed and rates, so that its failures are the policy alone's.
  e->policy = std::make_unique<policy::ScriptedTabletopPolicy>(*e->world, env_seed + 7, preset.horizon_steps,
                                                               preset.chunk_steps, rates);
  e->budget = static_cast<std::int64_t>(c.episode.budget_factor * spec->official_steps + 0.5);
  e->carrier = spec->arms == 2 ? 1 : 0;
  e->object = spec->object;
  e->instruction = spec->instruction;
  e->rest_z = e->world->object_position(e->object).z();
  return e;
}

/// The embedded world and the scripted policy, or an error saying that nothing else is supported yet.
result<void> embedded_only(const EvalConfig& c, std::string_view experiment) {
  if (c.world.kind == WorldKind::tabletop && c.policy.kind == PolicyKind::scripted) return ok();
  return fail(errc::invalid_input,
              fmt::format("spotter experiment {} runs the scripted policy on the embedded world (world.kind = "
                          "\"tabletop\", policy.kind = \"scripted\"); a policy server or a simulator service is not "
                          "supported yet",
                          experiment));
}

/// correction.jsonl or ranking.jsonl, written a line at a time as NAME.partial and named when complete.
struct LineFile {
  std::string path, partial;
  std::unique_ptr<std::FILE, int (*)(std::FILE*)> file{nullptr, std::fclose};

  static result<LineFile> open(const std::string& dir, const std::string& name) {
    std::error_code ec;
    std::filesystem::create_directories(dir, ec);
    if (ec) return fail(errc::invalid_input, fmt::format("cannot make {}: {}", dir, ec.message()));
    LineFile f;
    f.path = (std::filesystem::path(dir) / name).string();
    f.partial = f.path + ".partial";
    f.file.reset(std::fopen(f.partial.c_str(), "w"));
    if (!f.file) return fail(errc::invalid_input, fmt::format("cannot write {}", f.partial));
    return f;
  }
  result<void> write(const std::string& line) {
    const std::string text = line + "\n";
    if (std::fwrite(text.data(), 1, text.size(), file.get()) != text.size() || std::fflush(file.get()) != 0)
      return fail(errc::invalid_input, fmt::format("cannot write {}", partial));
    return ok();
  }
  result<void> close() {
    if (std::fclose(file.release()) != 0) return fail(errc::invalid_input, fmt::format("cannot write {}", partial));
    std::error_code ec;
    std::filesystem::rename(partial, path, ec);
    if (ec) return fail(errc::invalid_input, fmt::format("cannot name {}: {}", path, ec.message()));
    return ok();
  }
};

/// The policy's seed for attempt k (1-based) of an episode: new, the same on every run, and keyed by the task too
/// (the same episode index of two tasks draws independent attempts, as the bootstrap over failures assumes).
std::uint64_t attempt_seed(const std::string& task, std::uint64_t env_seed, int k) {
  return static_cast<std::uint64_t>(policy::keyed_draw(fnv1a(task) ^ env_seed, 0x5eed, static_cast<std::uint64_t>(k)) *
                                    0x1.0p53);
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

}  // namespace

result<CorrectionRun> run_correction(const EvalConfig& c, const std::vector<EpisodeId>& episodes,
                                     const CorrectionOptions& options) {
  if (auto supported = embedded_only(c, "correction"); !supported) return unexpected{supported.error()};
  if (options.attempts < 1 || options.attempts > 16)
    return fail(errc::invalid_input, fmt::format("--attempts {}: 1 to 16", options.attempts));
  if (!(options.near_m > 0 && options.near_m <= 0.5))
    return fail(errc::invalid_input, fmt::format("--near-m {}: more than 0 and at most 0.5 m", options.near_m));
  CorrectionRun run;
  auto out = LineFile::open(options.out.empty() ? c.run.out : options.out, "correction.jsonl");
  if (!out) return unexpected{out.error()};
  run.path = out->path;
  for (const auto& id : episodes) {
    auto made = make_episode(c, id, false);
    if (!made) return unexpected{made.error()};
    if (!*made) {  // the drawer tasks grasp no object
      ++run.skipped_tasks;
      continue;
    }
    Episode& e = **made;
    const std::uint64_t env_seed = e.env_seed;
    ++run.episodes;

    // The policy alone, a chunk at a time, until the oracle sees a failed grasp; the world and the policy as they
    // were when the chunk of that attempt began.
    struct Start {
      std::vector<double> world;
      std::optional<policy::ScriptedTabletopPolicy> policy;
      std::int64_t step = 0;
      int chunk = 0;
    } now, attempt;
    CorrectionLine line;
    line.id = id;
    line.budget_steps = e.budget;
    GraspOracle oracle{options.near_m};
    bool failed = false, lifted = false;
    std::int64_t seen_at = 0;  // the step at which the oracle saw it
    for (int chunk_no = 1; !failed && e.world->steps() < e.budget && !e.world->task_succeeded(); ++chunk_no) {
      now = {e.world->snapshot(), *e.policy, e.world->steps(), chunk_no};
      if (!oracle.pending) attempt = now;  // a pending attempt began a chunk earlier
      const ActionChunk chunk = e.policy->next_chunk(policy::truth_of(*e.world));
      const std::int64_t steps = std::min<std::int64_t>(chunk.execute_steps, e.budget - e.world->steps());
      failed = oracle.failed_after(e.execute(chunk, steps, lifted, 0));
    }
    if (!failed) continue;
    seen_at = e.world->steps();
    line.failed_chunk = attempt.chunk;
    line.failed_at_step = attempt.step;
    // The draw of the phase in progress (the approach or the carry that failed).
    line.failure = std::string(to_string(e.policy->failures(e.carrier == 1 ? 1 : 0).back()));
    for (int k = 1; k <= options.attempts; ++k) {
      e.world->restore(attempt.world);
      policy::ScriptedTabletopPolicy resampled = *attempt.policy;
      const std::uint64_t seed = attempt_seed(id.task, env_seed, k);
      resampled.reseed(seed);
      CorrectionAttempt tried = roll_out(e, resampled, seen_at);
      tried.seed = seed;
      line.attempts.push_back(tried);
    }
    if (auto written = out->write(to_json(line)); !written) return unexpected{written.error()};
    run.lines.push_back(std::move(line));
  }
  if (auto closed = out->close(); !closed) return unexpected{closed.error()};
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

namespace {

/// Calls `each` with every non-empty line of the file; its first error comes back as "FILE:LINE: what".
template <class Each>
result<void> each_line(const std::string& path, Each each) {
  auto text = io::read_text(path);
  if (!text) return unexpected{text.error()};
  std::size_t at = 0;
  for (int number = 1; at < text->size(); ++number) {
    std::size_t end = text->find('\n', at);
    if (end == std::string::npos) end = text->size();
    const std::string_view line(text->data() + at, end - at);
    at = end + 1;
    if (line.empty()) continue;
    if (result<void> done = each(line); !done)
      return fail(errc::invalid_input, fmt::format("{}:{}: {}", path, number, done.error().message));
  }
  return ok();
}

}  // namespace

result<std::vector<CorrectionLine>> read_correction(const std::string& path) {
  std::vector<CorrectionLine> lines;
  auto read = each_line(path, [&](std::string_view line) -> result<void> {
    auto parsed = parse_correction_line(line);
    if (!parsed) return unexpected{parsed.error()};
    lines.push_back(std::move(*parsed));
    return ok();
  });
  if (!read) return unexpected{read.error()};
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

// ---- judging a correction -------------------------------------------------------------------------------------

std::vector<double> RandomScorer::score(const StateView& v) const {
  std::vector<double> out;
  for (std::size_t k = 0; k < v.candidates.size(); ++k) out.push_back(policy::keyed_draw(seed, v.key, k));
  return out;
}

std::vector<double> ReachScorer::score(const StateView& v) const {
  std::vector<double> out(v.candidates.size(), -1.0);
  if (v.left.empty() || v.carrier < 0 || v.carrier >= static_cast<int>(v.arms.size())) return out;
  // Where the left camera sees the colour the instruction names for this arm (the supervisor's own reading of it:
  // on the bimanual task, the right arm's object, not the left arm's handle), back-projected with its own depth.
  const auto targets = heuristic::arm_targets(v.instruction);
  const std::size_t arm = targets.size() == 1 ? 0 : static_cast<std::size_t>(v.carrier);
  if (arm >= targets.size() || !targets[arm]) return out;
  const auto pixel = heuristic::locate(v.left, targets[arm]->colour, true);
  if (!pixel) return out;
  const auto seen = back_project_pixel(v.left_camera, v.left_depth, pixel->first, pixel->second);
  if (!seen) return out;
  const auto carrier = static_cast<std::size_t>(v.carrier);
  const int columns = 7 * static_cast<int>(v.arms.size());
  const int at = 7 * v.carrier;
  const double closed_now = carrier < v.gripper_commands.size() ? v.gripper_commands[carrier] : -1.0;
  for (std::size_t k = 0; k < v.candidates.size(); ++k) {
    const Eigen::MatrixXd& a = v.candidates[k].actions;
    if (a.cols() < columns || a.rows() == 0) continue;
    // Its commanded motion from where the hand is, to the row where it closes the gripper.
    Eigen::Vector3d hand = v.arms[carrier].ee_pose.translation();
    if (closed_now > 0 && a(0, at + 6) > 0) {  // closed already, and kept closed: it grasps where the hand is
      out[k] = -(hand - *seen).norm();
      continue;
    }
    double before = closed_now;
    for (Eigen::Index i = 0; i < a.rows(); ++i) {
      hand += a.row(i).segment(at, 3).transpose().cwiseMax(-1).cwiseMin(1) * v.translation_scale_m;
      const double command = a(i, at + 6);
      if (command > 0 && before <= 0) {
        out[k] = -(hand - *seen).norm();
        break;
      }
      before = command;
    }
  }
  return out;
}

bool usable(const RankingState& state) {
  bool success = false, failure = false;
  for (const auto& c : state.candidates) (c.grasped ? success : failure) = true;
  return success && failure;
}

namespace {

/// The (successful, failed) pairs of a state and the credit scorer `index` earns on them (1 ranked right, 1/2 tied).
std::pair<int, double> pair_credit(const RankingState& state, std::size_t index) {
  int pairs = 0;
  double credit = 0;
  for (const auto& good : state.candidates)
    for (const auto& bad : state.candidates) {
      if (!good.grasped || bad.grasped || index >= good.scores.size() || index >= bad.scores.size()) continue;
      ++pairs;
      credit += good.scores[index] > bad.scores[index] ? 1.0 : good.scores[index] == bad.scores[index] ? 0.5 : 0.0;
    }
  return {pairs, credit};
}

}  // namespace

ScorerAccuracy pairwise_accuracy(const std::vector<RankingState>& states, std::size_t index, Regime regime,
                                 std::string scorer, std::uint64_t seed) {
  ScorerAccuracy a;
  a.scorer = std::move(scorer);
  a.regime = regime;
  std::vector<std::pair<int, double>> per_state;
  for (const auto& s : states) {
    if (s.regime != regime) continue;
    ++a.states;
    if (!usable(s)) continue;
    ++a.usable;
    per_state.push_back(pair_credit(s, index));
  }
  double credit = 0;
  for (const auto& [pairs, c] : per_state) a.pairs += pairs, credit += c;
  if (a.pairs == 0) return a;
  a.accuracy = credit / a.pairs;
  if (!a.has_interval()) return a;  // one state: every resample is that state
  // The percentile bootstrap over states: resample usable states, pool their pairs.
  std::mt19937_64 rng(seed);
  std::uniform_int_distribution<std::size_t> pick(0, per_state.size() - 1);
  std::vector<double> resampled;
  for (int r = 0; r < 1000; ++r) {
    int pairs = 0;
    double c = 0;
    for (std::size_t i = 0; i < per_state.size(); ++i) {
      const auto& one = per_state[pick(rng)];
      pairs += one.first, c += one.second;
    }
    resampled.push_back(pairs == 0 ? 0.5 : c / pairs);  // (a state without this scorer's scores has no pairs)
  }
  std::sort(resampled.begin(), resampled.end());
  a.interval = {resampled[25], resampled[974]};
  return a;
}

namespace {

/// A saved state of the policy-alone rollout: the world, the policy, and why it was saved.
struct SavedState {
  std::vector<double> world;
  std::optional<policy::ScriptedTabletopPolicy> policy;
  Regime regime = Regime::normal;
  std::int64_t step = 0;
};

/// The key of a saved state: its task, episode, regime and step, mixed (never the same for two states of a run).
std::uint64_t state_key(const EpisodeId& id, Regime regime, std::int64_t step) {
  const std::uint64_t episode = sim::environment_seed(id.seed, id.episode);
  const auto bits = [](double draw) { return static_cast<std::uint64_t>(draw * 0x1.0p53); };
  return bits(policy::keyed_draw(fnv1a(id.task) ^ episode, static_cast<std::uint64_t>(regime),
                                 static_cast<std::uint64_t>(step)));
}

/// Candidate k's seed at a state.
std::uint64_t candidate_seed(std::uint64_t state, int k) {
  return static_cast<std::uint64_t>(policy::keyed_draw(state, 0xca4d, static_cast<std::uint64_t>(k)) * 0x1.0p53);
}

}  // namespace

result<RankingRun> run_ranking(const EvalConfig& c, const std::vector<EpisodeId>& episodes,
                               const RankingOptions& given) {
  RankingOptions options = given;  // (the scorers are shared, not copied)
  if (auto supported = embedded_only(c, "ranking"); !supported) return unexpected{supported.error()};
  if (options.candidates < 2 || options.candidates > 64)
    return fail(errc::invalid_input, fmt::format("--candidates {}: 2 to 64", options.candidates));
  if (options.horizon_steps < 1 || options.horizon_steps > 1000)
    return fail(errc::invalid_input, fmt::format("--horizon {}: 1 to 1000 steps", options.horizon_steps));
  if (options.scorers.empty()) {
    options.scorers.push_back(any_scorer(RandomScorer{}));
    options.scorers.push_back(any_scorer(ReachScorer{}));
  }
  const bool images = std::any_of(options.scorers.begin(), options.scorers.end(),
                                  [](const AnyCandidateScorer& s) { return s.needs_images; });
  RankingRun run;
  for (const auto& s : options.scorers) run.scorers.push_back(s.name);
  auto out = LineFile::open(options.out.empty() ? c.run.out : options.out, "ranking.jsonl");
  if (!out) return unexpected{out.error()};
  run.path = out->path;
  for (const auto& id : episodes) {
    auto made = make_episode(c, id, images);
    if (!made) return unexpected{made.error()};
    if (!*made) continue;  // the drawer tasks grasp no object
    Episode& e = **made;
    ++run.episodes;
    // The policy alone to the end of its budget; the triggers pick the states.
    std::vector<SavedState> saved;
    bool grasped_once = false, ignored = false;
    GraspOracle oracle;
    while (e.world->steps() < e.budget && !e.world->task_succeeded()) {
      SavedState start{e.world->snapshot(), *e.policy, Regime::normal, e.world->steps()};
      const bool held_before = e.held();
      const ActionChunk chunk = e.policy->next_chunk(policy::truth_of(*e.world));
      const std::int64_t steps = std::min<std::int64_t>(chunk.execute_steps, e.budget - e.world->steps());
      const ChunkGrasp g = e.execute(chunk, steps, ignored, 0);
      if (!grasped_once && !held_before && g.held_at_end) {  // just before its first grasp
        grasped_once = true;
        saved.push_back(std::move(start));
      }
      if (oracle.failed_after(g))
        saved.push_back({e.world->snapshot(), *e.policy, Regime::post_failure, e.world->steps()});
    }
    for (auto& state : saved) {
      RankingState ranked;
      ranked.id = id;
      ranked.regime = state.regime;
      ranked.step = state.step;
      // The candidates, each from the same state with its own seed; scored before any of them runs.
      StateView view;
      view.key = state_key(id, state.regime, state.step);
      view.instruction = e.instruction;
      view.carrier = e.carrier;
      view.translation_scale_m = sim::TabletopWorld::translation_scale_m;
      e.world->restore(state.world);
      for (int a = 0; a < e.world->arm_count(); ++a) {
        view.arms.push_back(e.world->arm(a));
        view.gripper_commands.push_back(e.world->gripper_command(a));
      }
      if (images) {
        auto rendered = e.world->render("left");
        auto model = e.world->camera_model("left");
        if (!rendered) return unexpected{rendered.error()};
        if (!model) return unexpected{model.error()};
        view.left = rendered->rgb;
        view.left_depth = rendered->depth;
        view.left_camera = *model;
      }
      std::vector<policy::ScriptedTabletopPolicy> policies;
      for (int k = 0; k < options.candidates; ++k) {
        policies.push_back(*state.policy);
        const std::uint64_t seed = candidate_seed(view.key, k);
        policies.back().reseed(seed);
        view.candidates.push_back(policies.back().next_chunk(policy::truth_of(*e.world)));
        ranked.candidates.push_back({seed, false, {}});
      }
      for (auto& scorer : options.scorers) {
        auto scored = scorer.score(view);
        if (!scored)
          return fail(errc::adapter_failure, fmt::format("scorer {}: {}", scorer.name, scored.error().message));
        const std::vector<double>& scores = *scored;
        if (scores.size() != view.candidates.size())
          return fail(errc::invalid_input, fmt::format("scorer {} gave {} scores for {} candidates", scorer.name,
                                                       scores.size(), view.candidates.size()));
        if (!std::all_of(scores.begin(), scores.end(), [](double x) { return std::isfinite(x); }))
          return fail(errc::invalid_input,
                      fmt::format("scorer {} gave a score that is not a finite number", scorer.name));
        for (std::size_t k = 0; k < scores.size(); ++k) ranked.candidates[k].scores.push_back(scores[k]);
      }
      // Each candidate runs its whole chunk (the executed part and the plan's continuation), then the policy's next
      // chunks up to the horizon; the grasp predicate at any step labels it.
      for (int k = 0; k < options.candidates; ++k) {
        e.world->restore(state.world);
        ActionChunk chunk = view.candidates[static_cast<std::size_t>(k)];
        std::int64_t left = options.horizon_steps;
        bool grasped = false;
        while (left > 0 && !e.world->task_succeeded()) {
          const std::int64_t rows = std::min<std::int64_t>(left, chunk.actions.rows());
          grasped = e.execute(chunk, rows, ignored, 0).held_any || grasped;
          left -= rows;
          if (left > 0) chunk = policies[static_cast<std::size_t>(k)].next_chunk(policy::truth_of(*e.world));
        }
        ranked.candidates[static_cast<std::size_t>(k)].grasped = grasped || e.world->task_succeeded();
      }
      if (auto written = out->write(to_json(ranked, run.scorers)); !written) return unexpected{written.error()};
      run.states.push_back(std::move(ranked));
    }
  }
  if (auto closed = out->close(); !closed) return unexpected{closed.error()};
  return run;
}

std::string to_json(const RankingState& state, const std::vector<std::string>& scorers) {
  std::string out = "{\"task\":";
  append_json_string(out, state.id.task);
  out += fmt::format(R"(,"seed":{},"episode":{},"regime":"{}","step":{},"scorers":[)", state.id.seed, state.id.episode,
                     to_string(state.regime), state.step);
  for (std::size_t i = 0; i < scorers.size(); ++i) {
    if (i > 0) out += ",";
    append_json_string(out, scorers[i]);
  }
  out += "],\"candidates\":[";
  for (std::size_t k = 0; k < state.candidates.size(); ++k) {
    const auto& c = state.candidates[k];
    out += fmt::format(R"({}{{"seed":{},"grasped":{},"scores":[)", k == 0 ? "" : ",", c.seed, c.grasped);
    // The shortest text that reads back as the same double: ties after reading are ties in the run.
    for (std::size_t i = 0; i < c.scores.size(); ++i) out += fmt::format("{}{}", i == 0 ? "" : ",", c.scores[i]);
    out += "]}";
  }
  out += "],\"spotter\":";
  append_json_string(out, version_string);
  return out + "}";
}

result<RankingRun> read_ranking(const std::string& path) {
  RankingRun run;
  run.path = path;
  auto read = each_line(path, [&](std::string_view line) -> result<void> {
    const auto wrong = [](const std::string& what) { return fail(errc::invalid_input, what); };
    auto value = json::parse(line);
    if (!value) return wrong(value.error().message);
    if (!value->is_object()) return wrong("a ranking line must be a JSON object");
    detail::Fields f{*value, {}};
    RankingState s;
    s.id.task = f.text("task");
    s.id.seed = f.whole("seed");
    s.id.episode = f.whole("episode");
    const std::string regime = f.text("regime");
    s.step = static_cast<std::int64_t>(f.whole("step"));
    const json::Value* scorers = f.get("scorers");
    const json::Value* candidates = f.get("candidates");
    if (!f.problem.empty()) return wrong(f.problem);
    if (regime == "normal" || regime == "post_failure")
      s.regime = regime == "normal" ? Regime::normal : Regime::post_failure;
    else
      return wrong(fmt::format("\"regime\" must be normal or post_failure, not \"{}\"", regime));
    if (!scorers->is_array() || !candidates->is_array()) return wrong("\"scorers\" and \"candidates\" must be arrays");
    std::vector<std::string> names;
    for (const auto& n : scorers->array()) {
      if (!n.is_string()) return wrong("a scorer's name must be a string");
      names.push_back(n.string());
    }
    if (run.states.empty()) run.scorers = names;
    if (names != run.scorers) return wrong("its scorers differ from the first line's");
    for (const auto& c : candidates->array()) {
      if (!c.is_object()) return wrong("a candidate must be an object");
      detail::Fields t{c, {}};
      RankedCandidate candidate;
      candidate.seed = t.whole("seed");
      candidate.grasped = t.boolean("grasped");
      const json::Value* scores = t.get("scores");
      if (!t.problem.empty()) return wrong("candidate: " + t.problem);
      if (!scores->is_array() || scores->array().size() != names.size())
        return wrong("a candidate's \"scores\" must hold one number per scorer");
      for (const auto& x : scores->array()) {
        if (!x.is_number()) return wrong("a score must be a number");
        candidate.scores.push_back(x.number());
      }
      s.candidates.push_back(std::move(candidate));
    }
    if (s.candidates.size() < 2) return wrong("a state needs 2 candidates or more");
    if (!run.states.empty() && s.candidates.size() != run.states.front().candidates.size())
      return wrong(fmt::format("{} candidates, where the first line has {}", s.candidates.size(),
                               run.states.front().candidates.size()));
    std::set<std::uint64_t> seeds;
    for (const auto& cand : s.candidates)
      if (!seeds.insert(cand.seed).second) return wrong(fmt::format("candidate seed {} appears twice", cand.seed));
    run.states.push_back(std::move(s));
    return ok();
  });
  if (!read) return unexpected{read.error()};
  return run;
}

std::string render_ranking(const RankingRun& run) {
  const std::size_t candidates = run.states.empty() ? 0 : run.states.front().candidates.size();
  std::string out = fmt::format(
      "Pairwise ranking of candidates (the paper's Figure 2b): {} saved states, {} candidates each; accuracy over "
      "(successful, failed) pairs of the same state, ties 1/2, 95% bootstrap over states (1,000 resamples)\n",
      run.states.size(), candidates);
  out += fmt::format("  {:<20} {:<13} {:>22} {:>15} {:>7}\n", "scorer", "regime", "accuracy", "usable/saved", "pairs");
  for (std::size_t i = 0; i < run.scorers.size(); ++i)
    for (Regime regime : {Regime::normal, Regime::post_failure}) {
      const ScorerAccuracy a = pairwise_accuracy(run.states, i, regime, run.scorers[i]);
      const std::string accuracy =
          a.pairs == 0        ? std::string("-")
          : !a.has_interval() ? fmt::format("{:.3f} (1 state)", a.accuracy)
                              : fmt::format("{:.3f} [{:.3f}, {:.3f}]", a.accuracy, a.interval.low, a.interval.high);
      out += fmt::format("  {:<20} {:<13} {:>22} {:>15} {:>7}\n", run.scorers[i],
                         regime == Regime::normal ? "normal" : "post-failure", accuracy,
                         fmt::format("{}/{}", a.usable, a.states), a.pairs);
    }
  return out;
}

}  // namespace spotter::eval
