// libFuzzer target: any bytes as a judge reply. Nothing may crash, and an accepted plan obeys the caps.
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <string_view>

#include "spotter/primitives/plan_parse.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  static const spotter::PlanRules rules = [] {
    spotter::PlanRules r;
    r.cameras = {{"left", 256, 256}, {"wrist", 128, 128}};
    r.workspace = Eigen::AlignedBox3d(Eigen::Vector3d(-0.5, -0.6, 0.0), Eigen::Vector3d(1.0, 0.6, 1.2));
    return r;
  }();
  const std::string_view reply(reinterpret_cast<const char*>(data), size);
  for (auto mode : {spotter::JudgeMode::decision, spotter::JudgeMode::verification}) {
    auto decision = spotter::parse_decision(reply, mode, rules);
    if (!decision || decision->verdict != spotter::Verdict::intervene) continue;
    const auto& steps = decision->plan.steps;
    if (steps.empty() || static_cast<int>(steps.size()) > rules.max_steps) std::abort();
    for (const auto& step : steps)
      if (const auto* lift = std::get_if<spotter::Lift>(&step.op))
        if (!(lift->height_m > 0 && lift->height_m <= rules.max_lift_m)) std::abort();
  }
  (void)spotter::parse_review(reply, rules);
  return 0;
}
