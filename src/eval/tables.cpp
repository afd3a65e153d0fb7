// The paper's tables with intervals, the screener as a detector, the failure taxonomy.
#include "spotter/eval/tables.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <set>
#include <tuple>

#include "spotter/codec/json_escape.hpp"
#include "spotter/core/trace_summary.hpp"
#include "spotter/eval/trace_file.hpp"

namespace spotter::eval {

Rate rate_of(int successes, int n) { return {successes, n, wilson_interval(successes, n)}; }

std::string failure_kind(std::string_view diagnosis) {
  std::string d(diagnosis);
  std::transform(d.begin(), d.end(), d.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  const auto has = [&](std::initializer_list<std::string_view> words) {
    return std::any_of(words.begin(), words.end(), [&](std::string_view w) { return d.find(w) != std::string::npos; });
  };
  // A diagnosis that names its kind first ("stopped short: the hand let go ...") is taken at its word.
  static const std::pair<std::string_view, std::string_view> labels[] = {
      {"wrong object", "wrong object"}, {"premature release", "slip"}, {"slip", "slip"},
      {"missed grasp", "no grasp"},     {"missed handle", "no grasp"}, {"stopped short", "stopped short"}};
  for (const auto& [label, kind] : labels)
    if (d.rfind(label, 0) == 0) return std::string(kind);
  // Else by its words, the most specific first: a wrong object is also a grasp, a slip also an empty gripper.
  if (has({"wrong object", "wrong item", "another object", "not the target"})) return "wrong object";
  if (has({"premature release", "let go", "slipped", "slip ", "dropped"})) return "slip";
  if (has({"missed grasp", "missed handle", "closed on nothing", "no grasp", "empty gripper", "empty grasp",
           "not grasped", "failed grasp"}))
    return "no grasp";
  if (has({"stopped short", "short of", "not far enough", "half-way", "halfway", "incomplete"})) return "stopped short";
  return "other";
}

namespace {

std::string key_of(const ResultLine& l) { return l.id().name() + " " + std::string(to_string(l.arm)); }

/// What one supervised episode's trace says about its screener on the rollout it shares with the policy alone.
struct DetectorSample {
  int max_risk = 0;
  bool flagged = false;
  std::int64_t steps_at_flag = 0;  // policy steps the robot had run when the first flag was raised
};

DetectorSample detector_sample(const std::vector<TraceEvent>& events) {
  // The rollout is shared until the first repair moves the robot.
  duration diverged = duration::max();
  for (const auto& e : events)
    if (e.kind == EventKind::repair_segment) {
      diverged = e.start;
      break;
    }
  std::set<int> shared_chunks;  // policy chunks that ended before the rollouts could part
  for (const auto& e : events)
    if (e.kind == EventKind::execution && !e.in_repair && e.end <= diverged) shared_chunks.insert(e.chunk_first);
  const auto shared = [&](const TraceEvent& e) { return e.chunk_last > 0 && shared_chunks.count(e.chunk_last) > 0; };
  DetectorSample s;
  for (const auto& e : events) {
    if (!shared(e) || e.in_repair) continue;
    if (e.kind == EventKind::screening && !e.cancelled) s.max_risk = std::max(s.max_risk, e.risk);
    if (e.kind == EventKind::flag && !s.flagged) {
      s.flagged = true;
      // What the robot had run when the flag was raised (screening lags execution by up to K chunks).
      for (const auto& x : events)
        if (x.kind == EventKind::execution && !x.in_repair && x.end <= e.start) s.steps_at_flag += x.steps;
    }
  }
  return s;
}

/// The differences between a trace and its line: counts that must agree.
std::vector<std::string> disagreements(const ResultLine& l, const std::vector<TraceEvent>& events) {
  std::vector<std::string> out;
  const TraceSummary t = summarize(events);
  int screened = 0;
  bool ended = false;
  for (const auto& e : events) {
    screened += e.kind == EventKind::screening && !e.cancelled ? 1 : 0;
    ended = ended || e.kind == EventKind::episode_end;
  }
  if (!ended) out.push_back("the trace has no episode_end");
  if (screened != l.screened_windows)
    out.push_back(fmt::format("{} screenings in the trace, {} in the line", screened, l.screened_windows));
  if (t.judge_calls != l.judge_calls)
    out.push_back(fmt::format("{} judge calls in the trace, {} in the line", t.judge_calls, l.judge_calls));
  if (std::abs(t.wall_s - l.wall_s) > 0.002)
    out.push_back(fmt::format("the trace ends at {:.3f} s, the line says {:.3f} s", t.wall_s, l.wall_s));
  return out;
}

Split split_of(const std::vector<const ResultLine*>& lines, double (*value)(const ResultLine&)) {
  Split s;
  int successful = 0, failed = 0;
  for (const ResultLine* l : lines) {
    const double v = value(*l);
    s.all += v;
    (l->success ? s.successful : s.failed) += v;
    (l->success ? successful : failed) += 1;
  }
  if (!lines.empty()) s.all /= static_cast<double>(lines.size());
  if (successful > 0) s.successful /= successful;
  if (failed > 0) s.failed /= failed;
  return s;
}

}  // namespace

Tables make_tables(std::vector<LocatedLine> lines, const FamilyOf& family, const std::vector<std::string>& family_order,
                   std::uint64_t seed, std::optional<Arm> against) {
  std::sort(lines.begin(), lines.end(), [](const LocatedLine& a, const LocatedLine& b) {
    return std::tie(a.line.task, a.line.seed, a.line.episode, a.line.arm) <
           std::tie(b.line.task, b.line.seed, b.line.episode, b.line.arm);
  });
  Tables t;
  t.seed = seed;
  t.infra_failures = static_cast<int>(std::erase_if(lines, [](const LocatedLine& l) { return l.line.infra_failure; }));
  std::vector<Arm> arms;
  std::set<std::string> others, tasks;
  for (const auto& l : lines) {
    if (std::find(arms.begin(), arms.end(), l.line.arm) == arms.end()) arms.push_back(l.line.arm);
    others.insert(family(l.line.task));
    tasks.insert(l.line.task);
  }
  std::sort(arms.begin(), arms.end());
  for (const auto& f : family_order)
    if (others.erase(f) != 0) t.families.push_back(f);
  t.families.insert(t.families.end(), others.begin(), others.end());
  const Arm wanted = against.value_or(Arm::alone);
  if (std::find(arms.begin(), arms.end(), wanted) != arms.end()) t.reference = wanted;
  std::map<std::string, const ResultLine*> reference;  // episode -> the reference arm's line
  if (t.reference)
    for (const auto& l : lines)
      if (l.line.arm == *t.reference) reference[l.line.id().name()] = &l.line;

  // Traces: read once each, for the agreement checks, the detector and the taxonomy.
  std::map<std::string, DetectorSample> samples;       // key -> the screener on the shared rollout
  std::map<std::string, std::string> first_diagnosis;  // key -> the judge's diagnosis at its first intervention
  for (const auto& l : lines) {
    if (l.line.trace.empty() || l.directory.empty()) continue;
    const std::string key = key_of(l.line);
    auto events = read_trace((std::filesystem::path(l.directory) / l.line.trace).string());
    if (!events) {
      t.trace_problems.push_back({key, events.error().message});
      continue;
    }
    ++t.traces_read;
    auto problems = disagreements(l.line, *events);
    if (!problems.empty()) {  // shown, never used
      for (auto& what : problems) t.trace_problems.push_back({key, std::move(what)});
      continue;
    }
    // The screener of a supervised arm (not the oracle's stand-in: privileged), in every episode of the arm.
    if (supervised(l.line.arm) && l.line.arm != Arm::oracle_retry) samples[key] = detector_sample(*events);
    // The judge's diagnosis behind its first repair: the last intervention before the first repair segment (a
    // suppressed or refused one moved nothing). The fixed retries have no judge.
    if (l.line.arm == Arm::screener_retry || l.line.arm == Arm::oracle_retry) continue;
    std::string diagnosis;
    for (const auto& e : *events) {
      if (e.kind == EventKind::repair_segment) {
        if (!diagnosis.empty()) first_diagnosis[key] = diagnosis;
        break;
      }
      if (e.kind == EventKind::verdict && !e.in_repair && e.detail.rfind("intervene: ", 0) == 0)
        diagnosis = e.detail.substr(11);
    }
  }

  for (Arm arm : arms) {
    ArmTables a;
    a.arm = arm;
    std::vector<const ResultLine*> mine;
    for (const auto& l : lines)
      if (l.line.arm == arm) mine.push_back(&l.line);
    int wins = 0;
    std::map<std::string, std::pair<int, int>> fam, task;
    for (const ResultLine* l : mine) {
      wins += l->success ? 1 : 0;
      auto& f = fam[family(l->task)];
      auto& k = task[l->task];
      f.first += l->success ? 1 : 0;
      f.second += 1;
      k.first += l->success ? 1 : 0;
      k.second += 1;
    }
    a.success = rate_of(wins, static_cast<int>(mine.size()));
    for (const auto& name : t.families) a.by_family.emplace_back(name, rate_of(fam[name].first, fam[name].second));
    for (const auto& name : tasks) a.by_task.emplace_back(name, rate_of(task[name].first, task[name].second));
    a.time_s = split_of(mine, [](const ResultLine& l) { return l.wall_s; });
    a.tokens = split_of(mine, [](const ResultLine& l) { return static_cast<double>(l.tokens.total()); });
    a.judge_calls = split_of(mine, [](const ResultLine& l) { return static_cast<double>(l.judge_calls); });
    a.repairs = split_of(mine, [](const ResultLine& l) { return static_cast<double>(l.interventions); });
    if (t.reference && arm != *t.reference) {
      PairedFigures p;
      std::vector<double> differences;
      for (const ResultLine* l : mine) {
        const auto it = reference.find(l->id().name());
        if (it == reference.end()) continue;
        const int d = static_cast<int>(l->success) - static_cast<int>(it->second->success);
        differences.push_back(100.0 * d);
        p.won += d > 0 ? 1 : 0;
        p.lost += d < 0 ? 1 : 0;
        p.rescued += d > 0 && l->interventions > 0 ? 1 : 0;
        p.lost_after_repair += d < 0 && l->interventions > 0 ? 1 : 0;
        if (supervised(arm) && l->interventions > 0) {
          ++a.intervened;
          if (!it->second->success) {
            ++a.intervened_alone_failed;
            a.corrected_by_one += l->success && l->interventions == 1 ? 1 : 0;
          }
        }
      }
      if (!differences.empty()) {
        const Bootstrap b = bootstrap_mean(differences, seed, p.resamples);
        p.episodes = static_cast<int>(differences.size());
        p.points = b.mean;
        p.bootstrap = b.interval;
        p.mcnemar_p = mcnemar_exact_p(p.won, p.lost);
        a.paired = p;
      }
      if (a.intervened > 0) a.detection = rate_of(a.intervened_alone_failed, a.intervened);
      if (a.intervened_alone_failed > 0) a.correction = rate_of(a.corrected_by_one, a.intervened_alone_failed);
    }
    t.arms.push_back(std::move(a));
  }

  // The screener as a detector of the reference's failures.
  std::set<Arm> screening_arms;  // arms that screened at all
  for (const auto& l : lines)
    if (l.line.screened_windows > 0) screening_arms.insert(l.line.arm);
  for (Arm arm : arms) {
    if (screening_arms.count(arm) == 0) continue;
    DetectorFigures d;
    d.arm = arm;
    std::vector<double> positives, negatives;
    int caught = 0, cleared = 0;
    double detection = 0;
    for (const auto& l : lines) {
      if (l.line.arm != arm) continue;
      const auto s = samples.find(key_of(l.line));
      const auto alone = reference.find(l.line.id().name());
      if (s == samples.end() || alone == reference.end()) continue;
      ++d.episodes;
      const bool failed = !alone->second->success;
      (failed ? positives : negatives).push_back(s->second.max_risk);
      if (failed) {
        ++d.failures;
        caught += s->second.flagged ? 1 : 0;
        const double steps = std::max<double>(1.0, static_cast<double>(alone->second->steps));
        detection += s->second.flagged ? std::min(1.0, static_cast<double>(s->second.steps_at_flag) / steps) : 1.0;
      } else {
        cleared += s->second.flagged ? 0 : 1;
      }
    }
    if (d.episodes == 0) continue;
    d.auc = roc_auc(positives, negatives);
    d.roc = roc_curve(positives, negatives);
    d.tpr = rate_of(caught, d.failures);
    d.tnr = rate_of(cleared, d.episodes - d.failures);
    if (d.failures > 0 && d.failures < d.episodes) d.balanced_accuracy = (d.tpr.percent() + d.tnr.percent()) / 200.0;
    d.detection_time = d.failures > 0 ? detection / d.failures : 1.0;
    t.detectors.push_back(std::move(d));
  }

  // The taxonomy: the kind of each episode's first intervention, per task and arm.
  t.taxonomy_kinds = {"no grasp", "slip", "wrong object", "stopped short", "other"};
  std::map<std::pair<std::string, Arm>, std::map<std::string, int>> counts;
  for (const auto& l : lines)
    if (const auto it = first_diagnosis.find(key_of(l.line)); it != first_diagnosis.end())
      counts[{l.line.task, l.line.arm}][failure_kind(it->second)] += 1;
  for (auto& [where, kinds] : counts) t.taxonomy.push_back({where.first, where.second, std::move(kinds)});
  return t;
}

// ---- rendering ---------------------------------------------------------------------------------------------

namespace {

std::string label(Arm arm) { return std::string(to_string(arm)) + (privileged(arm) ? " (privileged)" : ""); }
std::string pct(const Rate& r) {
  return fmt::format("{:.1f} [{:.1f}, {:.1f}]", r.percent(), 100 * r.wilson.low, 100 * r.wilson.high);
}
std::string p_value(double p) { return p < 0.001 ? std::string("< 0.001") : fmt::format("{:.3f}", p); }

std::string text_of(const TableGrid& g) {
  std::vector<std::size_t> width(g.header.size(), 0);
  const auto measure = [&](const std::vector<std::string>& row) {
    for (std::size_t i = 0; i < row.size() && i < width.size(); ++i) width[i] = std::max(width[i], row[i].size());
  };
  measure(g.header);
  for (const auto& r : g.rows) measure(r);
  std::string out = g.title + "\n";
  const auto line = [&](const std::vector<std::string>& row) {
    std::string s;
    for (std::size_t i = 0; i < row.size(); ++i)
      s += i == 0 ? fmt::format("  {:<{}}", row[i], width[i]) : fmt::format("  {:>{}}", row[i], width[i]);
    while (!s.empty() && s.back() == ' ') s.pop_back();
    return s + "\n";
  };
  out += line(g.header);
  for (const auto& r : g.rows) out += line(r);
  if (!g.note.empty()) out += g.note + "\n";
  return out;
}

std::string markdown_of(const TableGrid& g) {
  std::string out = "### " + g.title + "\n\n|";
  for (const auto& h : g.header) out += " " + h + " |";
  out += "\n|";
  for (std::size_t i = 0; i < g.header.size(); ++i) out += i == 0 ? "---|" : "---:|";
  out += "\n";
  for (const auto& r : g.rows) {
    out += "|";
    for (const auto& c : r) out += " " + c + " |";
    out += "\n";
  }
  if (!g.note.empty()) out += "\n" + g.note + "\n";
  return out + "\n";
}

}  // namespace

std::vector<TableGrid> table_grids(const Tables& t) {
  std::vector<TableGrid> out;
  const ArmTables* reference = nullptr;
  for (const auto& a : t.arms)
    if (t.reference && a.arm == *t.reference) reference = &a;

  TableGrid success{"Success (%, 95% Wilson interval) — Table 1", {"arm"}, {}, {}};
  for (const auto& f : t.families) success.header.push_back(f);
  success.header.push_back("all");
  for (const auto& a : t.arms) {
    std::vector<std::string> row{label(a.arm)};
    for (const auto& [name, r] : a.by_family) row.push_back(pct(r));
    row.push_back(pct(a.success));
    success.rows.push_back(std::move(row));
  }
  out.push_back(std::move(success));

  if (reference != nullptr) {
    TableGrid paired{fmt::format("Against {} on the same episodes — the paired bootstrap (1,000 resamples of episodes, "
                                 "seed {}) and McNemar's exact test",
                                 to_string(reference->arm), t.seed),
                     {"arm", "episodes", "difference (points)", "95% interval", "won", "lost", "McNemar p",
                      "rescued by a repair", "lost after a repair"},
                     {},
                     {}};
    for (const auto& a : t.arms)
      if (a.paired)
        paired.rows.push_back(
            {label(a.arm), fmt::format("{}", a.paired->episodes), fmt::format("{:+.1f}", a.paired->points),
             fmt::format("[{:+.1f}, {:+.1f}]", a.paired->bootstrap.low, a.paired->bootstrap.high),
             fmt::format("{}", a.paired->won), fmt::format("{}", a.paired->lost), p_value(a.paired->mcnemar_p),
             supervised(a.arm) ? fmt::format("{}", a.paired->rescued) : "—",
             supervised(a.arm) ? fmt::format("{}", a.paired->lost_after_repair) : "—"});
    out.push_back(std::move(paired));
  }

  TableGrid tasks{"Success per task (%, 95% Wilson interval)", {"task"}, {}, {}};
  for (const auto& a : t.arms) tasks.header.push_back(label(a.arm));
  if (!t.arms.empty())
    for (std::size_t k = 0; k < t.arms.front().by_task.size(); ++k) {
      std::vector<std::string> row{t.arms.front().by_task[k].first};
      for (const auto& a : t.arms)
        row.push_back(
            fmt::format("{}/{} {}", a.by_task[k].second.successes, a.by_task[k].second.n, pct(a.by_task[k].second)));
      tasks.rows.push_back(std::move(row));
    }
  out.push_back(std::move(tasks));

  TableGrid cost{"Per episode — Table 3 (time, tokens) and Table 5 (judge calls, repairs): all / successful / failed",
                 {"arm", "time (s)", "tokens", "judge calls", "repairs"},
                 {},
                 "(time: robot time on the episode's clock; the measured synchronous schedule is the arm \"sync\")"};
  const auto split = [](const Split& s, const char* format) {
    return fmt::format("{} / {} / {}", fmt::format(fmt::runtime(format), s.all),
                       fmt::format(fmt::runtime(format), s.successful), fmt::format(fmt::runtime(format), s.failed));
  };
  for (const auto& a : t.arms)
    cost.rows.push_back({label(a.arm), split(a.time_s, "{:.1f}"), split(a.tokens, "{:.0f}"),
                         split(a.judge_calls, "{:.2f}"), split(a.repairs, "{:.2f}")});
  out.push_back(std::move(cost));

  TableGrid dc{
      "Detection = |E|/|I| and Correction = |C|/|E| (I: episodes with a repair; E: of them, those the policy "
      "alone fails; C: of E, fixed by one repair)",
      {"arm", "|I|", "|E|", "|C|", "Detection (%)", "Correction (%)"},
      {},
      {}};
  for (const auto& a : t.arms)
    if (a.intervened > 0)
      dc.rows.push_back({label(a.arm), fmt::format("{}", a.intervened), fmt::format("{}", a.intervened_alone_failed),
                         fmt::format("{}", a.corrected_by_one), a.detection ? pct(*a.detection) : "—",
                         a.correction ? pct(*a.correction) : "—"});
  if (!dc.rows.empty()) out.push_back(std::move(dc));

  if (!t.detectors.empty()) {
    TableGrid det{
        "The screener as a failure detector (label: the policy alone fails the episode; scores and flags on the "
        "rollout both arms share, until the first repair)",
        {"arm", "episodes", "failures", "ROC-AUC", "TPR (%)", "TNR (%)", "balanced accuracy", "detection time"},
        {},
        "(ROC-AUC over the maximum risk so far, ties 1/2; TPR and TNR at the configured rules: a flag before the "
        "first repair; detection time: the fraction of the\npolicy alone's steps the robot had run when the first flag "
        "was raised, an "
        "undetected failure counting 1.0)"};
    for (const auto& d : t.detectors)
      det.rows.push_back({label(d.arm), fmt::format("{}", d.episodes), fmt::format("{}", d.failures),
                          d.auc ? fmt::format("{:.3f}", *d.auc) : "—", pct(d.tpr), pct(d.tnr),
                          d.balanced_accuracy ? fmt::format("{:.3f}", *d.balanced_accuracy) : "—",
                          fmt::format("{:.3f}", d.detection_time)});
    out.push_back(std::move(det));
  }

  if (!t.taxonomy.empty()) {
    TableGrid tax{"Failure taxonomy: the judge's diagnosis behind its first repair", {"task", "arm"}, {}, {}};
    for (const auto& k : t.taxonomy_kinds) tax.header.push_back(k);
    for (const auto& row : t.taxonomy) {
      std::vector<std::string> cells{row.task, label(row.arm)};
      for (const auto& k : t.taxonomy_kinds) {
        const auto it = row.counts.find(k);
        cells.push_back(fmt::format("{}", it == row.counts.end() ? 0 : it->second));
      }
      tax.rows.push_back(std::move(cells));
    }
    out.push_back(std::move(tax));
  }
  return out;
}

namespace {

std::string problems_text(const Tables& t) {
  std::string out;
  if (!t.trace_problems.empty()) {
    out += fmt::format("{} trace problem(s) (those traces are left out of the detector and the taxonomy):\n",
                       t.trace_problems.size());
    for (const auto& p : t.trace_problems) out += fmt::format("  {}: {}\n", p.episode, p.what);
  }
  if (t.infra_failures > 0)
    out += fmt::format("{} episode(s) cut short by a server are left out of every figure.\n", t.infra_failures);
  return out;
}

void add_rate(std::string& out, const Rate& r) {
  out += fmt::format(R"({{"successes":{},"n":{},"percent":{:.4f},"wilson":[{:.6f},{:.6f}]}})", r.successes, r.n,
                     r.percent(), r.wilson.low, r.wilson.high);
}
void add_split(std::string& out, std::string_view name, const Split& s) {
  out +=
      fmt::format(R"(,"{}":{{"all":{:.6f},"successful":{:.6f},"failed":{:.6f}}})", name, s.all, s.successful, s.failed);
}

}  // namespace

std::string render_text(const Tables& t) {
  std::string out;
  for (const auto& g : table_grids(t)) out += text_of(g) + "\n";
  return out + problems_text(t);
}

std::string render_markdown(const Tables& t) {
  std::string out;
  for (const auto& g : table_grids(t)) out += markdown_of(g);
  const std::string problems = problems_text(t);
  if (!problems.empty()) out += "```text\n" + problems + "```\n";
  return out;
}

std::string to_json(const Tables& t) {
  std::string out = "{\"families\":[";
  for (std::size_t i = 0; i < t.families.size(); ++i) {
    if (i > 0) out += ',';
    append_json_string(out, t.families[i]);
  }
  out += "],\"reference\":";
  if (t.reference) {
    append_json_string(out, to_string(*t.reference));
  } else {
    out += "null";
  }
  out += fmt::format(R"(,"seed":{},"traces_read":{},"infra_failures":{},"arms":[)", t.seed, t.traces_read,
                     t.infra_failures);
  for (std::size_t i = 0; i < t.arms.size(); ++i) {
    const ArmTables& a = t.arms[i];
    if (i > 0) out += ',';
    out += "{\"arm\":";
    append_json_string(out, to_string(a.arm));
    out += ",\"success\":";
    add_rate(out, a.success);
    for (const auto* part : {&a.by_family, &a.by_task}) {
      out += part == &a.by_family ? ",\"by_family\":{" : ",\"by_task\":{";
      for (std::size_t k = 0; k < part->size(); ++k) {
        if (k > 0) out += ',';
        append_json_string(out, (*part)[k].first);
        out += ':';
        add_rate(out, (*part)[k].second);
      }
      out += '}';
    }
    add_split(out, "time_s", a.time_s);
    add_split(out, "tokens", a.tokens);
    add_split(out, "judge_calls", a.judge_calls);
    add_split(out, "repairs", a.repairs);
    if (a.paired)
      out += fmt::format(
          R"(,"paired":{{"episodes":{},"points":{:.4f},"bootstrap":[{:.4f},{:.4f}],"resamples":{},"won":{},"lost":{},)"
          R"("mcnemar_p":{:.6g},"rescued":{},"lost_after_repair":{}}})",
          a.paired->episodes, a.paired->points, a.paired->bootstrap.low, a.paired->bootstrap.high, a.paired->resamples,
          a.paired->won, a.paired->lost, a.paired->mcnemar_p, a.paired->rescued, a.paired->lost_after_repair);
    out += fmt::format(R"(,"intervened":{},"intervened_alone_failed":{},"corrected_by_one":{})", a.intervened,
                       a.intervened_alone_failed, a.corrected_by_one);
    if (a.detection) {
      out += ",\"detection\":";
      add_rate(out, *a.detection);
    }
    if (a.correction) {
      out += ",\"correction\":";
      add_rate(out, *a.correction);
    }
    out += '}';
  }
  out += "],\"detectors\":[";
  for (std::size_t i = 0; i < t.detectors.size(); ++i) {
    const DetectorFigures& d = t.detectors[i];
    if (i > 0) out += ',';
    out += "{\"arm\":";
    append_json_string(out, to_string(d.arm));
    out += fmt::format(R"(,"episodes":{},"failures":{},"auc":{},"tpr":)", d.episodes, d.failures,
                       d.auc ? fmt::format("{:.6f}", *d.auc) : std::string("null"));
    add_rate(out, d.tpr);
    out += ",\"tnr\":";
    add_rate(out, d.tnr);
    out += fmt::format(R"(,"balanced_accuracy":{},"detection_time":{:.6f},"roc":[)",
                       d.balanced_accuracy ? fmt::format("{:.6f}", *d.balanced_accuracy) : std::string("null"),
                       d.detection_time);
    for (std::size_t k = 0; k < d.roc.size(); ++k) {
      const RocPoint& p = d.roc[k];
      out += fmt::format(R"({}{{"threshold":{},"tpr":{:.6f},"fpr":{:.6f}}})", k > 0 ? "," : "",
                         std::isfinite(p.threshold) ? fmt::format("{:g}", p.threshold) : std::string("null"), p.tpr,
                         p.fpr);
    }
    out += "]}";
  }
  out += "],\"taxonomy\":[";
  for (std::size_t i = 0; i < t.taxonomy.size(); ++i) {
    if (i > 0) out += ',';
    out += "{\"task\":";
    append_json_string(out, t.taxonomy[i].task);
    out += ",\"arm\":";
    append_json_string(out, to_string(t.taxonomy[i].arm));
    out += ",\"counts\":{";
    bool first = true;
    for (const auto& [kind, n] : t.taxonomy[i].counts) {
      if (!first) out += ',';
      first = false;
      append_json_string(out, kind);
      out += fmt::format(":{}", n);
    }
    out += "}}";
  }
  out += "],\"trace_problems\":[";
  for (std::size_t i = 0; i < t.trace_problems.size(); ++i) {
    if (i > 0) out += ',';
    out += "{\"episode\":";
    append_json_string(out, t.trace_problems[i].episode);
    out += ",\"what\":";
    append_json_string(out, t.trace_problems[i].what);
    out += '}';
  }
  return out + "]}\n";
}

}  // namespace spotter::eval
