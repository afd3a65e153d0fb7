#pragma once
// eval_info.json in LeRobot's layout (lerobot_eval.py's eval_policy_all: "per_task", "per_group", "overall", and
// its single-task "per_episode"), so that scripts written for LeRobot's evaluations read a spotter run. LeRobot
// evaluates one policy; a spotter run has arms: the top level is the primary arm (spotter if it ran, else the first
// supervised arm, else the first arm) and "spotter" holds every arm in the same layout, with spotter's own fields.
// Rewards are the tasks' sparse success reward (1 on the step the task succeeds, where the episode ends), so
// sum_reward = max_reward = success; eval_s is robot time on the episodes' clocks, summed; video_paths are the
// episodes' videos (spotter run --video), relative to the results directory.
#include <string>
#include <vector>

#include "spotter/eval/results.hpp"
#include "spotter/eval/summary.hpp"

namespace spotter::eval {

/// The file's text (JSON, indented), from a run's result lines (infrastructure failures left out).
std::string lerobot_eval_info(std::vector<ResultLine> lines, const FamilyOf& family);

}  // namespace spotter::eval
