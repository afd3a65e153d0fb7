#pragma once
// `spotter report`: one self-contained HTML file from result lines and their traces (no network, no external
// scripts, styles or fonts): the tables (tables.hpp) with links into the episodes, plots as inline SVG (success per
// arm and family with Wilson intervals, time per episode, the detector's ROC curves, judge calls), and every
// episode with filters (task, arm, outcome, rescued / lost) and its timeline drawn from its trace (every event, one
// SVG element each, the paper's Figure 3(c)), with what the judge decided. An episode's timeline is kept as text
// in the file and drawn when it is opened, so a large run opens fast; a trace that does not agree with its result
// line is named, never drawn.
#include <cstddef>
#include <string>
#include <vector>

#include "spotter/core/error.hpp"
#include "spotter/core/trace.hpp"

namespace spotter::eval {

struct ReportOptions {
  bool lenient = false;  // skip malformed result lines (each named in the report) instead of refusing the files
  std::string title = "spotter report";
  bool images = true;      // inline the montages the judge was shown (TRACE.judge-N.jpg, kept by spotter run)
  bool videos = false;     // for an episode without a video whose run kept its montages, write one of them
                           // (RESULTS_DIR/videos/TASK_SEED_EPISODE_ARM_OUTCOME.judge.mp4) and link it
  std::string links_from;  // the directory the file is written to: videos are linked relative to it (empty: as
                           // their results directory names them)
};

struct Report {
  std::string html;
  std::size_t episodes = 0;           // (episode, arm) pairs listed
  std::size_t timelines = 0;          // drawn from their traces
  std::size_t montages = 0;           // inlined
  std::size_t videos = 0;             // written from kept montages (ReportOptions::videos)
  std::vector<std::string> skipped;   // malformed lines (lenient), "FILE:LINE: what"
  std::vector<std::string> problems;  // traces not drawn, and why
};

/// The report of any number of results files (shards merge, as in `spotter summary`).
result<Report> make_report(const std::vector<std::string>& results_paths, const ReportOptions& options = {});

/// One trace's timeline as SVG: lanes policy, screener, judge, repair and events; every event is one element with
/// class "ev" and data-kind = its kind, and a title that says what it was.
std::string timeline_svg(const std::vector<TraceEvent>& events);

/// The montages a run kept beside a trace (STEM.judge-N.jpg), one after the other, each held 2 s under a caption
/// that says which call it was and what the judge answered: the judge's view of an episode no camera filmed. The
/// number of montages written (0: none was kept, and no file is written).
result<int> write_judge_video(const std::string& stem, const std::vector<TraceEvent>& events, const std::string& path);

/// Escapes text for HTML and SVG (& < > " ').
std::string html_escape(std::string_view text);

}  // namespace spotter::eval
