// Episode sets, shards, result lines and the results directory: parsing with line numbers, an exact partition,
// durable appends that survive a torn tail, and a directory that refuses results of another run.
#include <fcntl.h>
#include <unistd.h>

#include <fmt/format.h>
#include <catch2/catch.hpp>
#include <filesystem>
#include <fstream>
#include <random>
#include <set>

#include "spotter/eval/episode_set.hpp"
#include "spotter/eval/results.hpp"
#include "spotter/eval/summary.hpp"
#include "temp_dir.hpp"

using namespace spotter;
using namespace spotter::eval;

namespace {
std::string results_dir(const std::string& name) { return spotter::test::fresh_temp_dir("eval", name); }

ResultLine line(const std::string& task, std::uint64_t episode, Arm arm, bool success) {
  ResultLine l;
  l.task = task;
  l.seed = 500;
  l.episode = episode;
  l.arm = arm;
  l.success = success;
  l.end = "terminated";
  l.config = "c0ffee";
  l.spotter = "0.0.0";
  return l;
}

void write_text(const std::string& path, const std::string& text) { std::ofstream(path, std::ios::binary) << text; }
}  // namespace

TEST_CASE("an episode set reads TASK:SEED:EPISODE lines, comments and blank lines", "[eval][set]") {
  auto set =
      parse_episode_set("# a comment\n\nPickLime:500:0\n  PickLime:500:1   # trailing\r\nOpenDrawer:7:3\n", "s.txt");
  REQUIRE(set);
  REQUIRE(set->size() == 3);
  CHECK((*set)[1] == EpisodeId{"PickLime", 500, 1});
  CHECK((*set)[2].name() == "OpenDrawer:7:3");
}

TEST_CASE("a bad episode set names the file and the line", "[eval][set]") {
  struct Case {
    const char* text;
    const char* message;
  };
  const Case cases[] = {
      {"PickLime:500:0\nPickLime:500\n", "sets/x.txt:2: expected TASK:SEED:EPISODE, got \"PickLime:500\""},
      {"PickLime:500:0:1\n", "sets/x.txt:1: expected TASK:SEED:EPISODE"},
      {":500:0\n", "sets/x.txt:1: the task is empty"},
      {"#\nPickLime:5x:0\n", "sets/x.txt:2: the seed must be a whole number, got \"5x\""},
      {"PickLime:-1:0\n", "sets/x.txt:1: the seed must be a whole number, got \"-1\""},
      {"PickLime:500:\n", "sets/x.txt:1: the episode must be a whole number, got \"\""},
      {"PickLime:500:0\n\nPickLime:500:0\n", "sets/x.txt:3: PickLime:500:0 is listed twice"},
      {"# only comments\n\n", "sets/x.txt: the set has no episodes"},
      {"Nope:1:1\n", "sets/x.txt:1: unknown task Nope"},
      {"PickLime:9223372036854775807:1\n", "sets/x.txt:1: seed + episode must be at most 2^63 - 1"},
      {"PickLime:18446744073709551616:0\n", "the seed must be a whole number, got \"18446744073709551616\""},
      // Terminal escapes and bytes that are not UTF-8 are quoted escaped, never printed raw.
      {"PickLime:\x1b[2J5:0\n", "the seed must be a whole number, got \"\\u001b[2J5\""},
      {"Pick\xff\x1b]0;x\n", "expected TASK:SEED:EPISODE, got \"Pick\\xff\\u001b]0;x\""},
  };
  const TaskCheck known = [](std::string_view task) -> result<void> {
    if (task == "Nope") return fail(errc::invalid_input, "unknown task Nope");
    return ok();
  };
  for (const auto& c : cases) {
    INFO(c.text);
    auto set = parse_episode_set(c.text, "sets/x.txt", known);
    REQUIRE_FALSE(set);
    CHECK_THAT(set.error().message, Catch::Contains(c.message));
  }
}

TEST_CASE("shards partition a set exactly, in order, and deterministically", "[eval][set]") {
  std::mt19937 rng(7);
  for (int trial = 0; trial < 50; ++trial) {
    const int size = std::uniform_int_distribution<int>(1, 60)(rng);
    const int count = std::uniform_int_distribution<int>(1, 9)(rng);
    const auto set = grid_set({"A", "B", "C"}, 500, size);
    std::multiset<std::string> seen;
    std::size_t smallest = set.size(), largest = 0;
    for (int i = 0; i < count; ++i) {
      const auto shard = shard_of(set, i, count);
      CHECK(shard == shard_of(set, i, count));
      smallest = std::min(smallest, shard.size());
      largest = std::max(largest, shard.size());
      for (std::size_t k = 1; k < shard.size(); ++k)  // the set's order is kept
        CHECK(std::find(set.begin(), set.end(), shard[k - 1]) < std::find(set.begin(), set.end(), shard[k]));
      for (const auto& id : shard) seen.insert(id.name());
    }
    CHECK(seen.size() == set.size());  // every episode once: none lost, none twice
    for (const auto& id : set) CHECK(seen.count(id.name()) == 1);
    CHECK(largest - smallest <= 1);
  }
}

TEST_CASE("a selection that matches nothing says why", "[eval][set]") {
  const auto set = grid_set({"PickLime", "OpenDrawer"}, 500, 4);
  CHECK(select_episodes(set, "PickLime")->size() == 4);
  CHECK(select_episodes(set, "PickLime:500:2")->size() == 1);
  auto unknown = select_episodes(set, "PickLemon");
  REQUIRE_FALSE(unknown);
  CHECK_THAT(unknown.error().message,
             Catch::Contains("no episode of task \"PickLemon\" (its tasks: PickLime, OpenDrawer)"));
  auto seed = select_episodes(set, "PickLime:501:0");
  REQUIRE_FALSE(seed);
  CHECK_THAT(seed.error().message, Catch::Contains("seed 501 is not the set's for this task (its seeds: 500)"));
  auto episode = select_episodes(set, "PickLime:500:9");
  REQUIRE_FALSE(episode);
  CHECK_THAT(episode.error().message, Catch::Contains("does not hold this episode"));
  CHECK_FALSE(select_episodes(set, "PickLime:x"));
}

TEST_CASE("a result line reads back field for field, with the reference's names beside ours", "[eval][results]") {
  ResultLine l = line("PickLime", 3, Arm::spotter, true);
  l.end_detail = "a \"quoted\" detail\n";
  l.steps = 412;
  l.wall_s = 12.25;
  l.interventions = 2;
  l.judge_calls = 5;
  l.tokens.input_tokens = 1000;
  l.tokens.output_tokens = 20;
  l.tokens.cached_tokens = 900;
  l.stale_steps = 48;
  l.stale_ivs = 1;
  CHECK_THAT(to_json(l), !Catch::Contains("seams"));  // (absent where there are none, and the schedules' fields)
  CHECK_THAT(to_json(l), !Catch::Contains("speculative"));
  l.seams = {3, 0.25, 0.5, 0.125, 0.0625, 0.03125};
  l.seam_wait_s = 1.5;
  l.chunks_discarded = 1;
  l.speculative_calls = 2;
  l.speculative_used = 1;
  const std::string text = to_json(l);
  CHECK_THAT(text, Catch::Contains(R"("treatment_success":true,"treat_s":12.250)"));
  CHECK_THAT(to_json(line("PickLime", 3, Arm::alone, false)), Catch::Contains(R"("control_success":false)"));
  auto back = parse_result_line(text);
  REQUIRE(back);
  CHECK(to_json(*back) == text);
  CHECK(back->end_detail == l.end_detail);
  CHECK(back->tokens.cached_tokens == 900);
  CHECK(back->seams.seams == 3);
  CHECK(back->seams.jump_max == 0.5);
  CHECK(back->seams.inside_jerk_median == 0.03125);
  CHECK(back->chunks_discarded == 1);
  CHECK(back->speculative_used == 1);
  // Seeds and episodes are integers end to end: 2^53 + 1 is not read back as 2^53, and a fraction is refused.
  ResultLine big = line("PickLime", 18446744073709551615ull, Arm::alone, false);
  big.seed = 9007199254740993ull;
  auto big_back = parse_result_line(to_json(big));
  REQUIRE(big_back);
  CHECK(big_back->seed == 9007199254740993ull);
  CHECK(big_back->episode == 18446744073709551615ull);
  std::string fraction = to_json(big);
  fraction.replace(fraction.find("9007199254740993"), 16, "9007199254740993.0");
  auto refused = parse_result_line(fraction);
  REQUIRE_FALSE(refused);
  CHECK_THAT(refused.error().message, Catch::Contains("\"seed\" must be a whole number"));
}

TEST_CASE("a malformed results file names the line, a torn tail is cut off and rewritten", "[eval][results]") {
  const std::string dir = results_dir("torn");
  std::filesystem::create_directories(dir);
  const std::string path = dir + "/results.jsonl";
  const std::string first = to_json(line("PickLime", 0, Arm::alone, true)) + "\n";
  const std::string second = to_json(line("PickLime", 1, Arm::alone, false));
  write_text(path, first + second.substr(0, second.size() / 2));  // a write cut by a kill
  auto file = read_results(path);
  REQUIRE(file);
  CHECK(file->lines.size() == 1);
  CHECK(file->torn_tail);
  CHECK(file->complete_bytes == first.size());
  {
    auto writer = ResultsWriter::open(path, file->complete_bytes);
    REQUIRE(writer);
    REQUIRE(writer->append(line("PickLime", 1, Arm::alone, false)));
  }
  auto repaired = read_results(path);
  REQUIRE(repaired);
  CHECK(repaired->lines.size() == 2);
  CHECK_FALSE(repaired->torn_tail);

  write_text(path, first + "{\"task\":\"PickLime\"}\n" + first);
  auto bad = read_results(path);
  REQUIRE_FALSE(bad);
  CHECK_THAT(bad.error().message, Catch::Contains(path + ":2: missing \"seed\""));
  write_text(path, first + "not json\n");
  CHECK_FALSE(read_results(path));
  std::filesystem::remove_all(dir);
}

TEST_CASE("a results path that cannot be written is an error, and two writers of one file are refused",
          "[eval][results]") {
  const std::string dir = results_dir("writer");
  std::filesystem::create_directories(dir + "/results.jsonl");  // a directory where the file should be
  auto into_directory = ResultsWriter::open(dir + "/results.jsonl", 0);
  REQUIRE_FALSE(into_directory);
  CHECK_THAT(into_directory.error().message, Catch::Contains("cannot write " + dir + "/results.jsonl: Is a directory"));
  CHECK_FALSE(ResultsWriter::open("/proc/x/results.jsonl", 0));

  const std::string path = dir + "/other.jsonl";
  auto first = ResultsWriter::open(path, 0);
  REQUIRE(first);
  auto second = ResultsWriter::open(path, 0);
  REQUIRE_FALSE(second);
  CHECK_THAT(second.error().message, Catch::Contains("is being written by another spotter run"));

  // A full disk: /dev/full takes the open and fails the write; the append says so instead of losing the line.
  auto full = ResultsWriter::open("/dev/full", 0);
  if (full) {
    auto appended = full->append(line("PickLime", 0, Arm::alone, true));
    REQUIRE_FALSE(appended);
    CHECK_THAT(appended.error().message, Catch::Contains("No space left on device"));
  }
  std::filesystem::remove_all(dir);
}

TEST_CASE("a results directory refuses another config, set, shard or version, and takes more arms", "[eval][results]") {
  const std::string dir = results_dir("claim");
  Manifest m{"0.2.0", "aaaa", "builtin:tabletop-quick", "s1", 12, 0, 1, {Arm::alone}, {500}, {}};
  REQUIRE(claim_directory(dir, m));
  REQUIRE(claim_directory(dir, m));  // the same run resumes
  auto changed = [&](auto edit) {
    Manifest other = m;
    edit(other);
    auto claimed = claim_directory(dir, other);
    REQUIRE_FALSE(claimed);
    return claimed.error().message;
  };
  CHECK_THAT(changed([](Manifest& o) { o.config_hash = "bbbb"; }),
             Catch::Contains(dir + " holds results of another config (hash aaaa here, bbbb now)"));
  CHECK_THAT(changed([](Manifest& o) { o.set_hash = "s2"; }), Catch::Contains("another episode set"));
  CHECK_THAT(changed([](Manifest& o) { o.set = "sets/mine.txt"; }),
             Catch::Contains("another episode set (builtin:tabletop-quick here, sets/mine.txt now)"));
  CHECK_THAT(changed([](Manifest& o) { o.shard_count = 2; }), Catch::Contains("shard 0/1"));
  CHECK_THAT(changed([](Manifest& o) { o.spotter = "9.9.9"; }),
             Catch::Contains("spotter 0.2.0 (this is spotter 9.9.9)"));
  Manifest more = m;
  more.arms = {Arm::sync};
  REQUIRE(claim_directory(dir, more));
  std::ifstream in(dir + "/manifest.json");
  const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  auto back = parse_manifest(text, "manifest.json");
  REQUIRE(back);
  CHECK(back->arms == std::vector<Arm>{Arm::alone, Arm::sync});
  CHECK(back->seeds == std::vector<std::uint64_t>{500});

  auto not_a_directory = claim_directory(dir + "/manifest.json", m);
  REQUIRE_FALSE(not_a_directory);
  CHECK_FALSE(claim_directory("/proc/x", m));
  std::filesystem::remove_all(dir);
}

TEST_CASE("merging refuses duplicate lines and lines of another config", "[eval][summary]") {
  const std::string dir = results_dir("merge");
  std::filesystem::create_directories(dir);
  const std::string a = to_json(line("PickLime", 0, Arm::alone, true)) + "\n";
  const std::string b = to_json(line("PickLime", 1, Arm::alone, true)) + "\n";
  write_text(dir + "/a.jsonl", a);
  write_text(dir + "/b.jsonl", b + a);
  auto duplicate = merge_results({dir + "/a.jsonl", dir + "/b.jsonl"});
  REQUIRE_FALSE(duplicate);
  CHECK_THAT(duplicate.error().message,
             Catch::Contains(dir + "/b.jsonl:2: PickLime:500:0 alone is also at " + dir + "/a.jsonl:1"));
  ResultLine other = line("PickLime", 1, Arm::alone, true);
  other.config = "0ther";
  write_text(dir + "/b.jsonl", to_json(other) + "\n");
  auto mixed = merge_results({dir + "/a.jsonl", dir + "/b.jsonl"});
  REQUIRE_FALSE(mixed);
  CHECK_THAT(mixed.error().message, Catch::Contains("results of config 0ther"));
  write_text(dir + "/b.jsonl", b);
  auto merged = merge_results({dir + "/a.jsonl", dir + "/b.jsonl"});
  REQUIRE(merged);
  CHECK(merged->size() == 2);
  // An infrastructure failure is superseded by its rerun's line, and the other way round is a duplicate.
  ResultLine cut = line("PickLime", 2, Arm::alone, false);
  cut.infra_failure = true;
  CHECK_THAT(to_json(cut), Catch::EndsWith(R"(,"infra_failure":true})"));
  CHECK_THAT(to_json(line("PickLime", 2, Arm::alone, false)), !Catch::Contains("infra_failure"));
  write_text(dir + "/c.jsonl", to_json(cut) + "\n" + to_json(line("PickLime", 2, Arm::alone, true)) + "\n");
  auto rerun = merge_results({dir + "/c.jsonl"});
  REQUIRE(rerun);
  REQUIRE(rerun->size() == 1);
  CHECK((*rerun)[0].success);
  CHECK_FALSE((*rerun)[0].infra_failure);
  write_text(dir + "/c.jsonl", to_json(line("PickLime", 2, Arm::alone, true)) + "\n" + to_json(cut) + "\n");
  CHECK_FALSE(merge_results({dir + "/c.jsonl"}));
  std::filesystem::remove_all(dir);
}

TEST_CASE("every summary figure is what the lines say", "[eval][summary]") {
  // 40 episodes of two families; the figures recomputed here by hand from the lines.
  std::vector<ResultLine> lines;
  std::mt19937 rng(3);
  std::bernoulli_distribution coin(0.5);
  for (std::uint64_t e = 0; e < 40; ++e) {
    const std::string task = e % 4 == 0 ? "OpenDrawer" : "PickLime";
    ResultLine alone = line(task, e, Arm::alone, coin(rng));
    alone.wall_s = 10.0 + static_cast<double>(e);
    ResultLine spotter = line(task, e, Arm::spotter, coin(rng));
    spotter.interventions = static_cast<int>(e % 3);
    spotter.judge_calls = static_cast<int>(e % 5);
    spotter.wall_s = 20.0 + static_cast<double>(e);
    spotter.sync_equivalent_s = 30.0 + static_cast<double>(e);
    spotter.tokens.input_tokens = static_cast<std::int64_t>(100 * e);
    spotter.tokens.output_tokens = 7;
    lines.push_back(alone);
    lines.push_back(spotter);
  }
  const FamilyOf family = [](const std::string& task) { return task == "OpenDrawer" ? "mechanism" : "pick-and-place"; };
  const Summary s = summarize_results(lines, family, {"pick-and-place", "mechanism"});
  REQUIRE(s.arms.size() == 2);
  REQUIRE(s.reference == Arm::alone);
  const ArmFigures& a = s.arms[1];
  REQUIRE(a.arm == Arm::spotter);

  int successes = 0, mechanism = 0, mechanism_successes = 0, rescued = 0, lost = 0, difference = 0;
  double wall = 0, wall_ok = 0, sync = 0, calls = 0, repairs = 0, tokens = 0;
  for (std::size_t k = 0; k < lines.size(); k += 2) {
    const auto& alone = lines[k];
    const auto& sp = lines[k + 1];
    successes += sp.success;
    if (sp.task == "OpenDrawer") {
      ++mechanism;
      mechanism_successes += sp.success;
    }
    difference += static_cast<int>(sp.success) - static_cast<int>(alone.success);
    rescued += sp.success && !alone.success && sp.interventions > 0;
    lost += !sp.success && alone.success && sp.interventions > 0;
    wall += sp.wall_s;
    wall_ok += sp.success ? sp.wall_s : 0;
    sync += sp.sync_equivalent_s;
    calls += sp.judge_calls;
    repairs += sp.interventions;
    tokens += static_cast<double>(sp.tokens.input_tokens + sp.tokens.output_tokens);
  }
  CHECK(a.episodes == 40);
  CHECK(a.success == Approx(100.0 * successes / 40));
  CHECK(a.success_by_family[1].first == "mechanism");
  CHECK(a.success_by_family[1].second == Approx(100.0 * mechanism_successes / mechanism));
  CHECK(*a.difference == Approx(100.0 * difference / 40));
  CHECK(*a.difference_low <= *a.difference);
  CHECK(*a.difference_high >= *a.difference);
  CHECK(a.rescued == rescued);
  CHECK(a.lost == lost);
  CHECK(a.wall_s_all == Approx(wall / 40));
  CHECK(a.wall_s_successful == Approx(wall_ok / successes));
  CHECK(a.sync_equivalent_s_all == Approx(sync / 40));
  CHECK(a.judge_calls == Approx(calls / 40));
  CHECK(a.repairs == Approx(repairs / 40));
  CHECK(a.tokens == Approx(tokens / 40));
  // The interval is a bootstrap: the same seed gives the same interval, and it is a proper interval.
  const Summary again = summarize_results(lines, family, {"pick-and-place", "mechanism"});
  CHECK(*again.arms[1].difference_low == *a.difference_low);
  std::vector<ResultLine> shuffled = lines;  // shards merge in any order: the same figures
  std::shuffle(shuffled.begin(), shuffled.end(), rng);
  CHECK(render(summarize_results(shuffled, family, {"pick-and-place", "mechanism"})) == render(s));
  CHECK(*a.difference_high - *a.difference_low > 0);
  const std::string table = render(s);
  CHECK_THAT(table, Catch::Contains("spotter"));
  CHECK_THAT(table, Catch::Contains(fmt::format("{:+6.1f} points", *a.difference)));
}
