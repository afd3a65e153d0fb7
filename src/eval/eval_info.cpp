// eval_info.json in LeRobot's layout.
#include "spotter/eval/eval_info.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <map>
#include <set>
#include <tuple>

#include "spotter/codec/json_escape.hpp"

namespace spotter::eval {

namespace {

std::string quoted(std::string_view s) {
  std::string out;
  append_json_string(out, s);
  return out;
}

/// The lines' videos as a JSON array of paths (relative to the results directory).
std::string videos(const std::vector<const ResultLine*>& lines) {
  std::string out = "[";
  for (const ResultLine* l : lines)
    if (!l->video.empty()) out += (out.size() > 1 ? ", " : "") + quoted(l->video);
  return out + "]";
}

/// Aggregates as LeRobot writes them (avg_sum_reward, avg_max_reward, pc_success, n_episodes, video_paths).
std::string aggregate(const std::vector<const ResultLine*>& lines, std::string_view indent, bool overall) {
  double successes = 0, seconds = 0;
  for (const ResultLine* l : lines) {
    successes += l->success ? 1 : 0;
    seconds += l->wall_s;
  }
  const double n = static_cast<double>(lines.size());
  const double rate = n > 0 ? successes / n : 0;
  std::string out = fmt::format(
      "{{\n{0}  \"avg_sum_reward\": {1:.6f},\n{0}  \"avg_max_reward\": {1:.6f},\n{0}  \"pc_success\": {2:.6f},\n"
      "{0}  \"n_episodes\": {3},\n",
      indent, rate, 100 * rate, lines.size());
  if (overall)
    out += fmt::format("{0}  \"eval_s\": {1:.6f},\n{0}  \"eval_ep_s\": {2:.6f},\n", indent, seconds,
                       n > 0 ? seconds / n : 0);
  return out + fmt::format("{0}  \"video_paths\": {1}\n{0}}}", indent, videos(lines));
}

/// One arm's members in LeRobot's layout (no braces), at `indent`.
std::string arm_members(const std::vector<const ResultLine*>& lines, const FamilyOf& family, std::string_view indent) {
  // Tasks are numbered within their group (family) alphabetically, as LeRobot numbers a suite's tasks.
  std::map<std::string, std::set<std::string>> groups;
  for (const ResultLine* l : lines) groups[family(l->task)].insert(l->task);
  std::string out = fmt::format("{}  \"per_task\": [", indent);
  bool first = true;
  for (const auto& [group, tasks] : groups) {
    int task_id = 0;
    for (const auto& task : tasks) {
      std::string successes;
      std::vector<const ResultLine*> of_task;
      for (const ResultLine* l : lines)
        if (l->task == task) {
          successes += std::string(successes.empty() ? "" : ", ") + (l->success ? "true" : "false");
          of_task.push_back(l);
        }
      out += fmt::format(
          "{0}\n{1}    {{\"task_group\": {2}, \"task_id\": {3}, \"metrics\": {{\"sum_rewards\": [{4}], "
          "\"max_rewards\": "
          "[{4}], \"successes\": [{5}], \"video_paths\": {7}}}, \"spotter\": {{\"task\": {6}}}}}",
          first ? "" : ",", indent, quoted(group), task_id++,
          [&] {
            std::string r;
            for (const ResultLine* l : lines)
              if (l->task == task) r += std::string(r.empty() ? "" : ", ") + (l->success ? "1.0" : "0.0");
            return r;
          }(),
          successes, quoted(task), videos(of_task));
      first = false;
    }
  }
  out += fmt::format("\n{}  ],\n{}  \"per_group\": {{", indent, indent);
  first = true;
  const std::string deeper = std::string(indent) + "    ";
  for (const auto& [group, tasks] : groups) {
    std::vector<const ResultLine*> in;
    for (const ResultLine* l : lines)
      if (tasks.count(l->task) != 0) in.push_back(l);
    out += fmt::format("{}\n{}    {}: {}", first ? "" : ",", indent, quoted(group), aggregate(in, deeper, false));
    first = false;
  }
  out += fmt::format("\n{0}  }},\n{0}  \"overall\": {1},\n{0}  \"per_episode\": [", indent,
                     aggregate(lines, std::string(indent) + "  ", true));
  for (std::size_t i = 0; i < lines.size(); ++i) {
    const ResultLine& l = *lines[i];
    const std::uint64_t env_seed = 256 * (l.seed + l.episode);  // modulo 2^64, as the runs seed the environment
    out += fmt::format(
        "{0}\n{1}    {{\"episode_ix\": {2}, \"sum_reward\": {3}, \"max_reward\": {3}, \"success\": {4}, \"seed\": {5}, "
        "\"video_paths\": {13}, \"spotter\": {{\"episode\": {6}, \"steps\": {7}, \"time_s\": {8:.3f}, \"end\": {9}, "
        "\"judge_calls\": {10}, \"repairs\": {11}, \"tokens\": {12}}}}}",
        i == 0 ? "" : ",", indent, i, l.success ? "1.0" : "0.0", l.success ? "true" : "false", env_seed,
        quoted(l.id().name()), l.steps, l.wall_s, quoted(l.end), l.judge_calls, l.interventions, l.tokens.total(),
        videos({lines[i]}));
  }
  return out + fmt::format("\n{}  ]", indent);
}

std::string arm_info(const std::vector<const ResultLine*>& lines, const FamilyOf& family, std::string_view indent) {
  return "{\n" + arm_members(lines, family, indent) + "\n" + std::string(indent) + "}";
}

}  // namespace

std::string lerobot_eval_info(std::vector<ResultLine> lines, const FamilyOf& family) {
  std::erase_if(lines, [](const ResultLine& l) { return l.infra_failure; });
  std::sort(lines.begin(), lines.end(), [](const ResultLine& a, const ResultLine& b) {
    return std::tie(a.arm, a.task, a.seed, a.episode) < std::tie(b.arm, b.task, b.seed, b.episode);
  });
  std::map<Arm, std::vector<const ResultLine*>> by_arm;
  for (const auto& l : lines) by_arm[l.arm].push_back(&l);
  std::optional<Arm> primary;
  if (by_arm.count(Arm::spotter) != 0) primary = Arm::spotter;
  for (const auto& [arm, unused] : by_arm)
    if (!primary && supervised(arm)) primary = arm;
  if (!primary && !by_arm.empty()) primary = by_arm.begin()->first;
  const std::vector<const ResultLine*> none;
  std::string body = "{\n" + arm_members(primary ? by_arm[*primary] : none, family, "");
  body += fmt::format(",\n  \"spotter\": {{\n    \"primary_arm\": {},\n    \"arms\": {{",
                      primary ? quoted(to_string(*primary)) : std::string("null"));
  bool first = true;
  for (const auto& [arm, in] : by_arm) {
    body += fmt::format("{}\n      {}: {}", first ? "" : ",", quoted(to_string(arm)), arm_info(in, family, "      "));
    first = false;
  }
  return body + "\n    }\n  }\n}\n";
}

}  // namespace spotter::eval
