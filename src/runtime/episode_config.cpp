// The configuration check, out of line (it formats messages; users' headers stay free of fmt).
#include "spotter/runtime/episode_config.hpp"

#include <fmt/format.h>

namespace spotter {

result<void> validate(const EpisodeConfig& c) {
  auto bad = [](std::string what) { return fail(errc::invalid_input, "episode config: " + std::move(what)); };
  if (c.step_budget <= 0) return bad(fmt::format("step_budget must be > 0 (got {})", c.step_budget));
  if (c.chunk_steps <= 0) return bad(fmt::format("chunk_steps must be > 0 (got {})", c.chunk_steps));
  if (c.lead_limit_chunks < 1 || c.lead_limit_chunks > 1024)
    return bad(fmt::format("lead_limit_chunks must be in 1..1024 (got {})", c.lead_limit_chunks));
  if (c.screening_period_chunks < 1)
    return bad(fmt::format("screening_period_chunks must be >= 1 (got {})", c.screening_period_chunks));
  if (c.screening.risk_threshold < 0 || c.screening.risk_threshold > 10)
    return bad(fmt::format("screening.risk_threshold must be in 0..10 (got {})", c.screening.risk_threshold));
  if (!(c.screening.empty_grasp_mm >= 0)) return bad("screening.empty_grasp_mm must be >= 0");
  if (c.repair.max_interventions < 0 || c.repair.max_segments < 1 || c.repair.max_primitives < 1)
    return bad("repair budgets: max_interventions >= 0, max_segments >= 1 and max_primitives >= 1");
  if (c.judge_retry.max_attempts < 1)
    return bad(fmt::format("judge_retry.max_attempts must be >= 1 (got {})", c.judge_retry.max_attempts));
  if (const OverlapOptions& o = c.overlap; o.enabled) {
    if (o.observe_before_end_steps < 0)
      return bad(fmt::format("overlap.observe_before_end_steps must be >= 0 (got {})", o.observe_before_end_steps));
    if (o.blend_steps < 1) return bad(fmt::format("overlap.blend_steps must be >= 1 (got {})", o.blend_steps));
    if (o.max_wait_steps < 0) return bad(fmt::format("overlap.max_wait_steps must be >= 0 (got {})", o.max_wait_steps));
    if (o.max_discards < 1) return bad(fmt::format("overlap.max_discards must be >= 1 (got {})", o.max_discards));
  }
  return ok();
}

}  // namespace spotter
