// spotter: the command-line program.
//
//   spotter run --config FILE.toml [--set FILE] [--arms A,B] [--out DIR] [--lanes L] [--shard i/n] [--only SEL]
//               [--print-config] [--no-traces] [--quiet] [--report] [--video]
//   spotter summary PATH...          results files, or directories holding them (shards included)
//   spotter tables [--format text|markdown|json] PATH...   the paper's tables with intervals, the detector, ...
//   spotter report PATH... -o FILE.html [--lenient] [--title T] [--no-images] [--video]   one HTML file
//   spotter experiment correction --config FILE.toml [--set FILE] [--out DIR] [--only SEL] [--attempts N]
//                                 [--feedback resample|language] [--near-m M]
//   spotter experiment ranking --config FILE.toml [--set FILE] [--out DIR] [--only SEL] [--candidates N]
//                              [--horizon STEPS] [--near-m M] [--scorers random,reach,value,consensus,vlm]
//   spotter plan check [--as decision|verification|review|plan] [--cameras ...] [--robot-arms N]
//                      [--workspace ...] FILE|-
//   spotter plan interface | plan schema
//   spotter arms                     the arms, one line each
//   spotter --version
//
// Exit codes: 0 ok, 1 the run failed (or was interrupted, or a plan was rejected), 2 bad usage, config or set.
#include <fmt/format.h>
#include <fmt/ranges.h>
#include <pthread.h>
#include <signal.h>
#include <unistd.h>
#include <CLI/CLI.hpp>

#include <atomic>
#include <charconv>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "spotter/backends/simservice/protocol.hpp"
#include "spotter/backends/simservice/world_server.hpp"
#include "spotter/eval/examples.hpp"
#include "spotter/eval/experiments.hpp"
#include "spotter/eval/learning.hpp"
#include "spotter/eval/report.hpp"
#include "spotter/eval/run.hpp"
#include "spotter/eval/summary.hpp"
#include "spotter/eval/tables.hpp"
#include "spotter/io/read_file.hpp"
#include "spotter/primitives/plan_parse.hpp"
#include "spotter/version.hpp"

namespace {
using namespace spotter;

constexpr int exit_ok = 0, exit_failed = 1, exit_usage = 2;

std::atomic<bool> stop_requested{false}, cancel_requested{false};
std::atomic<int> stop_signals{0};
static_assert(std::atomic<bool>::is_always_lock_free && std::atomic<int>::is_always_lock_free);  // signal handler

// The first SIGINT/SIGTERM drains (the episodes in flight finish and are written), the second cancels them at once
// (not written: the same command reruns them), a third exits.
extern "C" void on_stop_signal(int) {
  const int n = ++stop_signals;
  if (n == 1) stop_requested.store(true);
  if (n == 2) cancel_requested.store(true);
  if (n >= 3) ::_exit(130);
}

void install_stop_handlers() {
  struct sigaction action {};
  action.sa_handler = on_stop_signal;
  sigemptyset(&action.sa_mask);
  sigaction(SIGINT, &action, nullptr);
  sigaction(SIGTERM, &action, nullptr);
}

int complain(const std::string& message, int code) {
  std::fprintf(stderr, "spotter: %s\n", message.c_str());
  return code;
}

/// A whole decimal number in [min, max], nothing else ("2x", " 2", "0x10" are errors).
std::optional<long long> strict_integer(std::string_view text, long long min, long long max) {
  long long value = 0;
  const auto [end, error] = std::from_chars(text.data(), text.data() + text.size(), value);
  if (text.empty() || error != std::errc{} || end != text.data() + text.size() || value < min || value > max)
    return std::nullopt;
  return value;
}

// ---- progress ---------------------------------------------------------------------------------------------

/// Episodes done / total per arm, running success per arm, judge calls and the ETA: one line rewritten in place on
/// a terminal, plain lines every 10% (or 60 s) otherwise; nothing with --quiet.
class ProgressDisplay final : public eval::Progress {
 public:
  explicit ProgressDisplay(bool terminal) : terminal_(terminal) {}

  void started(std::size_t episodes, const std::vector<eval::Arm>& arms,
               const std::vector<eval::ResultLine>& done) override {
    episodes_ = episodes;
    for (eval::Arm arm : arms) counts_[arm];
    for (const auto& l : done) count(l);
    to_run_ = episodes * arms.size() - done.size();
    start_ = last_line_ = std::chrono::steady_clock::now();
    std::fprintf(stderr, "spotter: %zu episodes x %zu arms; %zu already done, %zu to run\n", episodes, arms.size(),
                 done.size(), to_run_);
  }
  void finished(const eval::ResultLine& line) override {
    count(line);
    ++ran_;
    const auto now = std::chrono::steady_clock::now();
    const bool tenth = to_run_ >= 10 ? ran_ % (to_run_ / 10) == 0 : true;
    if (terminal_) {
      std::fprintf(stderr, "\r%s\033[K", status(now).c_str());
      if (ran_ == to_run_) std::fputc('\n', stderr);
    } else if (tenth || ran_ == to_run_ || now - last_line_ > std::chrono::seconds(60)) {
      std::fprintf(stderr, "%s\n", status(now).c_str());
      last_line_ = now;
    }
  }
  void stopping() override {
    std::fprintf(stderr, "%sspotter: stopped after the episodes in flight; the same command resumes\n",
                 terminal_ ? "\n" : "");
  }

 private:
  struct Count {
    int done = 0, successes = 0;
  };
  void count(const eval::ResultLine& l) {
    auto& c = counts_[l.arm];
    ++c.done;
    c.successes += l.success ? 1 : 0;
    judge_calls_ += l.judge_calls;
  }
  std::string status(std::chrono::steady_clock::time_point now) const {
    std::string text;
    for (const auto& [arm, c] : counts_)
      text += fmt::format("{}{} {}/{} {:.0f}%", text.empty() ? "" : " | ", to_string(arm), c.done, episodes_,
                          c.done ? 100.0 * c.successes / c.done : 0.0);
    text += fmt::format(" | judge calls {}", judge_calls_);
    const double elapsed_s = std::chrono::duration<double>(now - start_).count();
    if (ran_ > 0 && ran_ < to_run_) {
      const auto eta_s =
          static_cast<long long>(elapsed_s / static_cast<double>(ran_) * static_cast<double>(to_run_ - ran_));
      text += fmt::format(" | ETA {}m{:02}s", eta_s / 60, eta_s % 60);
    } else {
      text += fmt::format(" | {:.0f} s", elapsed_s);
    }
    return text;
  }

  bool terminal_;
  std::size_t episodes_ = 0, to_run_ = 0, ran_ = 0;
  std::map<eval::Arm, Count> counts_;
  long long judge_calls_ = 0;
  std::chrono::steady_clock::time_point start_, last_line_;
};

// ---- spotter run ------------------------------------------------------------------------------------------

struct RunFlags {
  std::string config, set, arms, out, lanes, shard, only;
  bool print_config = false, no_traces = false, quiet = false, report = false, video = false;
};

struct Shard {
  int index = 0, count = 1;
};

/// --shard i/n, else SLURM_ARRAY_TASK_ID of SLURM_ARRAY_TASK_COUNT (an array from 0), else
/// JOB_COMPLETION_INDEX (a Kubernetes Indexed Job) of SPOTTER_SHARD_COUNT.
result<Shard> shard_from(const std::string& flag) {
  auto parse = [](std::string_view index, std::string_view count, const std::string& what) -> result<Shard> {
    const auto n = strict_integer(count, 1, 1'000'000);
    const auto i = n ? strict_integer(index, 0, *n - 1) : std::nullopt;
    if (!n || !i) return fail(errc::invalid_input, what);
    return Shard{static_cast<int>(*i), static_cast<int>(*n)};
  };
  if (!flag.empty()) {
    const auto slash = flag.find('/');
    if (slash == std::string::npos)
      return fail(errc::invalid_input, "--shard \"" + printable_excerpt(flag, 40) + "\": expected i/n with 0 <= i < n");
    return parse(std::string_view(flag).substr(0, slash), std::string_view(flag).substr(slash + 1),
                 "--shard \"" + printable_excerpt(flag, 40) + "\": expected i/n with 0 <= i < n");
  }
  auto env = [](const char* name) -> std::string {
    const char* v = std::getenv(name);
    return v == nullptr ? "" : v;
  };
  if (const std::string id = env("SLURM_ARRAY_TASK_ID"); !id.empty()) {
    const std::string count = env("SLURM_ARRAY_TASK_COUNT"), min = env("SLURM_ARRAY_TASK_MIN"),
                      max = env("SLURM_ARRAY_TASK_MAX");
    const auto task = strict_integer(id, 0, 1'000'000'000);
    const auto first = min.empty() ? std::optional<long long>(0) : strict_integer(min, 0, 1'000'000'000);
    if (!task || !first || *task < *first)
      return fail(errc::invalid_input,
                  fmt::format("SLURM_ARRAY_TASK_ID={} (SLURM_ARRAY_TASK_MIN={}) is not a shard index", id, min));
    // `sbatch --array=7` (a rerun of one shard) is an array of one: its count is not the run's shard count.
    if (*first != 0)
      return fail(errc::invalid_input,
                  fmt::format("SLURM_ARRAY_TASK_ID={} is in an array that starts at {}, not 0 (a rerun of some "
                              "shards?): its SLURM_ARRAY_TASK_COUNT={} is not the run's shard count; pass --shard {}/N",
                              id, min, count, id));
    // `--array=0,5` is an array of two with a gap: neither 0/2 nor 5/2 is what was meant.
    const auto last = max.empty() ? std::nullopt : strict_integer(max, 0, 1'000'000'000);
    const auto n = strict_integer(count, 1, 1'000'000);
    if (last && n && *last + 1 != *n)
      return fail(errc::invalid_input,
                  fmt::format("SLURM_ARRAY_TASK_ID={}: the array 0..{} has {} tasks, not {}: submit --array=0-N, or "
                              "pass --shard {}/N",
                              id, max, count, *last + 1, id));
    return parse(std::to_string(*task), count,
                 fmt::format("SLURM_ARRAY_TASK_ID={} of SLURM_ARRAY_TASK_COUNT={} is not a shard (submit --array=0-N)",
                             id, count));
  }
  if (const std::string index = env("JOB_COMPLETION_INDEX"); !index.empty()) {
    const std::string count = env("SPOTTER_SHARD_COUNT");
    if (count.empty())
      return fail(errc::invalid_input,
                  "JOB_COMPLETION_INDEX is set (a Kubernetes Indexed Job): set SPOTTER_SHARD_COUNT "
                  "to the job's completions, or pass --shard i/n");
    return parse(index, count,
                 fmt::format("JOB_COMPLETION_INDEX={} of SPOTTER_SHARD_COUNT={} is not a shard", index, count));
  }
  return Shard{};
}

result<std::vector<eval::Arm>> arms_from(const std::string& list) {
  std::vector<eval::Arm> arms;
  std::stringstream in(list);
  std::string name;
  while (std::getline(in, name, ',')) {
    const auto arm = from_string<eval::Arm>(name);
    if (!arm)
      return fail(errc::invalid_input, fmt::format("--arms: unknown arm \"{}\" (known: {})",
                                                   printable_excerpt(name, 40), choices_text<eval::Arm>()));
    if (std::find(arms.begin(), arms.end(), *arm) != arms.end())
      return fail(errc::invalid_input, fmt::format("--arms names {} twice", name));  // a known name: printable
    arms.push_back(*arm);
  }
  if (arms.empty()) return fail(errc::invalid_input, "--arms: name at least one arm");
  return arms;
}

int print_summary(const std::vector<std::string>& paths) {
  auto lines = eval::merge_results(paths);
  if (!lines) return complain(lines.error().message, exit_usage);
  if (lines->empty()) return complain("no result lines in " + fmt::format("{}", fmt::join(paths, ", ")), exit_failed);
  std::fputs(eval::render(eval::summarize_results(*lines, eval::task_family, eval::task_families())).c_str(), stdout);
  return exit_ok;
}

int print_tables(const std::vector<std::string>& paths, const std::string& format, const std::string& reference) {
  std::optional<eval::Arm> against;
  if (!reference.empty()) {
    against = from_string<eval::Arm>(reference);
    if (!against)
      return complain(fmt::format("--reference \"{}\": not an arm (spotter arms lists them)", reference), exit_usage);
  }
  auto lines = eval::merge_located(paths);
  if (!lines) return complain(lines.error().message, exit_usage);
  if (lines->empty()) return complain("no result lines in " + fmt::format("{}", fmt::join(paths, ", ")), exit_failed);
  if (against && std::none_of(lines->begin(), lines->end(), [&](const auto& l) { return l.line.arm == *against; }))
    return complain(fmt::format("--reference {}: no line of that arm in {}", reference, fmt::join(paths, ", ")),
                    exit_usage);
  const eval::Tables tables =
      eval::make_tables(std::move(*lines), eval::task_family, eval::task_families(), 12345, against);
  const std::string out = format == "json"       ? eval::to_json(tables)
                          : format == "markdown" ? eval::render_markdown(tables)
                                                 : eval::render_text(tables);
  std::fputs(out.c_str(), stdout);
  return exit_ok;
}

int write_report(const std::vector<std::string>& paths, const std::string& out, eval::ReportOptions options) {
  options.links_from = std::filesystem::absolute(out).parent_path().string();  // videos linked relative to it
  auto report = eval::make_report(paths, options);
  if (!report) return complain(report.error().message, exit_usage);
  if (auto written = eval::write_file_atomically(out, report->html); !written)
    return complain(written.error().message, exit_failed);
  std::printf("report: %s (%zu episodes, %zu timelines, %zu montages, %.1f MB)\n", out.c_str(), report->episodes,
              report->timelines, report->montages, static_cast<double>(report->html.size()) / 1e6);
  if (options.videos) std::printf("videos: %zu written from the judge's montages\n", report->videos);
  for (const auto& s : report->skipped) std::fprintf(stderr, "spotter: skipped %s\n", s.c_str());
  for (const auto& p : report->problems) std::fprintf(stderr, "spotter: report: %s\n", p.c_str());
  return exit_ok;
}

struct LearnFlags {
  std::string config;
  eval::LearnOptions options;
  bool quiet = false;
};

int learn_command(LearnFlags& flags) {
  auto loaded = eval::load_config(flags.config);
  if (!loaded) return complain(loaded.error().message, exit_usage);
  ProgressDisplay progress(isatty(STDERR_FILENO) == 1);
  if (!flags.quiet) flags.options.progress = &progress;
  flags.options.stop = &stop_requested;
  flags.options.cancel = &cancel_requested;
  install_stop_handlers();
  auto report = eval::learn(*loaded, flags.options);
  if (!report) return complain(report.error().message, exit_usage);
  if (report->interrupted) return complain("stopped; the same command resumes the trials", exit_failed);
  if (report->infra_failures > 0)
    return complain(fmt::format("{} episodes were cut short by a server (their lines say why); the same command runs "
                                "them again, then goes on",
                                report->infra_failures),
                    exit_failed);
  if (loaded->supervisor.kind == eval::SupervisorKind::vlm) {
    std::printf("the judge failed %zu episodes; a retry told of the first attempt rescued %zu\n",
                report->retried.size(), report->rescued_by_retry.size());
    for (const auto& r : report->rejected) std::printf("refused draft: %s\n", r.c_str());
    std::printf("nothing general in %zu episodes; drafting: %lld input and %lld output tokens\n",
                report->nothing_general.size(), static_cast<long long>(report->draft_tokens.input_tokens),
                static_cast<long long>(report->draft_tokens.output_tokens));
    for (const auto& f : report->draft_failures) std::fprintf(stderr, "drafting failed: %s\n", f.c_str());
  } else {
    std::printf("%-42s %-26s %8s %5s\n", "choice", "task", "rescued", "lost");
    for (const auto& t : report->tallies)
      if (!t.rescued.empty() || !t.lost.empty())
        std::printf("%-42s %-26s %8zu %5zu\n", t.choice.c_str(), t.task.c_str(), t.rescued.size(), t.lost.size());
  }
  if (report->drafts.empty())
    std::printf("\nno drafts in %s/inbox\n", flags.options.out.c_str());
  else
    std::printf("\n%zu drafts in %s/inbox; next: spotter lessons merge %s/inbox --library DIR\n", report->drafts.size(),
                flags.options.out.c_str(), flags.options.out.c_str());
  if (!report->draft_failures.empty())
    return complain("some drafting calls failed (above); the same command asks them again", exit_failed);
  return exit_ok;
}

struct LessonsFlags {
  std::vector<std::string> dirs;
  std::string library;
};

int lessons_validate(const LessonsFlags& flags) {
  int code = exit_ok;
  for (const auto& dir : flags.dirs) {
    const auto report = lessons::load_library(dir);
    for (const auto& p : report.problems) std::fprintf(stderr, "%s\n", p.c_str());
    if (!report.problems.empty()) code = exit_failed;
    std::printf("%s: %zu valid lessons, %zu problems%s\n", dir.c_str(), report.library.lessons.size(),
                report.problems.size(),
                report.library.digest.empty() ? "" : (", digest " + report.library.digest).c_str());
  }
  return code;
}

struct ExamplesFlags {
  std::string dir, bank, config, id, by;
  std::vector<std::string> evaluation_sets;
  int per_task = 1;
};

int examples_list(const ExamplesFlags& flags) {
  auto bank = eval::load_bank(flags.bank);
  for (const auto& p : bank.problems) std::fprintf(stderr, "%s\n", p.c_str());
  std::printf("%-44s %-24s %-15s %-7s %6s %6s  %s\n", "id", "task", "family", "kind", "images", "score", "approved");
  for (const auto& e : bank.exemplars)
    std::printf("%-44s %-24s %-15s %-7s %6zu %6.3f  %s\n", e.id.c_str(), e.task.c_str(),
                std::string(to_string(e.family)).c_str(), std::string(to_string(e.kind)).c_str(), e.images.size(),
                e.score, e.approved ? ("by " + e.approved_by).c_str() : "no (never served)");
  return bank.problems.empty() ? exit_ok : exit_failed;
}

int examples_build(const ExamplesFlags& flags) {
  eval::EvalConfig config;
  if (!flags.config.empty()) {
    auto loaded = eval::load_config(flags.config);
    if (!loaded) return complain(loaded.error().message, exit_usage);
    config = std::move(*loaded);
  }
  auto built = eval::build_examples(config, flags.dir, flags.bank, flags.per_task, flags.evaluation_sets);
  if (!built) return complain(built.error().message, exit_failed);
  for (const auto& w : built->written) std::printf("written (not approved): %s\n", w.c_str());
  for (const auto& k : built->kept) std::printf("kept (already approved): %s\n", k.c_str());
  std::printf(
      "%zu candidates (the policy alone failed, one repair fixed it), %zu exemplars written; a person reads "
      "each and runs: spotter examples approve %s ID --by NAME\n",
      built->candidates, built->written.size(), flags.bank.c_str());
  return exit_ok;
}

int run_command(const RunFlags& flags) {
  auto loaded = eval::load_config(flags.config);
  if (!loaded) return complain(loaded.error().message, exit_usage);
  eval::EvalConfig config = std::move(*loaded);
  if (eval::to_toml(config) == eval::to_toml(eval::EvalConfig{})) {  // an empty file is legal TOML: say what it means
    std::string arms;
    for (eval::Arm a : config.run.arms) arms += (arms.empty() ? "" : ",") + std::string(to_string(a));
    std::fprintf(stderr, "spotter: %s sets nothing but defaults: set %s, arms %s, out %s (see --print-config)\n",
                 printable_excerpt(flags.config, 200).c_str(), config.run.set.c_str(), arms.c_str(),
                 config.run.out.c_str());
  }
  if (!flags.set.empty()) config.run.set = flags.set;
  if (!flags.out.empty()) config.run.out = flags.out;
  if (!flags.arms.empty()) {
    auto arms = arms_from(flags.arms);
    if (!arms) return complain(arms.error().message, exit_usage);
    config.run.arms = *arms;
  }
  if (!flags.lanes.empty()) {
    const auto lanes = strict_integer(flags.lanes, 1, 256);
    if (!lanes)
      return complain("--lanes \"" + printable_excerpt(flags.lanes, 40) + "\": expected a whole number in 1..256",
                      exit_usage);
    config.run.lanes = static_cast<int>(*lanes);
  }
  if (flags.print_config) {
    // Redaction changes what a URL holds: say so, rather than print a config that reads back as another one.
    std::fputs(
        "# the effective config; URLs are shown redacted (credentials and query strings as ***): where one\n"
        "# had them, this text does not read back as the same config\n",
        stdout);
    std::fputs(eval::to_toml(config).c_str(), stdout);
    return exit_ok;
  }
  auto shard = shard_from(flags.shard);
  if (!shard) return complain(shard.error().message, exit_usage);
  auto set = eval::load_set(config, config.run.set);
  if (!set) return complain(set.error().message, exit_usage);
  eval::RunOptions options;
  options.set_name = config.run.set;
  options.shard_index = shard->index;
  options.shard_count = shard->count;
  options.write_traces = !flags.no_traces;
  options.videos = flags.video;
  if (shard->count > 1) {
    *set = eval::shard_of(*set, shard->index, shard->count);
    if (set->empty())
      return complain(fmt::format("shard {}/{} of {} is empty (more shards than episodes)", shard->index, shard->count,
                                  config.run.set),
                      exit_usage);
    config.run.out += fmt::format("/shard-{}-of-{}", shard->index, shard->count);
  }
  if (!flags.only.empty()) {
    auto only = eval::select_episodes(*set, flags.only);
    if (!only) return complain(only.error().message, exit_usage);
    options.only = std::move(*only);
  }
  std::vector<std::string> warnings;
  if (auto ok = eval::preflight(config, &warnings); !ok) return complain(ok.error().message, exit_usage);
  for (const auto& w : warnings) std::fprintf(stderr, "spotter: %s\n", w.c_str());

  ProgressDisplay progress(isatty(STDERR_FILENO) == 1);
  if (!flags.quiet) options.progress = &progress;
  options.stop = &stop_requested;
  options.cancel = &cancel_requested;
  install_stop_handlers();
  auto report = eval::run_evaluation(config, *set, options);
  if (!report) return complain(report.error().message, exit_usage);  // found before any episode ran
  if (report->failure) {
    return complain(
        fmt::format("the run failed: {}\n{} of {} (episode, arm) pairs are written in {}; the same command "
                    "resumes",
                    report->failure->message, report->ran + report->skipped, report->total, report->results_path),
        exit_failed);
  }
  if (!flags.quiet) {
    if (int code = print_summary({report->results_path}); code != exit_ok) return code;
    std::printf("\nresults: %s (%zu ran now, %zu already there, %zu of %zu done)\n", report->results_path.c_str(),
                report->ran, report->skipped, report->ran + report->skipped, report->total);
  }
  if (flags.report && !report->interrupted && !report->deadline_passed)
    if (int code = write_report({report->results_path}, config.run.out + "/report.html", {}); code != exit_ok)
      return code;
  if (report->deadline_passed)
    return complain(
        fmt::format("run.deadline_s ({} s) passed: {} episode(s) in flight were cancelled; the same command "
                    "resumes",
                    config.run.deadline_s, report->cancelled),
        exit_failed);
  if (report->interrupted)
    return complain(report->cancelled > 0
                        ? fmt::format("interrupted twice: {} episode(s) in flight were cancelled (not "
                                      "written); the same command resumes",
                                      report->cancelled)
                        : std::string("interrupted; the same command resumes"),
                    exit_failed);
  if (report->infra_failures > 0)
    return complain(fmt::format("{} episode(s) were cut short by a server (infrastructure failures, left out of the "
                                "figures); the same command runs them again",
                                report->infra_failures),
                    exit_failed);
  return exit_ok;
}

/// Every results file a path names: the file itself, or every results.jsonl under a directory (shards too).
/// The files named `name` under the paths (directories are searched; a file given is taken when its name is
/// `name`, or, for results.jsonl, any name but an experiment's: correction.jsonl, ranking.jsonl). `required`: none
/// found is an error.
result<std::vector<std::string>> files_named(const std::vector<std::string>& paths, std::string_view name,
                                             bool required = true) {
  std::vector<std::string> files;
  for (const auto& p : paths) {
    std::error_code ec;
    if (!std::filesystem::is_directory(p, ec)) {
      if (!std::filesystem::exists(p, ec)) return fail(errc::invalid_input, p + ": no such file or directory");
      const auto given = std::filesystem::path(p).filename();
      const bool experiment = given == "correction.jsonl" || given == "ranking.jsonl";
      if (given == name || (name == "results.jsonl" && !experiment)) files.push_back(p);
      continue;
    }
    std::vector<std::string> found;
    for (auto it = std::filesystem::recursive_directory_iterator(p, ec);
         !ec && it != std::filesystem::recursive_directory_iterator(); it.increment(ec))
      if (it->path().filename() == name) found.push_back(it->path().string());
    if (ec) return fail(errc::invalid_input, fmt::format("{}: {}", p, ec.message()));
    if (found.empty() && required) return fail(errc::invalid_input, fmt::format("{} holds no {}", p, name));
    std::sort(found.begin(), found.end());
    files.insert(files.end(), found.begin(), found.end());
  }
  return files;
}
result<std::vector<std::string>> results_files(const std::vector<std::string>& paths) {
  return files_named(paths, "results.jsonl");
}

// ---- spotter experiment ------------------------------------------------------------------------------------

struct ExperimentFlags {
  std::string config, set, out, only;
  int attempts = 3;
  double near_m = 0.05;
  std::string feedback = "resample";
  int candidates = 8, horizon = 32;
  std::vector<std::string> scorers;  // empty: the defaults
};

/// The config and the set an experiment runs, with the flags applied.
result<std::pair<eval::EvalConfig, std::vector<eval::EpisodeId>>> experiment_inputs(const ExperimentFlags& flags) {
  auto loaded = eval::load_config(flags.config);
  if (!loaded) return unexpected{loaded.error()};
  eval::EvalConfig config = std::move(*loaded);
  if (!flags.set.empty()) config.run.set = flags.set;
  if (!flags.out.empty()) config.run.out = flags.out;
  auto set = eval::load_set(config, config.run.set);
  if (!set) return unexpected{set.error()};
  if (!flags.only.empty()) {
    auto only = eval::select_episodes(*set, flags.only);
    if (!only) return unexpected{only.error()};
    *set = std::move(*only);
  }
  return std::pair{std::move(config), std::move(*set)};
}

/// The experiments' note of the two-arm episodes a simulator service left out ("" when none).
std::string two_arm_left_out(int episodes) {
  return episodes == 0 ? "" : fmt::format("; {} two-arm episodes left out: the service drives one arm", episodes);
}

int correction_command(const ExperimentFlags& flags) {
  auto inputs = experiment_inputs(flags);
  if (!inputs) return complain(inputs.error().message, exit_usage);
  eval::CorrectionOptions options;
  options.attempts = flags.attempts;
  options.near_m = flags.near_m;
  options.language_feedback = flags.feedback == "language";
  auto run = eval::run_correction(inputs->first, inputs->second, options);
  if (!run) return complain(run.error().message, exit_usage);
  std::fputs(eval::render_correction(run->lines).c_str(), stdout);
  std::printf("\ncorrection: %s (%zu failures in %d episodes; %d drawer episodes have no object to grasp%s)\n",
              run->path.c_str(), run->lines.size(), run->episodes, run->skipped_tasks,
              two_arm_left_out(run->skipped_two_arm).c_str());
  return exit_ok;
}

int ranking_command(const ExperimentFlags& flags) {
  auto inputs = experiment_inputs(flags);
  if (!inputs) return complain(inputs.error().message, exit_usage);
  eval::RankingOptions options;
  options.candidates = flags.candidates;
  options.horizon_steps = flags.horizon;
  options.near_m = flags.near_m;
  for (const auto& name : flags.scorers) {
    if (name == "random") options.scorers.push_back(eval::any_scorer(eval::RandomScorer{}));
    if (name == "reach") options.scorers.push_back(eval::any_scorer(eval::ReachScorer{}));
    if (name == "value") options.scorers.push_back(eval::any_scorer(eval::PolicyValueScorer{}));
    if (name == "consensus") options.scorers.push_back(eval::any_scorer(eval::ConsistencyConsensusScorer{}));
    if (name == "vlm") {
      auto vlm = eval::vlm_grasp_scorer(inputs->first.supervisor.vlm);
      if (!vlm) return complain(vlm.error().message, exit_usage);
      options.scorers.push_back(std::move(*vlm));
    }
  }
  auto run = eval::run_ranking(inputs->first, inputs->second, options);
  if (!run) return complain(run.error().message, exit_usage);
  std::fputs(eval::render_ranking(*run).c_str(), stdout);
  std::printf("\nranking: %s (%zu states in %d episodes with an object to grasp%s)\n", run->path.c_str(),
              run->states.size(), run->episodes, two_arm_left_out(run->skipped_two_arm).c_str());
  return exit_ok;
}

/// Every ranking.jsonl found, one figure each (their scorers may differ).
int print_rankings(const std::vector<std::string>& files) {
  for (const auto& f : files) {
    auto run = eval::read_ranking(f);
    if (!run) return complain(run.error().message, exit_usage);
    std::fputs(("\n" + f + ":\n" + eval::render_ranking(*run)).c_str(), stdout);
  }
  return exit_ok;
}

/// Every correction.jsonl found, one figure each (two runs of the same episodes must not be pooled).
int print_corrections(const std::vector<std::string>& files) {
  for (const auto& f : files) {
    auto lines = eval::read_correction(f);
    if (!lines) return complain(lines.error().message, exit_usage);
    std::fputs(("\n" + f + ":\n" + eval::render_correction(*lines)).c_str(), stdout);
  }
  return exit_ok;
}

// ---- spotter plan check -----------------------------------------------------------------------------------

struct PlanFlags {
  std::string as = "decision", cameras, arms, workspace, file;
};

bool parse_cameras(std::string_view list, PlanRules& rules) {
  rules.cameras.clear();
  std::stringstream in{std::string(list)};
  std::string item;
  while (std::getline(in, item, ',')) {
    const auto colon = item.find(':');
    const auto x = item.find('x', colon == std::string::npos ? 0 : colon);
    if (colon == std::string::npos || x == std::string::npos) return false;
    const auto width = strict_integer(std::string_view(item).substr(colon + 1, x - colon - 1), 1, 16384);
    const auto height = strict_integer(std::string_view(item).substr(x + 1), 1, 16384);
    if (colon == 0 || !width || !height) return false;
    rules.cameras.push_back(CameraInfo{item.substr(0, colon), static_cast<int>(*width), static_cast<int>(*height)});
  }
  return !rules.cameras.empty();
}

bool parse_workspace(std::string_view text, PlanRules& rules) {
  double v[6];
  std::size_t at = 0;
  for (int k = 0; k < 6; ++k) {
    const auto comma = k < 5 ? text.find(',', at) : text.size();
    if (comma == std::string_view::npos) return false;
    const auto item = text.substr(at, comma - at);
    const auto [end, error] = std::from_chars(item.data(), item.data() + item.size(), v[k]);
    if (item.empty() || error != std::errc{} || end != item.data() + item.size() || !std::isfinite(v[k])) return false;
    at = comma + 1;
  }
  rules.workspace = Eigen::AlignedBox3d(Eigen::Vector3d(v[0], v[1], v[2]), Eigen::Vector3d(v[3], v[4], v[5]));
  return !rules.workspace->isEmpty();
}

PlanRules default_rules() {
  PlanRules rules;
  rules.cameras = {{"left", 256, 256}, {"right", 256, 256}, {"wrist", 256, 256}};
  return rules;
}

result<PlanRules> rules_from(const PlanFlags& flags) {
  PlanRules rules = default_rules();
  if (!flags.cameras.empty() && !parse_cameras(flags.cameras, rules))
    return fail(errc::invalid_input, "--cameras: expected NAME:WxH,...");
  if (!flags.arms.empty()) {
    const auto arms = strict_integer(flags.arms, 1, 2);
    if (!arms) return fail(errc::invalid_input, "--robot-arms: 1 or 2");
    rules.arms = static_cast<int>(*arms);
  }
  if (!flags.workspace.empty() && !parse_workspace(flags.workspace, rules))
    return fail(errc::invalid_input, "--workspace: expected x0,y0,z0,x1,y1,z1 with x0 < x1, y0 < y1, z0 < z1");
  return rules;
}

int plan_check(const PlanFlags& flags) {
  auto rules = rules_from(flags);
  if (!rules) return complain(rules.error().message, exit_usage);
  auto read = io::read_text(flags.file, 1u << 20);  // a reply is at most 1 MiB, like the runtime's limit
  if (!read) return complain(read.error().message, exit_usage);
  const std::string& text = *read;
  auto report = [](const error& e) {
    std::printf("REJECTED: %s\n", e.message.c_str());
    return exit_failed;
  };
  if (flags.as == "plan") {
    auto value = json::parse(text);
    if (!value) return report(value.error());
    auto plan = parse_plan(*value, *rules);
    if (!plan) return report(plan.error());
    std::printf("OK plan %s\n", to_json(*plan).c_str());
  } else if (flags.as == "review") {
    auto review = parse_review(text, *rules);
    if (!review) return report(review.error());
    std::printf("OK review %s plan %s\n", std::string(to_string(review->verdict)).c_str(),
                to_json(review->next).c_str());
  } else {
    const auto mode = flags.as == "decision" ? JudgeMode::decision : JudgeMode::verification;
    auto decision = parse_decision(text, mode, *rules);
    if (!decision) return report(decision.error());
    std::printf("OK %s plan %s\n", std::string(to_string(decision->verdict)).c_str(), to_json(decision->plan).c_str());
    if (!decision->expectation.empty())
      std::printf("expectation: %s\n", printable_excerpt(decision->expectation, 2000).c_str());
  }
  return exit_ok;
}

}  // namespace

/// `spotter serve-world`: the embedded world behind the simulator-service protocol until SIGINT or SIGTERM.
int serve_world(const simservice::WorldServerOptions& options) {
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGINT);
  sigaddset(&signals, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);  // before the server's threads start: they inherit the mask
  auto server = simservice::WorldServer::start(options);
  if (!server) return complain(server.error().message, exit_usage);
  std::printf("serving the embedded world (protocol %s %d) on %s, oracle port %s\n",
              std::string(simservice::protocol_name).c_str(), simservice::protocol_version, (*server)->url().c_str(),
              (*server)->oracle_url().c_str());
  std::fflush(stdout);
  int received = 0;
  sigwait(&signals, &received);
  std::printf("stopping (%zu requests served, %zu sessions open)\n", (*server)->requests(), (*server)->sessions());
  return exit_ok;
}

int main(int argc, char** argv) {
  CLI::App app{"spotter " + std::string(version_string) +
               ": the policy leads, vision-language models supervise it in parallel and repair what went wrong"};
  app.set_version_flag("--version", std::string("spotter ") + version_string);
  app.require_subcommand(1);
  app.footer(
      "Examples:\n"
      "  spotter run --config configs/tabletop.toml                 the embedded evaluation (resumes if interrupted)\n"
      "  spotter run --config configs/tabletop.toml --set builtin:tabletop-quick --arms alone,spotter,sync\n"
      "  spotter run --config my.toml --shard 3/8                   shard 3 of 8 into OUT/shard-3-of-8\n"
      "  spotter summary out/                                       merge every results.jsonl under out/\n"
      "  spotter tables --format markdown out/tabletop              the paper's tables with intervals, as Markdown\n"
      "  spotter report out/tabletop -o out/tabletop/report.html    one self-contained HTML report\n"
      "  spotter plan check reply.txt                               validate a judge reply\n"
      "  spotter serve-world --port 8100 --oracle-port 8101         the embedded world over HTTP\n"
      "Exit codes: 0 ok, 1 the run failed or was interrupted (or a plan was rejected), 2 bad usage, config or set.");

  RunFlags run;
  auto* run_cmd = app.add_subcommand("run",
                                     "Run (or resume) an evaluation: every (episode, arm) its results directory "
                                     "does not hold yet");
  run_cmd->add_option("--config", run.config, "the evaluation config (TOML), e.g. configs/tabletop.toml")->required();
  run_cmd->add_option("--set", run.set,
                      "episode set: a file of TASK:SEED:EPISODE lines, or builtin:tabletop-quick | "
                      "builtin:tabletop-full (overrides run.set)");
  run_cmd->add_option("--arms", run.arms, "comma-separated arms (overrides run.arms); see `spotter arms`");
  run_cmd->add_option("--out", run.out, "results directory (overrides run.out); an existing one is resumed");
  run_cmd->add_option("--lanes", run.lanes, "episodes in flight at once, 1..256 (overrides run.lanes)");
  run_cmd->add_option("--shard", run.shard,
                      "run shard i of n (0 <= i < n) into OUT/shard-i-of-n; default from "
                      "SLURM_ARRAY_TASK_ID/COUNT or JOB_COMPLETION_INDEX + SPOTTER_SHARD_COUNT");
  run_cmd->add_option("--only", run.only, "only TASK or TASK:SEED:EPISODE of the set");
  run_cmd->add_flag("--print-config", run.print_config, "print the effective config (file and flags) and exit");
  run_cmd->add_flag("--no-traces", run.no_traces, "write no per-episode traces");
  run_cmd->add_flag("--quiet", run.quiet, "no progress and no table");
  run_cmd->add_flag("--report", run.report, "then write OUT/report.html (spotter report)");
  run_cmd->add_flag("--video", run.video, "film every episode: OUT/videos/TASK_SEED_EPISODE_ARM_OUTCOME.mp4");

  std::vector<std::string> summary_paths;
  auto* summary_cmd = app.add_subcommand("summary",
                                         "The paper's tables from any number of results files or directories "
                                         "(shards merge; inconsistent files are refused)");
  summary_cmd->add_option("paths", summary_paths, "results.jsonl files or directories holding them")->required();

  std::vector<std::string> tables_paths;
  std::string tables_format = "text";
  auto* tables_cmd = app.add_subcommand(
      "tables",
      "The paper's tables with intervals (Wilson, paired bootstrap, McNemar), Detection and Correction, the screener "
      "as a failure detector, the failure taxonomy; traces are read where the lines name them");
  tables_cmd->add_option("--format", tables_format, "text (default), markdown or json")
      ->check(CLI::IsMember({"text", "markdown", "json"}));
  tables_cmd->add_option("paths", tables_paths, "results.jsonl files or directories holding them")->required();
  std::string tables_reference;
  tables_cmd->add_option("--reference", tables_reference,
                         "the arm the paired comparisons are against (default alone), e.g. spotter-no-lessons");

  std::vector<std::string> report_paths;
  std::string report_out;
  eval::ReportOptions report_options;
  auto* report_cmd = app.add_subcommand(
      "report", "One self-contained HTML file: the tables, plots, and every episode's timeline from its trace");
  report_cmd->add_option("paths", report_paths, "results.jsonl files or directories holding them")->required();
  report_cmd->add_option("-o,--out", report_out, "the HTML file to write")->required();
  report_cmd->add_flag("--lenient", report_options.lenient,
                       "skip malformed result lines (each named) instead of failing");
  report_cmd->add_option("--title", report_options.title, "the report's title");
  bool no_images = false;
  report_cmd->add_flag("--no-images", no_images, "leave out the montages the judge was shown (a smaller file)");
  report_cmd->add_flag("--video", report_options.videos,
                       "for episodes without a video: one of the montages the judge was shown, "
                       "RESULTS_DIR/videos/..._OUTCOME.judge.mp4, linked");

  ExperimentFlags experiment;
  auto* experiment_cmd =
      app.add_subcommand("experiment", "The paper's Section 3.1: can the policy correct its own failed grasp?");
  experiment_cmd->require_subcommand(1);
  auto* correction_cmd = experiment_cmd->add_subcommand(
      "correction",
      "Correction by resampling: at each episode's first failed grasp, restore and ask the policy again with new "
      "seeds (and, with --feedback language, what went wrong in words); writes OUT/correction.jsonl");
  correction_cmd->add_option("--config", experiment.config, "the evaluation config (TOML)")->required();
  correction_cmd->add_option("--set", experiment.set, "episode set (overrides run.set)");
  correction_cmd->add_option("--out", experiment.out, "directory for correction.jsonl (overrides run.out)");
  correction_cmd->add_option("--only", experiment.only, "only TASK or TASK:SEED:EPISODE of the set");
  correction_cmd->add_option("--attempts", experiment.attempts, "new seeds per failure, each executed (default 3)")
      ->check(CLI::Range(1, 16));
  correction_cmd
      ->add_option("--feedback", experiment.feedback,
                   "resample (new seeds) or language (new seeds, and the instruction extended by the failure in "
                   "words: a policy server)")
      ->check(CLI::IsMember({"resample", "language"}));
  auto* ranking_cmd = experiment_cmd->add_subcommand(
      "ranking",
      "Pairwise ranking: from states before a first grasp and right after a failed one, 8 candidates each, scored "
      "before they run; writes OUT/ranking.jsonl");
  for (auto* cmd : {ranking_cmd}) {
    cmd->add_option("--config", experiment.config, "the evaluation config (TOML)")->required();
    cmd->add_option("--set", experiment.set, "episode set (overrides run.set)");
    cmd->add_option("--out", experiment.out, "directory for ranking.jsonl (overrides run.out)");
    cmd->add_option("--only", experiment.only, "only TASK or TASK:SEED:EPISODE of the set");
  }
  ranking_cmd->add_option("--candidates", experiment.candidates, "candidates per state (default 8)")
      ->check(CLI::Range(2, 64));
  ranking_cmd->add_option("--horizon", experiment.horizon, "steps each candidate runs (default 32)")
      ->check(CLI::Range(1, 1000));
  ranking_cmd
      ->add_option("--scorers", experiment.scorers,
                   "random, reach (the no-network supervisor's), value (a server's value head), consensus "
                   "(Consistency-Consensus of its imagined futures), vlm (supervisor.urls' model asked per candidate); "
                   "default: random,reach, and value,consensus with an HTTP + NPZ server")
      ->delimiter(',')
      ->check(CLI::IsMember({"random", "reach", "value", "consensus", "vlm"}));
  for (auto* cmd : {correction_cmd, ranking_cmd})
    cmd->add_option("--near-m", experiment.near_m,
                    "a grasp counts as attempted when the fingers come this close to the object [m] (default 0.05, "
                    "the paper's)");

  LearnFlags learn;
  auto* learn_cmd = app.add_subcommand(
      "learn",
      "The learning mode: on a learning set, each episode with the no-network judge's defaults and with each of its "
      "choices, from the same reset (a VLM judge: each failed episode again, told of the first attempt, and the "
      "judge's own draft); drafts lessons into OUT/inbox (refuses evaluation seeds)");
  learn_cmd->add_option("--config", learn.config, "the evaluation config (TOML)")->required();
  learn_cmd->add_option("--set", learn.options.set,
                        "a learning set: builtin:tabletop-learning (default) or a file with \"# purpose: learning\"");
  learn_cmd->add_option("--out", learn.options.out, "trials/ and inbox/ go here (default out/learn)");
  learn_cmd->add_option("--evaluation-set", learn.options.evaluation_sets,
                        "another set whose scenes learning must not touch (repeatable)");
  learn_cmd->add_flag("--quiet", learn.quiet, "no progress");
  LessonsFlags lessons_flags;
  auto* lessons_cmd = app.add_subcommand("lessons", "General lessons: validate, merge drafts, publish");
  lessons_cmd->require_subcommand(1);
  auto* validate_cmd = lessons_cmd->add_subcommand("validate", "Check every lesson file of the directories");
  validate_cmd->add_option("dirs", lessons_flags.dirs, "directories of lessons")->required();
  auto* merge_cmd = lessons_cmd->add_subcommand(
      "merge",
      "Merge the drafts of INBOX into INBOX/review (with a library's lessons); conflicts go to INBOX/conflicts");
  merge_cmd->add_option("inbox", lessons_flags.dirs, "the inbox of drafts")->required()->expected(1);
  merge_cmd->add_option("--library", lessons_flags.library, "the published library")->required();
  auto* publish_cmd =
      lessons_cmd->add_subcommand("publish", "Copy the reviewed lessons of a folder into the library (validated)");
  publish_cmd->add_option("review", lessons_flags.dirs, "the reviewed folder (INBOX/review)")->required()->expected(1);
  publish_cmd->add_option("--library", lessons_flags.library, "the library")->required();

  ExamplesFlags examples;
  auto* examples_cmd = app.add_subcommand("examples", "The example bank of the 1-shot configuration");
  examples_cmd->require_subcommand(1);
  auto* examples_build_cmd = examples_cmd->add_subcommand(
      "build", "Exemplars from a learning run's results: episodes the policy alone failed and one repair fixed");
  examples_build_cmd->add_option("results", examples.dir, "a results directory (e.g. out/learn/trials/default)")
      ->required();
  examples_build_cmd->add_option("--bank", examples.bank, "the bank's directory")->required();
  examples_build_cmd->add_option("--config", examples.config, "the config whose run.set learning must not touch");
  examples_build_cmd->add_option("--evaluation-set", examples.evaluation_sets,
                                 "another set whose scenes an exemplar must not come from (repeatable)");
  examples_build_cmd->add_option("--per-task", examples.per_task, "exemplars per task (default 1)")
      ->check(CLI::Range(1, 100));
  auto* examples_list_cmd = examples_cmd->add_subcommand("list", "The bank's exemplars, approved or not");
  examples_list_cmd->add_option("bank", examples.bank, "the bank's directory")->required();
  auto* examples_approve_cmd =
      examples_cmd->add_subcommand("approve", "Mark an exemplar approved by a person (only those are ever served)");
  examples_approve_cmd->add_option("bank", examples.bank, "the bank's directory")->required();
  examples_approve_cmd->add_option("id", examples.id, "the exemplar's folder name")->required();
  examples_approve_cmd->add_option("--by", examples.by, "who read it")->required();

  PlanFlags plan;
  auto* plan_cmd =
      app.add_subcommand("plan", "The primitive language: check a judge reply or plan, print the interface");
  plan_cmd->require_subcommand(1);
  auto* check_cmd = plan_cmd->add_subcommand("check", "Validate a judge reply or a plan file the way the runtime will");
  check_cmd->add_option("--as", plan.as, "what FILE holds")
      ->check(CLI::IsMember({"decision", "verification", "review", "plan"}));
  check_cmd->add_option("--cameras", plan.cameras, "cameras NAME:WxH,... (default left, right, wrist at 256x256)");
  check_cmd->add_option("--robot-arms", plan.arms, "arms of the robot, 1 or 2");
  check_cmd->add_option("--workspace", plan.workspace, "workspace box x0,y0,z0,x1,y1,z1 [m]");
  check_cmd->add_option("file", plan.file, "the reply or plan, or - for stdin")->required();
  auto* interface_cmd = plan_cmd->add_subcommand("interface", "Print the primitive interface text the judge is given");
  auto* schema_cmd = plan_cmd->add_subcommand("schema", "Print the JSON Schema of a plan step");

  auto* arms_cmd = app.add_subcommand("arms", "List the arms, one line each");

  simservice::WorldServerOptions serve;
  auto* serve_cmd = app.add_subcommand(
      "serve-world",
      "Serve the embedded MuJoCo world over the simulator-service protocol (docs/simulator-protocol.md)");
  serve_cmd->add_option("--host", serve.host, "address to listen on (default 127.0.0.1)");
  serve_cmd->add_option("--port", serve.port, "the protocol's port (0: any free port)")->check(CLI::Range(0, 65535));
  serve_cmd
      ->add_option("--oracle-port", serve.oracle_port,
                   "the success predicate's port, for the evaluation harness only (0: any free port)")
      ->check(CLI::Range(0, 65535));
  serve_cmd->add_option("--image-px", serve.image_px, "square camera images, 128 or 256")
      ->check(CLI::IsMember({128, 256}));
  serve_cmd->add_option("--max-sessions", serve.max_sessions, "worlds open at once")->check(CLI::Range(1, 256));
  serve_cmd->add_option("--threads", serve.threads, "request threads per port, 1..256 (default 8)")
      ->check(CLI::Range(1, 256));
  serve_cmd
      ->add_option("--max-connections", serve.max_connections,
                   "connections served at once per port, 1..65536 (default 256; more are answered 503)")
      ->check(CLI::Range(1, 65536));
  serve_cmd->add_flag("--log", serve.log_requests, "one line per request on stderr");

  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForVersion& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    app.exit(e);
    return exit_usage;
  }
  if (*run_cmd) {
    // An empty value is a mistake (an unset shell variable), never "not given": the config's value would be taken
    // without a word.
    for (const char* name : {"--config", "--set", "--arms", "--out", "--lanes", "--shard", "--only"})
      if (const CLI::Option* o = run_cmd->get_option(name); o->count() > 0 && o->as<std::string>().empty())
        return complain(fmt::format("{} \"\": an empty value; leave the option out to take the config's", name),
                        exit_usage);
    return run_command(run);
  }
  if (*serve_cmd) return serve_world(serve);
  if (*summary_cmd) {
    auto files = files_named(summary_paths, "results.jsonl", false);
    if (!files) return complain(files.error().message, exit_usage);
    auto corrections = files_named(summary_paths, "correction.jsonl", false);
    if (!corrections) return complain(corrections.error().message, exit_usage);
    auto rankings = files_named(summary_paths, "ranking.jsonl", false);
    if (!rankings) return complain(rankings.error().message, exit_usage);
    if (files->empty() && corrections->empty() && rankings->empty())
      return complain(
          fmt::format("{} holds no results.jsonl, correction.jsonl or ranking.jsonl", fmt::join(summary_paths, ", ")),
          exit_usage);
    if (!files->empty())
      if (int code = print_summary(*files); code != exit_ok) return code;
    if (!corrections->empty())
      if (int code = print_corrections(*corrections); code != exit_ok) return code;
    return rankings->empty() ? exit_ok : print_rankings(*rankings);
  }
  if (*correction_cmd) return correction_command(experiment);
  if (*learn_cmd) return learn_command(learn);
  if (*examples_build_cmd) return examples_build(examples);
  if (*examples_list_cmd) return examples_list(examples);
  if (*examples_approve_cmd) {
    if (auto approved = eval::approve_example(examples.bank, examples.id, examples.by); !approved)
      return complain(approved.error().message, exit_failed);
    std::printf("approved: %s/%s by %s\n", examples.bank.c_str(), examples.id.c_str(), examples.by.c_str());
    return exit_ok;
  }
  if (*validate_cmd) return lessons_validate(lessons_flags);
  if (*merge_cmd) {
    auto merged = eval::merge_lessons(lessons_flags.dirs.front(), lessons_flags.library);
    if (!merged) return complain(merged.error().message, exit_failed);
    for (const auto& p : merged->problems) std::fprintf(stderr, "%s\n", p.c_str());
    for (const auto& m : merged->merged) std::printf("merged: %s\n", m.c_str());
    for (const auto& c : merged->conflicts) std::printf("conflict, moved aside: %s\n", c.c_str());
    std::printf("%zu merged into %s/review for a person to read, %zu conflicts, %zu invalid drafts\n",
                merged->merged.size(), lessons_flags.dirs.front().c_str(), merged->conflicts.size(),
                merged->problems.size());
    return merged->problems.empty() ? exit_ok : exit_failed;
  }
  if (*publish_cmd) {
    auto published = eval::publish_lessons(lessons_flags.dirs.front(), lessons_flags.library);
    if (!published) return complain(published.error().message, exit_failed);
    for (const auto& p : *published) std::printf("published: %s\n", p.c_str());
    if (published->empty())
      std::printf("nothing to publish: %s holds no lessons\n", lessons_flags.dirs.front().c_str());
    return exit_ok;
  }
  if (*ranking_cmd) return ranking_command(experiment);
  if (*report_cmd) {
    auto files = results_files(report_paths);
    if (!files) return complain(files.error().message, exit_usage);
    report_options.images = !no_images;
    return write_report(*files, report_out, report_options);
  }
  if (*tables_cmd) {
    auto files = results_files(tables_paths);
    if (!files) return complain(files.error().message, exit_usage);
    return print_tables(*files, tables_format, tables_reference);
  }
  if (*check_cmd) return plan_check(plan);
  if (*interface_cmd) return std::fputs(primitive_interface_text(default_rules()).c_str(), stdout), exit_ok;
  if (*schema_cmd) return std::puts(step_json_schema(default_rules()).c_str()), exit_ok;
  if (*arms_cmd) {
    for (std::size_t a = 0; a < enum_names<eval::Arm>::names.size(); ++a) {
      const auto arm = static_cast<eval::Arm>(a);
      std::printf("%-15s %s\n", std::string(to_string(arm)).c_str(), std::string(eval::describe(arm)).c_str());
    }
    return exit_ok;
  }
  return exit_usage;
}
