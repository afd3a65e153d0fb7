#pragma once
// Episode sets: one TASK:SEED:EPISODE per line, `#` comments and blank lines allowed (the reference treated comment
// lines as episodes). Seeds and episodes are whole numbers with seed + episode <= 2^63 - 1 (the reference's range
// for a seed); the environment seed of an episode is 256 · (seed + episode), modulo 2^64. A set is partitioned into
// shards exactly and deterministically: episode k of the set belongs to shard k mod n.
#include <algorithm>
#include <charconv>
#include <cstdint>
#include <functional>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/codec/utf8.hpp"
#include "spotter/core/error.hpp"

namespace spotter::eval {

struct EpisodeId {
  std::string task;
  std::uint64_t seed = 0;
  std::uint64_t episode = 0;

  std::string name() const { return task + ":" + std::to_string(seed) + ":" + std::to_string(episode); }
  friend bool operator==(const EpisodeId&, const EpisodeId&) = default;
};

/// Whether a task id is known to the world the set is for (it names the unknown one in the error).
using TaskCheck = std::function<result<void>(std::string_view task)>;

namespace detail {
inline bool whole_number(std::string_view text, std::uint64_t& out) {
  if (text.empty()) return false;
  const auto [end, error] = std::from_chars(text.data(), text.data() + text.size(), out);
  return error == std::errc{} && end == text.data() + text.size();
}
/// The first line of `text` (without its '\n'); `text` keeps the rest.
inline std::string_view take_line(std::string_view& text) {
  const auto newline = text.find('\n');
  const std::string_view line = text.substr(0, newline);
  text = newline == std::string_view::npos ? std::string_view() : text.substr(newline + 1);
  return line;
}
inline std::string_view trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t' || s.front() == '\r')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t' || s.back() == '\r')) s.remove_suffix(1);
  return s;
}
}  // namespace detail

/// Parses a set; errors name `source` and the line ("sets/x.txt:4: ..."). Duplicates are refused.
inline result<std::vector<EpisodeId>> parse_episode_set(std::string_view text, std::string_view source,
                                                        const TaskCheck& known_task = {}) {
  std::vector<EpisodeId> set;
  int line_number = 0;
  while (!text.empty()) {
    ++line_number;
    std::string_view line = detail::take_line(text);
    if (const auto hash = line.find('#'); hash != std::string_view::npos) line = line.substr(0, hash);
    line = detail::trim(line);
    if (line.empty()) continue;
    const auto where = std::string(source) + ":" + std::to_string(line_number) + ": ";
    const auto first = line.find(':');
    const auto second = first == std::string_view::npos ? first : line.find(':', first + 1);
    if (second == std::string_view::npos || line.find(':', second + 1) != std::string_view::npos)
      return fail(errc::invalid_input,
                  where + "expected TASK:SEED:EPISODE, got \"" + printable_excerpt(line, 120) + "\"");
    EpisodeId id;
    id.task = std::string(line.substr(0, first));
    if (id.task.empty()) return fail(errc::invalid_input, where + "the task is empty");
    if (!detail::whole_number(line.substr(first + 1, second - first - 1), id.seed))
      return fail(errc::invalid_input, where + "the seed must be a whole number, got \"" +
                                           printable_excerpt(line.substr(first + 1, second - first - 1), 40) + "\"");
    if (!detail::whole_number(line.substr(second + 1), id.episode))
      return fail(errc::invalid_input, where + "the episode must be a whole number, got \"" +
                                           printable_excerpt(line.substr(second + 1), 40) + "\"");
    if (id.seed > std::uint64_t(INT64_MAX) - id.episode)
      return fail(errc::invalid_input, where + "seed + episode must be at most 2^63 - 1 (" + id.name() + ")");
    if (known_task)
      if (auto ok = known_task(id.task); !ok) return fail(errc::invalid_input, where + ok.error().message);
    for (const auto& earlier : set)
      if (earlier == id) return fail(errc::invalid_input, where + id.name() + " is listed twice");
    set.push_back(std::move(id));
  }
  if (set.empty()) return fail(errc::invalid_input, std::string(source) + ": the set has no episodes");
  return set;
}

/// Every task × episodes 0..per_task-1 at one seed, tasks in the given order.
inline std::vector<EpisodeId> grid_set(const std::vector<std::string>& tasks, std::uint64_t seed, int per_task) {
  std::vector<EpisodeId> set;
  for (const auto& task : tasks)
    for (int e = 0; e < per_task; ++e) set.push_back({task, seed, static_cast<std::uint64_t>(e)});
  return set;
}

/// Shard `index` of `count`: the episodes at positions k with k mod count == index, in order.
inline std::vector<EpisodeId> shard_of(const std::vector<EpisodeId>& set, int index, int count) {
  std::vector<EpisodeId> out;
  for (std::size_t k = 0; k < set.size(); ++k)
    if (static_cast<int>(k % static_cast<std::size_t>(count)) == index) out.push_back(set[k]);
  return out;
}

/// The episodes of `set` that `selection` names: a task id, or TASK:SEED:EPISODE. A selection that matches nothing
/// says why: an unknown task, a seed that is not the set's, or an episode the set does not hold.
inline result<std::vector<EpisodeId>> select_episodes(const std::vector<EpisodeId>& set, std::string_view selection) {
  std::vector<EpisodeId> out;
  const auto colon = selection.find(':');
  const std::string_view task = selection.substr(0, colon);
  for (const auto& id : set)
    if (id.task == task && (colon == std::string_view::npos || id.name() == selection)) out.push_back(id);
  if (!out.empty()) return out;
  std::vector<std::uint64_t> seeds;
  std::string tasks;
  for (const auto& id : set) {
    if (tasks.find(id.task) == std::string::npos) tasks += (tasks.empty() ? "" : ", ") + id.task;
    if (id.task == task && std::find(seeds.begin(), seeds.end(), id.seed) == seeds.end()) seeds.push_back(id.seed);
  }
  const std::string quoted_selection = "\"" + std::string(selection) + "\"";
  if (seeds.empty())
    return fail(errc::invalid_input, "--only " + quoted_selection + ": the set has no episode of task \"" +
                                         std::string(task) + "\" (its tasks: " + tasks + ")");
  std::string listed;
  for (auto seed : seeds) listed += (listed.empty() ? "" : ", ") + std::to_string(seed);
  const auto second = selection.find(':', colon + 1);
  std::uint64_t seed = 0;
  if (second == std::string_view::npos || !detail::whole_number(selection.substr(colon + 1, second - colon - 1), seed))
    return fail(errc::invalid_input, "--only " + quoted_selection + ": expected TASK or TASK:SEED:EPISODE");
  if (std::find(seeds.begin(), seeds.end(), seed) == seeds.end())
    return fail(errc::invalid_input, "--only " + quoted_selection + ": seed " + std::to_string(seed) +
                                         " is not the set's for this task (its seeds: " + listed + ")");
  return fail(errc::invalid_input,
              "--only " + quoted_selection + ": the set (or this shard of it) does not hold this episode");
}

}  // namespace spotter::eval
