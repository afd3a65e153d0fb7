// The paper's tables from result lines.
#include "spotter/eval/summary.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <filesystem>
#include <map>
#include <set>
#include <tuple>

#include "spotter/eval/stats.hpp"

namespace spotter::eval {

result<std::vector<LocatedLine>> merge_located(const std::vector<std::string>& paths,
                                               std::vector<std::string>* skipped) {
  std::vector<LocatedLine> all;
  std::map<std::string, std::pair<std::string, std::size_t>> seen;  // "TASK:SEED:EPISODE arm" -> where, index
  std::string config, config_from;
  for (const auto& path : paths) {
    auto file = read_results(path, skipped != nullptr);
    if (!file) return unexpected{file.error()};
    if (skipped != nullptr) skipped->insert(skipped->end(), file->skipped.begin(), file->skipped.end());
    const std::string directory = std::filesystem::path(path).parent_path().string();
    int number = 0;
    for (auto& line : file->lines) {
      ++number;
      const std::string where = fmt::format("{}:{}", path, number);
      if (config.empty()) {
        config = line.config;
        config_from = where;
      } else if (line.config != config) {
        return fail(errc::invalid_input, fmt::format("{}: results of config {}, but {} is of config {}: they do not "
                                                     "merge",
                                                     where, line.config, config_from, config));
      }
      const std::string key = line.id().name() + " " + std::string(to_string(line.arm));
      if (auto [it, fresh] = seen.emplace(key, std::pair(where, all.size())); !fresh) {
        LocatedLine& earlier = all[it->second.second];
        // An infrastructure failure is superseded by the line of its rerun; any other line is there once.
        if (!earlier.line.infra_failure)
          return fail(errc::invalid_input, fmt::format("{}: {} is also at {}", where, key, it->second.first));
        earlier = {std::move(line), directory};
        it->second.first = where;
        continue;
      }
      all.push_back({std::move(line), directory});
    }
  }
  return all;
}

result<std::vector<ResultLine>> merge_results(const std::vector<std::string>& paths) {
  auto located = merge_located(paths);
  if (!located) return unexpected{located.error()};
  std::vector<ResultLine> lines;
  lines.reserve(located->size());
  for (auto& l : *located) lines.push_back(std::move(l.line));
  return lines;
}

Summary summarize_results(std::vector<ResultLine> lines, const FamilyOf& family,
                          const std::vector<std::string>& family_order, std::uint64_t seed) {
  // One canonical order, so that the bootstrap resamples the same episodes whatever order the lines came in.
  std::sort(lines.begin(), lines.end(), [](const ResultLine& a, const ResultLine& b) {
    return std::tie(a.task, a.seed, a.episode, a.arm) < std::tie(b.task, b.seed, b.episode, b.arm);
  });
  Summary s;
  // Infrastructure failures say nothing of the policy or the supervisor: counted, never in a rate.
  s.infra_failures = static_cast<int>(std::erase_if(lines, [](const ResultLine& l) { return l.infra_failure; }));
  std::vector<Arm> arms;
  std::set<std::string> others;
  for (const auto& l : lines) {
    if (std::find(arms.begin(), arms.end(), l.arm) == arms.end()) arms.push_back(l.arm);
    others.insert(family(l.task));
  }
  for (const auto& f : family_order)
    if (others.erase(f) != 0) s.families.push_back(f);
  s.families.insert(s.families.end(), others.begin(), others.end());
  std::sort(arms.begin(), arms.end());
  if (std::find(arms.begin(), arms.end(), Arm::alone) != arms.end()) s.reference = Arm::alone;
  // Outcomes of the reference arm by episode, for the paired figures.
  std::map<std::string, const ResultLine*> reference;
  if (s.reference)
    for (const auto& l : lines)
      if (l.arm == *s.reference) reference[l.id().name()] = &l;

  for (Arm arm : arms) {
    ArmFigures a;
    a.arm = arm;
    std::map<std::string, std::pair<int, int>> by_family;  // successes, episodes
    int successes = 0, successful = 0;
    double wall_successful = 0, wall_failed = 0;
    std::vector<double> paired;  // success here minus success alone, per episode both ran
    for (const auto& l : lines) {
      if (l.arm != arm) continue;
      ++a.episodes;
      auto& f = by_family[family(l.task)];
      f.second += 1;
      if (l.success) {
        f.first += 1;
        ++successes;
        ++successful;
        wall_successful += l.wall_s;
      } else {
        wall_failed += l.wall_s;
      }
      a.wall_s_all += l.wall_s;
      a.sync_equivalent_s_all += l.sync_equivalent_s;
      a.judge_calls += l.judge_calls;
      a.repairs += l.interventions;
      a.tokens += static_cast<double>(l.tokens.total());
      a.inferences += l.inferences;
      a.inference_ms += 1e3 * l.inference_s;
      a.inference_server_ms += 1e3 * l.inference_server_s;
      if (s.reference && arm != *s.reference)
        if (auto it = reference.find(l.id().name()); it != reference.end()) {
          const int d = static_cast<int>(l.success) - static_cast<int>(it->second->success);
          paired.push_back(d);
          if (d > 0 && l.interventions > 0) ++a.rescued;
          if (d < 0 && l.interventions > 0) ++a.lost;
        }
    }
    const double n = std::max(1, a.episodes);
    for (const auto& name : s.families) {
      const auto it = by_family.find(name);
      a.success_by_family.emplace_back(
          name, it == by_family.end() || it->second.second == 0 ? 0.0 : 100.0 * it->second.first / it->second.second);
    }
    a.success = 100.0 * successes / n;
    a.wall_s_successful = successful ? wall_successful / successful : 0;
    a.wall_s_failed = a.episodes - successful ? wall_failed / (a.episodes - successful) : 0;
    a.wall_s_all /= n;
    a.sync_equivalent_s_all /= n;
    a.judge_calls /= n;
    a.repairs /= n;
    a.tokens /= n;
    if (a.inferences > 0) {
      a.inference_ms /= a.inferences;
      a.inference_server_ms /= a.inferences;
    }
    if (!paired.empty()) {  // the tables' bootstrap (stats.hpp), in points
      const Bootstrap b = bootstrap_mean(paired, seed);
      a.difference = 100.0 * b.mean;
      a.difference_low = 100.0 * b.interval.low;
      a.difference_high = 100.0 * b.interval.high;
    }
    s.arms.push_back(std::move(a));
  }
  return s;
}

std::string render(const Summary& s) {
  auto label = [](Arm arm) { return std::string(to_string(arm)) + (privileged(arm) ? " (privileged)" : ""); };
  std::string out = fmt::format("{:<28}", "Success (%)");
  for (const auto& f : s.families) out += fmt::format(" {:>16}", f);
  out += fmt::format(" {:>16}\n", "all");
  const ArmFigures* reference = nullptr;
  for (const auto& a : s.arms)
    if (s.reference && a.arm == *s.reference) reference = &a;
  for (const auto& a : s.arms) {
    out += fmt::format("{:<28}", label(a.arm));
    const bool delta = reference != nullptr && &a != reference && supervised(a.arm);
    for (std::size_t k = 0; k < a.success_by_family.size(); ++k) {
      const double v = a.success_by_family[k].second;
      if (delta)
        out += fmt::format(" {:7.1f} ({:+6.1f})", v, v - reference->success_by_family[k].second);
      else
        out += fmt::format(" {:16.1f}", v);
    }
    out += delta ? fmt::format(" {:7.1f} ({:+6.1f})\n", a.success, a.success - reference->success)
                 : fmt::format(" {:16.1f}\n", a.success);
  }
  if (reference != nullptr) {
    out += fmt::format("\nPaired against {} on the same episodes (95% bootstrap interval, 1,000 resamples):\n",
                       to_string(reference->arm));
    for (const auto& a : s.arms)
      if (a.difference && &a != reference)
        out += fmt::format("  {:<26} {:+6.1f} points [{:+.1f}, {:+.1f}]{}\n", label(a.arm), *a.difference,
                           *a.difference_low, *a.difference_high,
                           supervised(a.arm)
                               ? fmt::format("; rescued by a repair {}, lost after one {}", a.rescued, a.lost)
                               : std::string());
  }
  out += fmt::format("\n{:<28} {:>8} {:>11} {:>8}   {:>16} {:>12} {:>8} {:>10}\n", "Per episode", "time (s)",
                     "successful", "failed", "sync estimate (s)", "judge calls", "repairs", "tokens");
  for (const auto& a : s.arms)
    out += fmt::format("{:<28} {:8.1f} {:11.1f} {:8.1f}   {:16.1f} {:12.2f} {:8.2f} {:10.0f}\n", label(a.arm),
                       a.wall_s_all, a.wall_s_successful, a.wall_s_failed, a.sync_equivalent_s_all, a.judge_calls,
                       a.repairs, a.tokens);
  out +=
      "(time: robot time on the episode's clock; the sync estimate assumes every check blocked execution — the\n"
      "measured synchronous schedule is the arm \"sync\")\n";
  bool served = false;  // a policy server that reports its own time
  for (const auto& a : s.arms) served = served || a.inference_server_ms > 0;
  if (served) {
    out += fmt::format("\n{:<28} {:>11} {:>16} {:>12} {:>16}\n", "Policy server", "inferences", "round trip (ms)",
                       "server (ms)", "client+net (ms)");
    for (const auto& a : s.arms)
      out += fmt::format("{:<28} {:11} {:16.1f} {:12.1f} {:16.1f}\n", label(a.arm), a.inferences, a.inference_ms,
                         a.inference_server_ms, a.inference_ms - a.inference_server_ms);
  }
  if (s.infra_failures > 0)
    out += fmt::format(
        "\n{} episode(s) were cut short by a server (infrastructure failures) and are left out of "
        "every figure;\nthe same `spotter run` command runs them again.\n",
        s.infra_failures);
  return out;
}

}  // namespace spotter::eval
