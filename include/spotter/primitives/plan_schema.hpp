#pragma once
// The one description of the primitive interface. From it come the JSON Schema of a plan step (for
// structured-output requests) and the interface text shown to the judge, so the prompt cannot drift from
// the validator (plan_parse.hpp), which checks the same fields with the same limits.
#include <fmt/format.h>

#include <string>
#include <string_view>
#include <vector>

#include "spotter/primitives/plan_rules.hpp"

namespace spotter {

enum class FieldKind {
  number,      // a finite number in [min, max] (exclusive min when min_exclusive)
  integer,     // a whole number in [min, max]
  choice,      // one of `choices`
  vector3,     // [x, y, z], finite, |v| <= max
  target,      // {"world_m": [x, y, z]} or {"camera": name, "pixel": [row, col], "dz_m": number}
  arm_motion,  // a target, or {"offset_m": [dx, dy, dz]}
};

struct FieldSpec {
  std::string_view name;
  FieldKind kind;
  bool required = true;
  double min = 0;
  double max = 0;
  bool min_exclusive = false;
  std::string_view unit;  // "m", "rad", "chunks", ""
  std::vector<std::string_view> choices;
  std::string_view doc;
};

struct OpSpec {
  std::string_view name;
  std::string_view doc;
  std::vector<FieldSpec> fields;
};

/// Every primitive, its fields and their limits under `rules`.
inline std::vector<OpSpec> primitive_specs(const PlanRules& rules) {
  const double max_chunk = 1e6;
  std::vector<OpSpec> specs{
      {"move_to",
       "move the end effector to a target point",
       {{"target",
         FieldKind::target,
         true,
         0,
         0,
         false,
         "",
         {},
         "{\"world_m\": [x, y, z]} in metres, or {\"camera\": name, \"pixel\": [row, col], \"dz_m\": offset} — one "
         "pixel of a camera image (row 0 at the top), lifted to 3-D with that pixel's depth, then raised by dz_m"}}},
      {"move_by",
       "translate the end effector by a displacement in the world frame",
       {{"offset_m", FieldKind::vector3, true, 0, rules.max_offset_m, false, "m", {}, ""}}},
      {"lift",
       "raise the end effector",
       {{"height_m", FieldKind::number, true, 0, rules.max_lift_m, true, "m", {}, ""}}},
      {"rotate_wrist",
       "rotate the wrist about the gripper's approach axis",
       {{"angle_rad", FieldKind::number, true, -rules.max_rotation_rad, rules.max_rotation_rad, false, "rad", {}, ""}}},
      {"set_gripper",
       "open or close the gripper",
       {{"command", FieldKind::choice, true, 0, 0, false, "", {"open", "close"}, ""}}},
      {"retreat",
       "return the arm (not the scene) to a recorded earlier pose; the fingers open first if they held something",
       {{"to",
         FieldKind::choice,
         true,
         0,
         0,
         false,
         "",
         {"takeover_pose", "pregrasp_anchor", "chunk"},
         "takeover_pose: where the repair began; pregrasp_anchor: before the last empty grasp; chunk: the pose at "
         "the start of the given chunk"},
        {"chunk", FieldKind::integer, false, 1, max_chunk, false, "", {}, "required with \"to\": \"chunk\""}}},
      {"move_both_arms",
       "move the two arms synchronously",
       {{"left",
         FieldKind::arm_motion,
         true,
         0,
         rules.max_offset_m,
         false,
         "",
         {},
         "a target as for move_to, or {\"offset_m\": [dx, dy, dz]}"},
        {"right", FieldKind::arm_motion, true, 0, rules.max_offset_m, false, "", {}, "as for left"}}},
      {"act",
       "let the policy run for some chunks (they are screened too)",
       {{"chunks",
         FieldKind::integer,
         true,
         1,
         static_cast<double>(rules.max_act_chunks_per_step),
         false,
         "chunks",
         {},
         ""}}},
      {"hand_back", "end the takeover; the policy resumes", {}},
  };
  if (rules.arms < 2) std::erase_if(specs, [](const OpSpec& op) { return op.name == "move_both_arms"; });
  return specs;
}

namespace detail {
inline std::string field_text(const FieldSpec& f) {
  std::string out = fmt::format("\"{}\"", f.name);
  switch (f.kind) {
    case FieldKind::number:
      out += fmt::format(": number in {}{:g}, {:g}]", f.min_exclusive ? "(" : "[", f.min, f.max);
      break;
    case FieldKind::integer:
      out += fmt::format(": integer in [{:g}, {:g}]", f.min, f.max);
      break;
    case FieldKind::choice: {
      std::string options;
      for (auto c : f.choices) options += (options.empty() ? "\"" : " | \"") + std::string(c) + "\"";
      out += ": " + options;
      break;
    }
    case FieldKind::vector3:
      out += fmt::format(": [dx, dy, dz], length at most {:g}", f.max);
      break;
    case FieldKind::target:
    case FieldKind::arm_motion:
      out += ": ";
      break;
  }
  if (!f.unit.empty()) out += fmt::format(" {}", f.unit);
  if (!f.doc.empty())
    out += (f.kind == FieldKind::target || f.kind == FieldKind::arm_motion ? "" : " — ") + std::string(f.doc);
  if (!f.required) out += " (optional)";
  return out;
}
}  // namespace detail

/// The primitive interface as text for the judge's briefing.
inline std::string primitive_interface_text(const PlanRules& rules) {
  std::string cameras;
  for (const auto& c : rules.cameras)
    cameras += fmt::format("{}{} ({}x{} px)", cameras.empty() ? "" : ", ", c.name, c.width, c.height);
  std::string out = fmt::format(
      "A plan is a JSON array of at most {} steps. Each step is an object with \"op\" and that op's fields; any "
      "step may add {}\"checkpoint\": true (stop after it for a review). Cameras: {}.\n",
      rules.max_steps, rules.arms > 1 ? fmt::format("\"arm\" (0..{}) and ", rules.arms - 1) : std::string(),
      cameras.empty() ? "none" : cameras);
  for (const auto& op : primitive_specs(rules)) {
    out += fmt::format("- {}: {}", op.name, op.doc);
    for (const auto& f : op.fields) out += "; " + detail::field_text(f);
    out += "\n";
  }
  out += fmt::format("Rules: act runs at most {} chunks per step and {} per plan", rules.max_act_chunks_per_step,
                     rules.max_act_chunks_per_plan);
  if (rules.forbid_leading_act) out += "; a plan may not start with act";
  out += "; hand_back, if present, is the last step.\n";
  return out;
}

/// The JSON Schema of one plan step (anyOf one object schema per op), for structured-output requests.
inline std::string step_json_schema(const PlanRules& rules) {
  auto vector3 = [](double max) {
    return fmt::format(
        R"({{"type":"array","items":{{"type":"number","minimum":{},"maximum":{}}},"minItems":3,"maxItems":3}})", -max,
        max);
  };
  std::string cameras;
  for (const auto& c : rules.cameras) cameras += fmt::format("{}\"{}\"", cameras.empty() ? "" : ",", c.name);
  const std::string world = R"({"type":"object","properties":{"world_m":)" + vector3(1e3) +
                            R"(},"required":["world_m"],"additionalProperties":false})";
  const std::string pixel = fmt::format(
      R"({{"type":"object","properties":{{"camera":{{"type":"string","enum":[{}]}},"pixel":{{"type":"array","items":{{"type":"integer","minimum":0}},"minItems":2,"maxItems":2}},"dz_m":{{"type":"number","minimum":{},"maximum":{}}}}},"required":["camera","pixel"],"additionalProperties":false}})",
      cameras, -rules.max_vertical_offset_m, rules.max_vertical_offset_m);
  std::string any_of;
  for (const auto& op : primitive_specs(rules)) {
    std::string properties = fmt::format(
        R"("op":{{"const":"{}"}},"arm":{{"type":"integer","minimum":0,"maximum":{}}},"checkpoint":{{"type":"boolean"}})",
        op.name, rules.arms - 1);
    std::string required = R"("op")";
    for (const auto& f : op.fields) {
      std::string schema;
      switch (f.kind) {
        case FieldKind::number:
          schema = fmt::format(R"({{"type":"number",{}:{},"maximum":{}}})",
                               f.min_exclusive ? "\"exclusiveMinimum\"" : "\"minimum\"", f.min, f.max);
          break;
        case FieldKind::integer:
          schema = fmt::format(R"({{"type":"integer","minimum":{},"maximum":{}}})", f.min, f.max);
          break;
        case FieldKind::choice: {
          std::string options;
          for (auto c : f.choices) options += fmt::format("{}\"{}\"", options.empty() ? "" : ",", c);
          schema = fmt::format(R"({{"type":"string","enum":[{}]}})", options);
          break;
        }
        case FieldKind::vector3:
          schema = vector3(f.max);
          break;
        case FieldKind::target:
          schema = "{\"anyOf\":[" + world + "," + pixel + "]}";
          break;
        case FieldKind::arm_motion:
          schema = "{\"anyOf\":[" + world + "," + pixel + R"(,{"type":"object","properties":{"offset_m":)" +
                   vector3(f.max) + R"(},"required":["offset_m"],"additionalProperties":false}]})";
          break;
      }
      properties += fmt::format(",\"{}\":{}", f.name, schema);
      if (f.required) required += fmt::format(",\"{}\"", f.name);
    }
    any_of += fmt::format(R"({}{{"type":"object","properties":{{{}}},"required":[{}],"additionalProperties":false}})",
                          any_of.empty() ? "" : ",", properties, required);
  }
  return "{\"anyOf\":[" + any_of + "]}";
}

}  // namespace spotter
