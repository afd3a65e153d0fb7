#pragma once
// Per-episode figures derived from the trace alone.
#include <algorithm>
#include <cstdint>
#include <vector>

#include "spotter/core/trace.hpp"

namespace spotter {

struct TraceSummary {
  double wall_s = 0;                // episode time as run (asynchronous supervision)
  double policy_busy_s = 0;         // inference + execution of policy chunks outside repairs (an overlapped
                                    // inference: only the seam wait it left)
  double lead_pause_s = 0;          // the policy waited at the lead limit
  double repair_pause_s = 0;        // the policy was parked for repairs (segments, reviews, act screening)
  double supervision_s = 0;         // screener + judge time outside repairs
  double sync_equivalent_s = 0;     // as if every check had blocked execution
  double hidden_supervision_s = 0;  // supervision time the overlap hid: sync - wall
  int policy_chunks = 0;
  int act_chunks = 0;
  int screen_calls = 0;
  int flags = 0;
  int judge_calls = 0;     // decision and verification calls (first attempts)
  int judge_attempts = 0;  // including retries
  int review_calls = 0;
  int repairs = 0;
  int screener_failures = 0;
  int judge_failures = 0;
  int plans_rejected = 0;
  int cancelled_calls = 0;  // screener and judge calls cancelled in flight (the episode ended or was cancelled);
                            // their time so far is counted above, like any call's
  Usage tokens;             // every HTTP attempt's when the trace has them (failed and retried ones), else the calls'
  int http_attempts = 0;    // attempts to model servers (when the backends record them)
  int http_failures = 0;    // of which failed
  std::int64_t stale_steps_total = 0;  // steps executed beyond the judged window when verdicts arrived
  std::int64_t stale_steps_max = 0;
  int max_lead = 0;                 // largest i - j when a chunk started
  int inferences = 0;               // policy inferences (repairs' act steps included)
  double inference_s = 0;           // their time: round trips for a policy server
  int server_timed = 0;             // inferences whose server reported its own time
  double inference_server_s = 0;    // that time, summed
  int overlapped_inferences = 0;    // asked for while the previous chunk executed (their time is hidden by it)
  double seam_wait_s = 0;           // the robot stood at a seam waiting for an overlapped reply
  int chunks_discarded = 0;         // overlapped replies too late for their frozen prefix
  int speculative_calls = 0;        // judge calls made on a first flag (speculative_judge), first attempts
  int speculative_used = 0;         // of which the next check flagged too: the verdict was used
  double speculative_wasted_s = 0;  // judge time of the cancelled ones (their tokens are in `tokens`)
  Usage speculative_wasted_tokens;  // what the cancelled ones cost, where the judge reported it
};

/// From a trace's events (a Trace's, or a trace file's read back).
inline TraceSummary summarize(const std::vector<TraceEvent>& events) {
  TraceSummary s;
  duration lead{}, repair{}, supervision{}, busy{}, last{};
  Usage call_tokens, attempt_tokens;
  bool ended = false;
  for (const TraceEvent& e : events) {
    if (e.kind == EventKind::http_attempt) {  // counted also after the end: a call in flight then was still paid for
      ++s.http_attempts;
      s.http_failures += e.failed ? 1 : 0;
      attempt_tokens += e.usage;
    }
    if (ended) continue;
    last = std::max({last, e.start, e.end});
    if (e.kind != EventKind::http_attempt) call_tokens += e.usage;
    switch (e.kind) {
      case EventKind::inference:
        ++s.inferences;
        s.inference_s += to_seconds(e.length());
        if (e.server_s >= 0) {
          ++s.server_timed;
          s.inference_server_s += e.server_s;
        }
        s.overlapped_inferences += e.overlapped ? 1 : 0;
        if (!e.in_repair) {
          if (!e.overlapped) busy += e.length();  // (beside an execution: its seam wait is counted below)
          s.max_lead = std::max(s.max_lead, e.lead);
        }
        break;
      case EventKind::seam_wait:
        busy += e.length();
        s.seam_wait_s += to_seconds(e.length());
        break;
      case EventKind::chunk_discarded:
        ++s.chunks_discarded;
        break;
      case EventKind::speculation:
        s.speculative_used += e.detail.rfind("used", 0) == 0 ? 1 : 0;
        break;
      case EventKind::execution:
        if (e.in_repair) {
          ++s.act_chunks;
        } else {
          busy += e.length();
          ++s.policy_chunks;
        }
        break;
      case EventKind::lead_pause:
        lead += e.length();
        break;
      case EventKind::repair_pause:
        repair += e.length();
        ++s.repairs;
        break;
      case EventKind::screening:
        ++s.screen_calls;
        s.cancelled_calls += e.cancelled ? 1 : 0;
        if (!e.in_repair) supervision += e.length();
        break;
      case EventKind::judge_call:
        s.speculative_calls += e.speculative && e.attempt == 1 ? 1 : 0;
        if (e.speculative && e.cancelled) {
          s.speculative_wasted_s += to_seconds(e.length());
          s.speculative_wasted_tokens += e.usage;
        }
        ++s.judge_attempts;
        s.cancelled_calls += e.cancelled ? 1 : 0;
        s.judge_calls += e.attempt == 1 ? 1 : 0;
        if (!e.in_repair) supervision += e.length();
        break;
      case EventKind::review_call:
        s.review_calls += e.attempt == 1 ? 1 : 0;
        s.cancelled_calls += e.cancelled ? 1 : 0;
        break;
      case EventKind::flag:
        ++s.flags;
        break;
      case EventKind::verdict:
        s.stale_steps_total += e.steps;
        s.stale_steps_max = std::max(s.stale_steps_max, e.steps);
        break;
      case EventKind::screener_failure:
        ++s.screener_failures;
        break;
      case EventKind::judge_failure:
        ++s.judge_failures;
        break;
      case EventKind::plan_rejected:
        ++s.plans_rejected;
        break;
      case EventKind::episode_end:
        last = e.start;
        break;
      default:
        break;
    }
    ended = ended || e.kind == EventKind::episode_end;
  }
  s.tokens = s.http_attempts > 0 ? attempt_tokens : call_tokens;
  s.wall_s = to_seconds(last);
  s.policy_busy_s = to_seconds(busy);
  s.lead_pause_s = to_seconds(lead);
  s.repair_pause_s = to_seconds(repair);
  s.supervision_s = to_seconds(supervision);
  s.sync_equivalent_s = to_seconds(last - lead + supervision);
  s.hidden_supervision_s = s.sync_equivalent_s - s.wall_s;
  return s;
}

inline TraceSummary summarize(const Trace& trace) { return summarize(trace.events()); }

}  // namespace spotter
