// `spotter report`: one self-contained HTML file of a run's tables, plots and episode timelines.
#include "spotter/eval/report.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <map>
#include <set>
#include <tuple>

#define STB_IMAGE_IMPLEMENTATION
#define STB_IMAGE_STATIC
#define STBI_ONLY_JPEG
#define STBI_NO_STDIO
#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-function"
#pragma GCC diagnostic ignored "-Wsign-compare"
#pragma GCC diagnostic ignored "-Wmissing-field-initializers"
#pragma GCC diagnostic ignored "-Wdouble-promotion"
#endif
#include <stb/stb_image.h>
#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif

#include "spotter/backends/vlm/image_encoding.hpp"
#include "spotter/codec/base64.hpp"
#include "spotter/eval/experiments.hpp"
#include "spotter/eval/run.hpp"
#include "spotter/eval/summary.hpp"
#include "spotter/eval/tables.hpp"
#include "spotter/eval/trace_file.hpp"
#include "spotter/eval/video.hpp"
#include "spotter/io/read_file.hpp"
#include "spotter/version.hpp"

namespace spotter::eval {

std::string html_escape(std::string_view text) {
  std::string out;
  out.reserve(text.size());
  for (char c : text) switch (c) {
      case '&':
        out += "&amp;";
        break;
      case '<':
        out += "&lt;";
        break;
      case '>':
        out += "&gt;";
        break;
      case '"':
        out += "&quot;";
        break;
      case '\'':
        out += "&#39;";
        break;
      default:
        out += c;
    }
  return out;
}

namespace {

enum class Lane { policy, screener, judge, repair, events };
constexpr std::array<const char*, 5> lane_names{"policy", "screener", "judge", "repair", "episode"};

Lane lane_of(EventKind k) {
  switch (k) {
    case EventKind::inference:
    case EventKind::execution:
    case EventKind::lead_pause:
    case EventKind::repair_pause:
    case EventKind::seam_wait:
    case EventKind::hold:
      return Lane::policy;
    case EventKind::screening:
    case EventKind::window_checked:
    case EventKind::flag:
    case EventKind::screener_failure:
      return Lane::screener;
    case EventKind::judge_call:
    case EventKind::judge_trigger:
    case EventKind::verdict:
    case EventKind::expectation:
    case EventKind::judge_failure:
    case EventKind::speculation:
    case EventKind::http_attempt:
      return Lane::judge;
    case EventKind::review_call:
    case EventKind::repair_segment:
    case EventKind::plan_rejected:
    case EventKind::repair_suppressed:
    case EventKind::repair_abandoned:
      return Lane::repair;
    default:
      return Lane::events;
  }
}

bool is_span(EventKind k) { return static_cast<int>(k) <= static_cast<int>(EventKind::seam_wait); }

std::string excerpt(std::string_view s, std::size_t limit) {
  if (s.size() <= limit) return std::string(s);
  std::size_t cut = limit;
  while (cut > 0 && (static_cast<unsigned char>(s[cut]) & 0xC0) == 0x80) --cut;  // not inside a UTF-8 character
  return std::string(s.substr(0, cut)) + "…";
}

std::string title_of(const TraceEvent& e) {
  std::string t = fmt::format("{} {:.2f}", to_string(e.kind), to_seconds(e.start));
  if (is_span(e.kind)) t += fmt::format("–{:.2f}", to_seconds(e.end));
  t += " s";
  if (e.chunk_first > 0)
    t += e.chunk_first == e.chunk_last ? fmt::format(", chunk {}", e.chunk_first)
                                       : fmt::format(", chunks {}–{}", e.chunk_first, e.chunk_last);
  if (e.kind == EventKind::screening && e.risk >= 0) t += fmt::format(", risk {}", e.risk);
  if (e.kind == EventKind::inference && e.lead >= 0) t += fmt::format(", lead {}", e.lead);
  if (e.attempt > 0) t += fmt::format(", attempt {}", e.attempt);
  if (e.steps > 0) t += fmt::format(", {} steps", e.steps);
  if (e.in_repair) t += ", in a repair";
  if (e.speculative) t += ", speculative";
  if (e.cancelled) t += ", cancelled";
  if (e.failed) t += ", failed";
  if (!e.detail.empty()) t += ": " + excerpt(e.detail, 240);
  return t;
}

}  // namespace

std::string timeline_svg(const std::vector<TraceEvent>& events) {
  constexpr double left = 70, width = 1000, lane_h = 22, top = 6;
  double end_s = 0.001;
  for (const auto& e : events) end_s = std::max({end_s, to_seconds(e.end), to_seconds(e.start)});
  const auto x = [&](duration t) { return left + to_seconds(t) / end_s * width; };
  std::set<std::pair<int, int>> flagged;  // windows a flag named
  for (const auto& e : events)
    if (e.kind == EventKind::flag) flagged.insert({e.chunk_first, e.chunk_last});
  const double height = top + lane_h * lane_names.size() + 24;
  std::string svg = fmt::format(
      R"(<svg class="timeline" xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {:.0f} {:.0f}" width="{:.0f}" )"
      R"(height="{:.0f}" role="img"><title>timeline, {:.1f} s</title>)",
      left + width + 10, height, left + width + 10, height, end_s);
  for (std::size_t l = 0; l < lane_names.size(); ++l) {
    const double y = top + lane_h * static_cast<double>(l);
    svg += fmt::format(R"(<text class="lane" x="4" y="{:.0f}">{}</text><line class="lane-rule" x1="{:.0f}" )"
                       R"(x2="{:.0f}" y1="{:.0f}" y2="{:.0f}"/>)",
                       y + 15, lane_names[l], left, left + width, y + lane_h - 1, y + lane_h - 1);
  }
  // The axis: about ten ticks at a round step.
  const double raw = end_s / 10, magnitude = std::pow(10.0, std::floor(std::log10(raw)));
  const double step = raw / magnitude < 2 ? 2 * magnitude : raw / magnitude < 5 ? 5 * magnitude : 10 * magnitude;
  const double axis_y = top + lane_h * lane_names.size();
  for (double t = 0; t <= end_s + 1e-9; t += step)
    svg += fmt::format(R"(<text class="tick" x="{:.1f}" y="{:.0f}">{:g} s</text>)", left + t / end_s * width,
                       axis_y + 16, t);
  for (const auto& e : events) {
    const double y = top + lane_h * static_cast<double>(lane_of(e.kind));
    std::string cls = fmt::format("ev k-{}", to_string(e.kind));
    if (e.in_repair) cls += " in-repair";
    if (e.cancelled) cls += " cancelled";
    if (e.speculative) cls += " speculative";
    if (e.failed) cls += " failed";
    if (e.kind == EventKind::screening && flagged.count({e.chunk_first, e.chunk_last}) != 0) cls += " flagged";
    double x0 = x(e.start), w = 3, y0 = y + 2, h = lane_h - 6;
    if (is_span(e.kind)) {
      w = std::max(2.0, x(e.end) - x0);
      if (e.kind == EventKind::inference) h = 6;  // beside an overlapped execution
      if (e.kind == EventKind::execution || e.kind == EventKind::seam_wait) y0 += 7, h -= 7;
    } else {
      x0 -= 1.5;
      if (e.kind == EventKind::http_attempt) y0 = y + lane_h - 7, h = 4;
    }
    svg += fmt::format(R"(<rect class="{}" data-kind="{}" x="{:.1f}" y="{:.0f}" width="{:.1f}" height="{:.0f}">)"
                       R"(<title>{}</title></rect>)",
                       cls, to_string(e.kind), x0, y0, w, h, html_escape(title_of(e)));
  }
  return svg + "</svg>";
}

namespace {

/// A JPEG's pixels (empty when it is not one stb_image reads).
Image decode_jpeg(const std::string& jpeg) {
  int w = 0, h = 0, channels = 0;
  std::unique_ptr<stbi_uc, void (*)(void*)> pixels(
      stbi_load_from_memory(reinterpret_cast<const stbi_uc*>(jpeg.data()), static_cast<int>(jpeg.size()), &w, &h,
                            &channels, 3),
      stbi_image_free);
  if (!pixels || w < 1 || h < 1) return {};
  auto copy = std::make_shared<std::uint8_t[]>(static_cast<std::size_t>(w) * static_cast<std::size_t>(h) * 3);
  std::memcpy(copy.get(), pixels.get(), static_cast<std::size_t>(w) * static_cast<std::size_t>(h) * 3);
  return Image{w, h, std::move(copy)};
}

/// A montage at most 560 px wide (the width the page shows it at), as a data URL: what a reader skims (the full one
/// is a click away). Empty when the file is not a JPEG it can read.
std::string thumbnail(const std::string& jpeg) {
  const Image pixels = decode_jpeg(jpeg);
  if (pixels.empty()) return {};
  const int w = pixels.width, h = pixels.height;
  const int f = (w + 559) / 560;  // a whole factor: each pixel the mean of an f x f block
  const int tw = w / f, th = h / f;
  if (tw < 1 || th < 1) return {};
  auto out = std::make_shared<std::uint8_t[]>(static_cast<std::size_t>(tw) * static_cast<std::size_t>(th) * 3);
  for (int y = 0; y < th; ++y)
    for (int x = 0; x < tw; ++x)
      for (int c = 0; c < 3; ++c) {
        int sum = 0;
        for (int dy = 0; dy < f; ++dy)
          for (int dx = 0; dx < f; ++dx)
            sum +=
                pixels.rgb[((static_cast<std::size_t>(y) * f + dy) * w + static_cast<std::size_t>(x) * f + dx) * 3 + c];
        out[(static_cast<std::size_t>(y) * tw + x) * 3 + c] = static_cast<std::uint8_t>((sum + f * f / 2) / (f * f));
      }
  auto small = vlm::encode(Image{tw, th, std::move(out)}, vlm::ImageFormat::jpeg, 70);
  if (!small) return {};
  return "data:image/jpeg;base64," + base64(*small);
}

/// The paper's Figure 2 from the experiments beside the results: (a) CR per correction.jsonl with its interval, (b)
/// each scorer's pairwise accuracy at normal and post-failure states with its interval, chance at 0.5.
std::string experiments_html(const std::vector<std::string>& results_paths, std::vector<std::string>& problems) {
  std::vector<std::pair<std::string, std::vector<CorrectionLine>>> corrections;
  std::vector<RankingRun> rankings;
  std::set<std::string> dirs;
  for (const auto& p : results_paths) dirs.insert(std::filesystem::path(p).parent_path().string());
  for (const auto& dir : dirs) {
    std::error_code ec;
    const std::string correction = (std::filesystem::path(dir) / "correction.jsonl").string();
    const std::string ranking = (std::filesystem::path(dir) / "ranking.jsonl").string();
    if (std::filesystem::exists(correction, ec)) {
      if (auto lines = read_correction(correction))
        corrections.emplace_back(correction, std::move(*lines));
      else
        problems.push_back(lines.error().message);
    }
    if (std::filesystem::exists(ranking, ec)) {
      if (auto run = read_ranking(ranking))
        rankings.push_back(std::move(*run));
      else
        problems.push_back(run.error().message);
    }
  }
  if (corrections.empty() && rankings.empty()) return {};
  const double top = 24, plot_h = 160, bar = 18;
  const auto y = [&](double v) { return top + plot_h * (1 - v); };
  std::size_t bars = 0;
  for (const auto& r : rankings) bars += r.scorers.size();
  const double a_w = 60 + 40 * static_cast<double>(corrections.size()), b_x = a_w + 40;
  const double w = b_x + std::max(320.0, 20 + 120 * static_cast<double>(std::max<std::size_t>(bars, 1)));
  const double h = top + plot_h + 44;
  std::string svg = fmt::format(
      R"(<svg class="plot" xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {0:.0f} {1:.0f}" width="{0:.0f}" )"
      R"(height="{1:.0f}" role="img"><title>Can the policy correct its errors, and can scorers tell? (the paper's )"
      R"(Figure 2)</title><text class="tick" x="4" y="12">(a) correction rate</text><text class="tick" )"
      R"(x="{2:.0f}" y="12">(b) pairwise accuracy</text><rect class="bar a1" x="{3:.0f}" y="4" width="10" )"
      R"(height="10"/><text class="tick" x="{4:.0f}" y="13">normal</text><rect class="bar a2" x="{5:.0f}" y="4" )"
      R"(width="10" height="10"/><text class="tick" x="{6:.0f}" y="13">post-failure</text>)",
      w, h, b_x, b_x + 120, b_x + 133, b_x + 185, b_x + 198);
  for (int p = 0; p <= 100; p += 25)
    svg += fmt::format(R"(<line class="grid" x1="30" x2="{:.0f}" y1="{:.1f}" y2="{:.1f}"/><text class="tick" )"
                       R"(x="2" y="{:.1f}">{:.2f}</text>)",
                       w - 10, y(p / 100.0), y(p / 100.0), y(p / 100.0) + 4, p / 100.0);
  const auto whisker = [&](double x, Interval i) {
    return fmt::format(R"(<line class="whisker" x1="{0:.1f}" x2="{0:.1f}" y1="{1:.1f}" y2="{2:.1f}"/>)", x, y(i.low),
                       y(i.high));
  };
  double x = 44;
  for (const auto& [path, lines] : corrections) {
    const Bootstrap cr = correction_rate(lines);
    svg += fmt::format(R"(<rect class="bar a0" x="{:.1f}" y="{:.1f}" width="{:.0f}" height="{:.1f}"><title>{}: CR )"
                       R"({:.1f}% [{:.1f}, {:.1f}] over {} failures</title></rect>)",
                       x, y(cr.mean), bar, plot_h * cr.mean, html_escape(path), 100 * cr.mean, 100 * cr.interval.low,
                       100 * cr.interval.high, lines.size());
    svg += whisker(x + bar / 2, cr.interval);
    x += 40;
  }
  svg += fmt::format(R"(<line class="chance" x1="{:.0f}" x2="{:.0f}" y1="{:.1f}" y2="{:.1f}"/>)", b_x, w - 10, y(0.5),
                     y(0.5));
  x = b_x + 10;
  for (const auto& r : rankings)
    for (std::size_t i = 0; i < r.scorers.size(); ++i) {
      svg += fmt::format(R"(<text class="tick" x="{:.1f}" y="{:.0f}" text-anchor="middle">{}</text>)", x + bar,
                         top + plot_h + 16, html_escape(r.scorers[i]));
      int k = 0;
      for (Regime regime : {Regime::normal, Regime::post_failure}) {
        const ScorerAccuracy a = pairwise_accuracy(r.states, i, regime, r.scorers[i]);
        const double bx = x + bar * k++;
        if (a.pairs == 0) {  // no usable state: nothing to draw, and the title says so
          svg += fmt::format(
              R"(<text class="tick" x="{:.1f}" y="{:.1f}">–<title>{} {}: no usable state ({} saved)</title></text>)",
              bx + 4, y(0.02), html_escape(r.scorers[i]), to_string(regime), a.states);
          continue;
        }
        svg += fmt::format(R"(<rect class="bar a{}" x="{:.1f}" y="{:.1f}" width="{:.0f}" height="{:.1f}"><title>{} )"
                           R"({}: {:.3f} [{:.3f}, {:.3f}], {} of {} states usable, {} pairs</title></rect>)",
                           k, bx, y(a.accuracy), bar - 2, plot_h * a.accuracy, html_escape(r.scorers[i]),
                           to_string(regime), a.accuracy, a.interval.low, a.interval.high, a.usable, a.states, a.pairs);
        if (a.has_interval()) svg += whisker(bx + bar / 2 - 1, a.interval);
      }
      x += 120;
    }
  std::string text;
  for (const auto& [path, lines] : corrections) text += html_escape(path + ":\n" + render_correction(lines)) + "\n";
  for (const auto& r : rankings) text += html_escape(r.path + ":\n" + render_ranking(r));
  return "<h2 id=\"experiments\">Experiments</h2>\n<div class=\"plots\">" + svg + "</svg></div>\n<pre>" + text +
         "</pre>\n";
}

struct Drawn {
  std::string id;  // "e<N>"
  const LocatedLine* line = nullptr;
  std::string paired;  // "rescued", "lost" (after a repair), or ""
  std::string video;   // a link to its video, or ""
  std::string video_label = "video";
  std::string svg;  // empty: not drawn (see problem)
  std::string problem;
  std::vector<TraceEvent> decisions;  // what the judge was shown and decided, and what the repair did
  std::map<std::size_t, std::pair<std::string, std::string>> montages;  // index in decisions -> (thumbnail data
                                                                        // URL, the full montage's link)
};

std::string table_html(const TableGrid& g) {
  const bool tasks = g.title.rfind("Success per task", 0) == 0;
  const bool arms = g.title.rfind("Success (%", 0) == 0;
  std::string out = "<figure class=\"table\"><figcaption>" + html_escape(g.title) + "</figcaption><table><thead><tr>";
  for (const auto& h : g.header) out += "<th>" + html_escape(h) + "</th>";
  out += "</tr></thead><tbody>";
  for (const auto& row : g.rows) {
    out += "<tr>";
    for (std::size_t c = 0; c < row.size(); ++c) {
      std::string cell = html_escape(row[c]);
      if (c == 0 && tasks) cell = "<a href=\"#episodes\" data-set-task=\"" + cell + "\">" + cell + "</a>";
      if (c == 0 && arms) {
        const std::string arm = html_escape(row[c].substr(0, row[c].find(' ')));
        cell = "<a href=\"#episodes\" data-set-arm=\"" + arm + "\">" + cell + "</a>";
      }
      out += c == 0 ? "<th scope=\"row\">" + cell + "</th>" : "<td>" + cell + "</td>";
    }
    out += "</tr>";
  }
  out += "</tbody></table>";
  if (!g.note.empty()) out += "<p class=\"note\">" + html_escape(g.note) + "</p>";
  return out + "</figure>\n";
}

/// Success per arm within each family and over all, with Wilson whiskers.
std::string success_plot(const Tables& t) {
  const std::size_t groups = t.families.size() + 1, arms = t.arms.size();
  if (arms == 0) return {};
  const double bar = 16, gap = 40, left = 40, plot_h = 180, top = 22;
  const double group_w = std::max(bar * static_cast<double>(arms) + gap, 110.0);  // room for a family's name
  const double w = left + group_w * static_cast<double>(groups) + 10, h = top + plot_h + 40;
  std::string svg = fmt::format(
      R"(<svg class="plot" xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {0:.0f} {1:.0f}" width="{0:.0f}" )"
      R"(height="{1:.0f}" role="img"><title>Success per arm and family, 95% Wilson intervals</title>)",
      w, h);
  for (std::size_t a = 0; a < arms; ++a)  // the legend
    svg += fmt::format(R"(<rect class="bar a{}" x="{:.0f}" y="4" width="10" height="10"/><text class="tick" )"
                       R"(x="{:.0f}" y="13">{}</text>)",
                       a % 8, left + 90 * static_cast<double>(a), left + 90 * static_cast<double>(a) + 13,
                       html_escape(std::string(to_string(t.arms[a].arm))));
  const auto y = [&](double fraction) { return top + plot_h * (1 - fraction); };
  for (int p = 0; p <= 100; p += 25)
    svg += fmt::format(R"(<line class="grid" x1="{:.0f}" x2="{:.0f}" y1="{:.1f}" y2="{:.1f}"/><text class="tick" )"
                       R"(x="2" y="{:.1f}">{}%</text>)",
                       left, w - 10, y(p / 100.0), y(p / 100.0), y(p / 100.0) + 4, p);
  for (std::size_t g = 0; g < groups; ++g) {
    const double gx = left + group_w * static_cast<double>(g) + gap / 2;
    const std::string name = g < t.families.size() ? t.families[g] : "all";
    svg += fmt::format(R"(<text class="tick" x="{:.1f}" y="{:.0f}" text-anchor="middle">{}</text>)",
                       gx + bar * static_cast<double>(arms) / 2, top + plot_h + 16, html_escape(name));
    for (std::size_t a = 0; a < arms; ++a) {
      const Rate& r = g < t.families.size() ? t.arms[a].by_family[g].second : t.arms[a].success;
      const double bx = gx + bar * static_cast<double>(a), value = r.n > 0 ? r.percent() / 100 : 0;
      svg += fmt::format(
          R"(<rect class="bar a{}" x="{:.1f}" y="{:.1f}" width="{:.0f}" height="{:.1f}"><title>{} {}: {}/{} = )"
          R"({:.1f}% [{:.1f}, {:.1f}]</title></rect>)",
          a % 8, bx, y(value), bar - 2, plot_h * value, html_escape(std::string(to_string(t.arms[a].arm))),
          html_escape(name), r.successes, r.n, r.percent(), 100 * r.wilson.low, 100 * r.wilson.high);
      if (r.n > 0)
        svg += fmt::format(R"(<line class="whisker" x1="{0:.1f}" x2="{0:.1f}" y1="{1:.1f}" y2="{2:.1f}"/>)",
                           bx + bar / 2 - 1, y(r.wilson.low), y(r.wilson.high));
    }
  }
  return svg + "</svg>";
}

/// Every episode's time per arm as a dot (successful and failed apart), the median as a tick.
std::string time_plot(const Tables& t, const std::vector<Drawn>& drawn) {
  double max_s = 1;
  for (const auto& d : drawn) max_s = std::max(max_s, d.line->line.wall_s);
  const double left = 110, plot_w = 620, row = 26, top = 8;
  const double h = top + row * static_cast<double>(t.arms.size()) + 44, w = left + plot_w + 20;
  std::string svg = fmt::format(
      R"(<svg class="plot" xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {0:.0f} {1:.0f}" width="{0:.0f}" )"
      R"(height="{1:.0f}" role="img"><title>Time per episode (robot time), successful and failed</title>)"
      R"(<circle class="dot ok" cx="{2:.0f}" cy="{3:.0f}" r="3"/><text class="tick" x="{4:.0f}" y="{5:.0f}">)"
      R"(successful</text><circle class="dot fail" cx="{6:.0f}" cy="{3:.0f}" r="3"/><text class="tick" x="{7:.0f}" )"
      R"(y="{5:.0f}">failed · the bar: the median</text>)",
      w, h, left, h - 6, left + 6, h - 2, left + 90, left + 96);
  const auto x = [&](double s) { return left + s / max_s * plot_w; };
  for (std::size_t a = 0; a < t.arms.size(); ++a) {
    const double y = top + row * static_cast<double>(a);
    std::vector<double> times;
    svg += fmt::format(R"(<text class="lane" x="2" y="{:.0f}">{}</text>)", y + 15,
                       html_escape(std::string(to_string(t.arms[a].arm))));
    std::size_t k = 0;
    for (const auto& d : drawn) {
      if (d.line->line.arm != t.arms[a].arm) continue;
      const double s = d.line->line.wall_s;
      times.push_back(s);
      const double jitter = static_cast<double>((k++ * 7) % 9) - 4;  // deterministic, so the file is too
      svg += fmt::format(R"(<circle class="dot {}" cx="{:.1f}" cy="{:.1f}" r="2.5"/>)",
                         d.line->line.success ? "ok" : "fail", x(s), y + 11 + jitter);
    }
    if (!times.empty()) {
      std::sort(times.begin(), times.end());
      const double median = times[times.size() / 2];
      svg += fmt::format(R"(<line class="median" x1="{0:.1f}" x2="{0:.1f}" y1="{1:.0f}" y2="{2:.0f}"><title>median )"
                         R"({3:.1f} s</title></line>)",
                         x(median), y + 2, y + row - 4, median);
    }
  }
  const double axis = top + row * static_cast<double>(t.arms.size()) + 16;
  for (int i = 0; i <= 4; ++i)
    svg += fmt::format(R"(<text class="tick" x="{:.0f}" y="{:.0f}">{:.0f} s</text>)", x(max_s * i / 4) - 8, axis,
                       max_s * i / 4);
  return svg + "</svg>";
}

std::string roc_plot(const Tables& t) {
  if (t.detectors.empty()) return {};
  const double side = 220, left = 36, top = 8;
  std::string svg = fmt::format(
      R"(<svg class="plot" xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {0:.0f} {1:.0f}" width="{0:.0f}" )"
      R"(height="{1:.0f}" role="img"><title>The screener's ROC curve against the policy alone's failures</title>)"
      R"(<rect class="frame" x="{2:.0f}" y="{3:.0f}" width="{4:.0f}" height="{4:.0f}"/>)"
      R"(<line class="grid" x1="{2:.0f}" y1="{5:.0f}" x2="{6:.0f}" y2="{3:.0f}"/>)"
      R"(<text class="tick" x="{2:.0f}" y="{7:.0f}">false positive rate</text>)"
      R"(<text class="tick" x="2" y="{3:.0f}">TPR</text>)",
      left + side + 150, top + side + 30, left, top, side, top + side, left + side, top + side + 22);
  for (std::size_t i = 0; i < t.detectors.size(); ++i) {
    const DetectorFigures& d = t.detectors[i];
    std::string points;
    for (const auto& p : d.roc) points += fmt::format("{:.1f},{:.1f} ", left + p.fpr * side, top + (1 - p.tpr) * side);
    svg += fmt::format(R"(<polyline class="roc a{}" points="{}"/><text class="tick" x="{:.0f}" y="{:.0f}">{} AUC )"
                       R"({}</text>)",
                       i % 8, points, left + side + 8, top + 14 + 16 * static_cast<double>(i),
                       html_escape(std::string(to_string(d.arm))),
                       d.auc ? fmt::format("{:.3f}", *d.auc) : std::string("—"));
  }
  return svg + "</svg>";
}

/// The share of each arm's episodes with 0, 1, 2 and 3 or more judge calls.
std::string judge_plot(const Tables& t, const std::vector<Drawn>& drawn) {
  const double left = 110, plot_w = 400, row = 22, top = 8;
  const double h = top + row * static_cast<double>(t.arms.size()) + 24;
  std::string svg = fmt::format(
      R"(<svg class="plot" xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {0:.0f} {1:.0f}" width="{0:.0f}" )"
      R"(height="{1:.0f}" role="img"><title>Judge calls per episode: 0, 1, 2, 3 or more</title>)",
      left + plot_w + 20, h);
  for (std::size_t a = 0; a < t.arms.size(); ++a) {
    std::array<int, 4> bins{};
    int n = 0;
    for (const auto& d : drawn)
      if (d.line->line.arm == t.arms[a].arm) {
        ++bins[static_cast<std::size_t>(std::clamp(d.line->line.judge_calls, 0, 3))];
        ++n;
      }
    const double y = top + row * static_cast<double>(a);
    svg += fmt::format(R"(<text class="lane" x="2" y="{:.0f}">{}</text>)", y + 14,
                       html_escape(std::string(to_string(t.arms[a].arm))));
    double x = left;
    for (std::size_t b = 0; b < bins.size(); ++b) {
      const double w = n > 0 ? plot_w * bins[b] / n : 0;
      svg += fmt::format(R"(<rect class="calls c{}" x="{:.1f}" y="{:.0f}" width="{:.1f}" height="16"><title>{}{} )"
                         R"(judge call(s): {} of {} episodes</title></rect>)",
                         b, x, y + 2, w, b, b == 3 ? " or more" : "", bins[b], n);
      x += w;
    }
  }
  return svg +
         fmt::format(R"(<text class="tick" x="{:.0f}" y="{:.0f}">0 · 1 · 2 · 3+ calls, share of episodes</text>)", left,
                     top + row * static_cast<double>(t.arms.size()) + 16) +
         "</svg>";
}

std::string episode_html(const Drawn& d) {
  const ResultLine& l = d.line->line;
  std::string out = fmt::format(
      R"(<details class="ep" id="{0}" data-id="{0}" data-episode="{5}" data-task="{1}" data-arm="{2}" )"
      R"(data-outcome="{3}" data-paired="{4}"><summary><span class="who">{5} <b>{2}</b></span> <span class="{3}">{3}</span> )"
      R"({6:.1f} s · {7} judge call(s) · {8} repair(s) · {9} tokens · {10}{11}</summary><div class="box" )"
      R"(id="d-{0}"></div>)",
      d.id, html_escape(l.task), html_escape(std::string(to_string(l.arm))), l.success ? "success" : "failed", d.paired,
      html_escape(l.id().name()), l.wall_s, l.judge_calls, l.interventions, l.tokens.total(), html_escape(l.end),
      (d.paired.empty() ? std::string() : " · " + d.paired) +
          (d.video.empty()
               ? std::string()
               : " · <a class=\"video\" href=\"" + html_escape(d.video) + "\">" + html_escape(d.video_label) + "</a>"));
  // The detail is text until opened: the browser parses nothing of it at load.
  std::string detail;
  if (d.svg.empty()) {
    detail = "<p class=\"problem\">" + html_escape(d.problem) + "</p>";
  } else {
    detail = d.svg;
    if (!d.decisions.empty()) {
      detail += "<ol class=\"decisions\">";
      for (std::size_t i = 0; i < d.decisions.size(); ++i) {
        const TraceEvent& e = d.decisions[i];
        std::string what = html_escape(excerpt(e.detail, 600));
        if (e.kind == EventKind::judge_call)
          what = fmt::format("{} chunks {}–{}, attempt {}{}", e.in_repair ? "in the repair, on" : "shown",
                             e.chunk_first, e.chunk_last, e.attempt,
                             e.detail.empty() ? std::string() : ": " + html_escape(excerpt(e.detail, 300)));
        detail += fmt::format("<li><span class=\"t\">{:.2f} s</span> <b>{}</b> {}", to_seconds(e.start),
                              to_string(e.kind), what);
        if (const auto m = d.montages.find(i); m != d.montages.end())
          detail += "<br><a href=\"" + html_escape(m->second.second) +
                    "\"><img class=\"montage\" alt=\"the montage the judge was shown\" src=\"" + m->second.first +
                    "\"></a>";
        detail += "</li>";
      }
      detail += "</ol>";
    }
  }
  detail += fmt::format("<p class=\"note\">{} steps, end: {} ({}); trace: {}</p>", l.steps, html_escape(l.end),
                        html_escape(excerpt(l.end_detail, 300)), html_escape(l.trace.empty() ? "none" : l.trace));
  return out + "<script type=\"text/html\" id=\"t-" + d.id + "\">" + detail + "</script></details>\n";
}

constexpr const char* style = R"(
body{font:14px/1.45 system-ui,-apple-system,"Segoe UI",sans-serif;margin:24px auto;max-width:1180px;color:#1d232b;padding:0 12px}
h1{font-size:22px;margin:0 0 4px}h2{font-size:17px;margin:28px 0 8px;border-bottom:1px solid #d6dbe1;padding-bottom:4px}
.meta,.note{color:#5a6470;font-size:12.5px}.problem{color:#9b1c1c}nav a{margin-right:14px}
figure.table{margin:14px 0;overflow-x:auto}figcaption{font-weight:600;margin-bottom:4px}
table{border-collapse:collapse;font-variant-numeric:tabular-nums}th,td{padding:3px 9px;border-bottom:1px solid #e6e9ed;text-align:right;white-space:nowrap}
th[scope=row],thead th:first-child{text-align:left}thead th{background:#f3f5f7}
.plots{display:flex;flex-wrap:wrap;gap:18px}.plot text,.timeline text{font-size:11px;fill:#3c4650}
.grid{stroke:#e1e5ea}.chance{stroke:#c0392b;stroke-dasharray:4 3}.frame{fill:none;stroke:#9aa4ae}.whisker{stroke:#1d232b;stroke-width:1.5}.median{stroke:#1d232b;stroke-width:2}
.a0{fill:#4e79a7;stroke:#4e79a7}.a1{fill:#f28e2b;stroke:#f28e2b}.a2{fill:#59a14f;stroke:#59a14f}.a3{fill:#e15759;stroke:#e15759}
.a4{fill:#76b7b2;stroke:#76b7b2}.a5{fill:#edc948;stroke:#edc948}.a6{fill:#b07aa1;stroke:#b07aa1}.a7{fill:#9c755f;stroke:#9c755f}
polyline.roc{fill:none;stroke-width:2}.dot.ok{fill:#59a14f}.dot.fail{fill:#e15759}
.calls.c0{fill:#d9dee4}.calls.c1{fill:#9ecae1}.calls.c2{fill:#4292c6}.calls.c3{fill:#08519c}
.filters{display:flex;gap:12px;align-items:center;flex-wrap:wrap;margin:8px 0}
details.ep{border-bottom:1px solid #e6e9ed;padding:3px 0}details.ep summary{cursor:pointer}
.success{color:#2e7d32;font-weight:600}.failed{color:#b71c1c;font-weight:600}.box{overflow-x:auto;padding:6px 0}
.lane-rule{stroke:#eef0f3}.ev{fill:#8796a5}.k-execution{fill:#4e79a7}.k-execution.in-repair{fill:#76b7b2}
.k-inference{fill:#b7c7d8}.k-lead_pause{fill:#f28e2b}.k-repair_pause{fill:#c9ced4}.k-seam_wait{fill:#edc948}
.k-screening{fill:#59a14f}.k-screening.flagged{fill:#e15759}.k-flag{fill:#e15759}.k-window_checked{fill:#3b7a36}
.k-screener_failure,.k-judge_failure,.k-plan_rejected,.k-policy_failure,.k-env_failure{fill:#9b1c1c}
.k-judge_call{fill:#b07aa1}.k-judge_call.speculative{fill:#d4b9cc}.k-verdict{fill:#6b3b62}.k-expectation{fill:#9c755f}
.k-repair_segment{fill:#76b7b2}.k-review_call{fill:#b07aa1}.k-http_attempt{fill:#aab4be}.k-episode_end{fill:#1d232b}
.ev.cancelled{opacity:.45}img.montage{max-width:min(100%,560px);margin:4px 0;border:1px solid #d6dbe1}.decisions{font-size:12.5px;margin:6px 0 0;padding-left:22px}.decisions .t{color:#5a6470}
)";

constexpr const char* script = R"(
(function(){
  var errors=0;
  window.addEventListener('error',function(){errors++;document.body.dataset.errors=errors;});
  function fill(id){var box=document.getElementById('d-'+id);if(!box||box.dataset.filled)return;
    box.innerHTML=document.getElementById('t-'+id).textContent;box.dataset.filled='1';}
  document.querySelectorAll('details.ep').forEach(function(d){
    d.addEventListener('toggle',function(){if(d.open)fill(d.dataset.id);});});
  var selects=document.querySelectorAll('select[data-filter]');
  function apply(){var shown=0;document.querySelectorAll('details.ep').forEach(function(d){
      var ok=true;selects.forEach(function(s){if(s.value&&d.dataset[s.dataset.filter]!==s.value)ok=false;});
      d.hidden=!ok;if(ok)shown++;});document.getElementById('shown').textContent=shown;}
  selects.forEach(function(s){s.addEventListener('change',apply);});
  document.addEventListener('click',function(e){var a=e.target.closest('[data-set-task],[data-set-arm]');if(!a)return;
    selects.forEach(function(s){if(s.dataset.filter==='task')s.value=a.dataset.setTask||'';
      if(s.dataset.filter==='arm')s.value=a.dataset.setArm||'';});apply();});
  // #e12 opens (and shows) episode e12; #open=e12,e40 opens those; #expand-all draws every one.
  // #filter=arm:spotter,outcome:failed sets the filters (a link to a selection).
  var hash=location.hash.slice(1);try{hash=decodeURIComponent(hash);}catch(e){}
  var ids=hash.indexOf('open=')===0?hash.slice(5).split(','):[hash];
  if(hash.indexOf('filter=')===0)hash.slice(7).split(',').forEach(function(pair){var kv=pair.split(':');
    selects.forEach(function(s){if(s.dataset.filter===kv[0])s.value=kv.slice(1).join(':');});});
  ids.forEach(function(id){var d=id&&document.getElementById(id);if(d&&d.matches('details.ep')){d.open=true;fill(id);}});
  if(hash==='expand-all')document.querySelectorAll('details.ep').forEach(function(d){d.open=true;fill(d.dataset.id);});
  apply();document.body.dataset.errors=errors;document.body.dataset.ready='1';
  document.body.dataset.readyMs=Math.round(performance.now());  // since navigation began: what a reader waits
})();
)";

std::string select_html(const char* filter, const char* label, const std::vector<std::string>& values) {
  std::string out = fmt::format(R"(<label>{} <select data-filter="{}"><option value="">any</option>)", label, filter);
  for (const auto& v : values) out += "<option>" + html_escape(v) + "</option>";
  return out + "</select></label>";
}

}  // namespace

result<int> write_judge_video(const std::string& stem, const std::vector<TraceEvent>& events, const std::string& path) {
  struct Still {
    Image montage;
    std::string caption;
  };
  std::vector<Still> stills;
  int calls = 0, width = 0, height = 0;
  for (std::size_t i = 0; i < events.size(); ++i) {
    if (events[i].kind != EventKind::judge_call) continue;
    ++calls;
    auto jpeg = io::read_text(fmt::format("{}.judge-{}.jpg", stem, calls), 8u << 20);
    if (!jpeg) continue;
    Image montage = decode_jpeg(*jpeg);
    if (montage.empty()) continue;  // cut short (a run killed while writing it): missing, as the report shows it
    std::string caption = fmt::format("judge {} at {:.1f} s", calls, to_seconds(events[i].start));
    for (std::size_t j = i + 1; j < events.size() && events[j].kind != EventKind::judge_call; ++j)
      if (events[j].kind == EventKind::verdict) {
        caption += ": " + events[j].detail;
        break;
      }
    width = std::max(width, montage.width);
    height = std::max(height, montage.height);
    stills.push_back({std::move(montage), std::move(caption)});
  }
  if (stills.empty()) return 0;
  width = std::max(16, (width + 1) / 2 * 2), height = std::max(16, (height + 1) / 2 * 2);  // H.264 wants even sizes
  auto writer = VideoWriter::open(path, width, caption_px(width) + height, 2);
  if (!writer) return unexpected{writer.error()};
  for (const auto& still : stills) {
    const Image frame = caption_frame(still.montage, width, height, still.caption);
    for (int k = 0; k < 4; ++k)  // 2 s at 2 frames a second
      if (auto added = (*writer)->add(frame); !added) return unexpected{added.error()};
  }
  if (auto done = (*writer)->finish(); !done) return unexpected{done.error()};
  return static_cast<int>(stills.size());
}

result<Report> make_report(const std::vector<std::string>& results_paths, const ReportOptions& options) {
  Report report;
  auto lines = merge_located(results_paths, options.lenient ? &report.skipped : nullptr);
  if (!lines) return unexpected{lines.error()};
  if (lines->empty()) return fail(errc::invalid_input, "no result lines to report");
  std::sort(lines->begin(), lines->end(), [](const LocatedLine& a, const LocatedLine& b) {
    return std::tie(a.line.task, a.line.seed, a.line.episode, a.line.arm) <
           std::tie(b.line.task, b.line.seed, b.line.episode, b.line.arm);
  });
  const Tables tables = make_tables(*lines, task_family, task_families());
  std::map<std::string, std::string> problem_of;  // "TASK:SEED:EPISODE arm" -> why its trace is not drawn
  for (const auto& p : tables.trace_problems)
    problem_of[p.episode] += (problem_of[p.episode].empty() ? "" : "; ") + p.what;
  std::map<std::string, bool> alone_won;
  for (const auto& l : *lines)
    if (l.line.arm == Arm::alone && !l.line.infra_failure) alone_won[l.line.id().name()] = l.line.success;

  // A file of the run, as the report links it: relative to where the report is written.
  const auto link_to = [&](const std::string& path) {
    std::error_code ec;
    const auto relative = options.links_from.empty() ? std::filesystem::path(path)
                                                     : std::filesystem::relative(path, options.links_from, ec);
    return (ec ? std::filesystem::path(path) : relative).generic_string();
  };
  std::vector<Drawn> drawn;
  std::set<std::string> tasks, arms;
  for (const auto& l : *lines) {
    if (l.line.infra_failure) continue;
    Drawn d;
    d.id = fmt::format("e{}", drawn.size());
    d.line = &l;
    tasks.insert(l.line.task);
    arms.insert(std::string(to_string(l.line.arm)));
    if (const auto it = alone_won.find(l.line.id().name()); it != alone_won.end() && l.line.interventions > 0) {
      if (l.line.success && !it->second) d.paired = "rescued";
      if (!l.line.success && it->second) d.paired = "lost";
    }
    const std::string key = l.line.id().name() + " " + std::string(to_string(l.line.arm));
    if (!l.line.video.empty()) d.video = link_to((std::filesystem::path(l.directory) / l.line.video).string());
    if (l.line.trace.empty()) {
      d.problem = "no trace was written for this episode";
    } else if (const auto p = problem_of.find(key); p != problem_of.end()) {
      d.problem = "not drawn: " + p->second;
      report.problems.push_back(key + ": " + p->second);
    } else if (auto events = read_trace((std::filesystem::path(l.directory) / l.line.trace).string()); !events) {
      d.problem = "not drawn: " + events.error().message;
      report.problems.push_back(key + ": " + events.error().message);
    } else {
      d.svg = timeline_svg(*events);
      ++report.timelines;
      const std::string stem = (std::filesystem::path(l.directory) / l.line.trace).replace_extension().string();
      if (options.videos && d.video.empty()) {
        const std::string name =
            fmt::format("videos/{}_{}_{}_{}_{}.judge.mp4", l.line.task, l.line.seed, l.line.episode,
                        to_string(l.line.arm), l.line.success ? "success" : "failure");
        const auto path = std::filesystem::path(l.directory) / name;
        std::error_code ignored;  // (a directory that cannot be made fails the open, which says so)
        std::filesystem::create_directories(path.parent_path(), ignored);
        auto written = write_judge_video(stem, *events, path.string());
        if (!written)  // the episode is listed all the same; the report says why it has no video
          report.problems.push_back(key + ": no video: " + written.error().message);
        else if (*written > 0) {
          d.video = link_to(path.string());
          d.video_label = "the judge's montages";
          ++report.videos;
        }
      }
      int calls = 0;
      for (const auto& e : *events) {
        if (e.kind == EventKind::judge_call) {
          ++calls;  // the N-th call was shown TRACE.judge-N.jpg (when the run kept it)
          const std::string montage = fmt::format("{}.judge-{}.jpg", stem, calls);
          if (options.images)
            if (auto jpeg = io::read_text(montage, 8u << 20))
              if (std::string small = thumbnail(*jpeg); !small.empty()) {
                d.montages[d.decisions.size()] = {std::move(small), link_to(montage)};
                ++report.montages;
              }
        }
        if (e.kind == EventKind::judge_call || e.kind == EventKind::verdict || e.kind == EventKind::expectation ||
            e.kind == EventKind::plan_rejected || e.kind == EventKind::judge_failure ||
            e.kind == EventKind::repair_segment || e.kind == EventKind::repair_suppressed)
          d.decisions.push_back(e);
      }
    }
    drawn.push_back(std::move(d));
  }
  report.episodes = drawn.size();

  // The experiments beside the results (spotter experiment), before the page is written: their problems are listed.
  const std::string experiments = experiments_html(results_paths, report.problems);
  std::string& h = report.html;
  h = "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><meta name=\"viewport\" "
      "content=\"width=device-width,initial-scale=1\"><title>" +
      html_escape(options.title) + "</title><style>" + style + "</style></head><body>\n";
  std::set<std::string> configs;
  for (const auto& l : *lines) configs.insert(l.line.config);
  h += "<h1>" + html_escape(options.title) + "</h1>\n";
  h += fmt::format(
      "<p class=\"meta\">{} result lines of config {} from {}; {} timelines drawn; made by spotter {}</p>\n",
      lines->size(), html_escape(*configs.begin()), html_escape(fmt::format("{}", fmt::join(results_paths, ", "))),
      report.timelines, version_string);
  if (!report.skipped.empty()) {
    h += "<div class=\"problem\"><p>Malformed result lines, skipped (--lenient):</p><ul>";
    for (const auto& s : report.skipped) h += "<li>" + html_escape(s) + "</li>";
    h += "</ul></div>\n";
  }
  if (!report.problems.empty()) {
    h += fmt::format(
        "<div class=\"problem\"><p>{} problem(s): traces that disagree with their result lines or cannot be read "
        "(not drawn), videos that could not be written, experiment files that cannot be read:</p><ul>",
        report.problems.size());
    for (const auto& p : report.problems) h += "<li>" + html_escape(p) + "</li>";
    h += "</ul></div>\n";
  }
  h += "<nav><a href=\"#tables\">Tables</a><a href=\"#plots\">Plots</a>" +
       std::string(experiments.empty() ? "" : "<a href=\"#experiments\">Experiments</a>") +
       "<a href=\"#episodes\">Episodes</a></nav>\n";
  h += "<h2 id=\"tables\">Tables</h2>\n";
  for (const auto& g : table_grids(tables)) h += table_html(g);
  h += "<h2 id=\"plots\">Plots</h2>\n<div class=\"plots\">" + success_plot(tables) + time_plot(tables, drawn) +
       roc_plot(tables) + judge_plot(tables, drawn) + "</div>\n";
  h += experiments;
  h += "<h2 id=\"episodes\">Episodes</h2>\n<div class=\"filters\">" +
       select_html("task", "task", {tasks.begin(), tasks.end()}) +
       select_html("arm", "arm", {arms.begin(), arms.end()}) +
       select_html("outcome", "outcome", {"success", "failed"}) +
       select_html("paired", "against the policy alone", {"rescued", "lost"}) +
       fmt::format("<span><span id=\"shown\">{}</span> of {} shown</span></div>\n", drawn.size(), drawn.size());
  h += "<p class=\"note\">Open an episode for its timeline (lanes: the policy's inferences, executions and pauses; "
       "screenings, flagged in red; judge calls and verdicts; repair segments and reviews; the episode's end) and "
       "what the judge was shown (the montage a VLM reads, where the run kept it) and decided. Hover an element for "
       "what it was.</p>\n<div id=\"episode-list\">\n";
  for (const auto& d : drawn) h += episode_html(d);
  h += "</div>\n<script>" + std::string(script) + "</script>\n</body></html>\n";
  return report;
}

}  // namespace spotter::eval
