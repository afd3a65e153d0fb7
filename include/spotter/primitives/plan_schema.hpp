#pragma once
// The one description of the primitive interface. From it come the validator and the parser of plan steps
// (plan_parse.hpp), the normalized JSON a plan is written back as, the JSON Schema of a step (for structured-
// output requests) and the interface text shown to the judge — so none of them can drift from the others.
// Each field says its kind, its limits, and how it is read from and written into its primitive.
#include <fmt/format.h>

#include <Eigen/Core>
#include <algorithm>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <variant>
#include <vector>

#include "spotter/core/plan.hpp"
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
template <>
struct enum_names<FieldKind> {
  static constexpr std::array<std::string_view, 6> names{"number",  "integer", "choice",
                                                         "vector3", "target",  "arm_motion"};
};
static_assert(names_every_enumerator(FieldKind::arm_motion));

using Target = std::variant<Eigen::Vector3d, PixelTarget>;

/// A field's value once read, by kind: number, integer, choice (its text), vector3, target, arm motion.
using FieldValue = std::variant<double, int, std::string_view, Eigen::Vector3d, Target, ArmMotion>;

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
  void (*store)(Primitive&, const FieldValue&) = nullptr;         // the value into its primitive
  std::optional<FieldValue> (*load)(const Primitive&) = nullptr;  // and back (nullopt: not written)
};

struct OpSpec {
  std::size_t index;  // in the Primitive variant and op_names
  std::string_view doc;
  std::vector<FieldSpec> fields;
  /// A rule across fields, checked after they were read: a message, or empty.
  std::string (*check)(const Primitive&, const std::vector<std::string_view>& present) = nullptr;

  std::string_view name() const noexcept { return op_names[index]; }
};

namespace detail {
template <class P>
P& as(Primitive& p) {
  if (!std::holds_alternative<P>(p)) p = P{};
  return std::get<P>(p);
}
template <std::size_t... I>
Primitive make_primitive_at(std::size_t index, std::index_sequence<I...>) {
  Primitive out;
  ((index == I ? (out.emplace<I>(), 0) : 0), ...);
  return out;
}
}  // namespace detail

/// A default primitive of the variant's alternative `index`.
inline Primitive make_primitive(std::size_t index) {
  return detail::make_primitive_at(index, std::make_index_sequence<std::variant_size_v<Primitive>>{});
}

/// Every primitive, its fields and their limits under `rules` (move_both_arms only with two arms).
inline std::vector<OpSpec> primitive_specs(const PlanRules& rules) {
  using detail::as;
  const std::vector<std::string_view> retreat_choices(enum_names<RetreatTarget>::names.begin(),
                                                      enum_names<RetreatTarget>::names.end());
  const std::vector<std::string_view> gripper_choices(enum_names<GripperCommand>::names.begin(),
                                                      enum_names<GripperCommand>::names.end());
  constexpr std::string_view target_doc =
      "{\"world_m\": [x, y, z]} in metres, or {\"camera\": name, \"pixel\": [row, col], \"dz_m\": offset} — one "
      "pixel of a camera image (row 0 at the top), lifted to 3-D with that pixel's depth, then raised by dz_m";
  std::vector<OpSpec> specs{
      {0,
       "move the end effector to a target point",
       {{"target",
         FieldKind::target,
         true,
         0,
         0,
         false,
         "",
         {},
         target_doc,
         [](Primitive& p, const FieldValue& v) { as<MoveTo>(p).target = std::get<Target>(v); },
         [](const Primitive& p) -> std::optional<FieldValue> { return std::get<MoveTo>(p).target; }}}},
      {1,
       "translate the end effector by a displacement in the world frame",
       {{"offset_m",
         FieldKind::vector3,
         true,
         0,
         rules.max_offset_m,
         false,
         "m",
         {},
         "",
         [](Primitive& p, const FieldValue& v) { as<MoveBy>(p).offset_m = std::get<Eigen::Vector3d>(v); },
         [](const Primitive& p) -> std::optional<FieldValue> { return std::get<MoveBy>(p).offset_m; }}}},
      {2,
       "raise the end effector",
       {{"height_m",
         FieldKind::number,
         true,
         0,
         rules.max_lift_m,
         true,
         "m",
         {},
         "",
         [](Primitive& p, const FieldValue& v) { as<Lift>(p).height_m = std::get<double>(v); },
         [](const Primitive& p) -> std::optional<FieldValue> { return std::get<Lift>(p).height_m; }}}},
      {3,
       "rotate the wrist about the gripper's approach axis",
       {{"angle_rad",
         FieldKind::number,
         true,
         -rules.max_rotation_rad,
         rules.max_rotation_rad,
         false,
         "rad",
         {},
         "",
         [](Primitive& p, const FieldValue& v) { as<RotateWrist>(p).angle_rad = std::get<double>(v); },
         [](const Primitive& p) -> std::optional<FieldValue> { return std::get<RotateWrist>(p).angle_rad; }}}},
      {4,
       "open or close the gripper",
       {{"command", FieldKind::choice, true, 0, 0, false, "", gripper_choices, "",
         [](Primitive& p, const FieldValue& v) {
           as<SetGripper>(p).command = from_string<GripperCommand>(std::get<std::string_view>(v)).value();
         },
         [](const Primitive& p) -> std::optional<FieldValue> { return to_string(std::get<SetGripper>(p).command); }}}},
      {5,
       "return the arm (not the scene) to a recorded earlier pose; the fingers open first if they held something",
       {{"to", FieldKind::choice, true, 0, 0, false, "", retreat_choices,
         "takeover_pose: where the repair began; pregrasp_anchor: before the last empty grasp; chunk: the pose at "
         "the start of the given chunk",
         [](Primitive& p, const FieldValue& v) {
           as<Retreat>(p).target = from_string<RetreatTarget>(std::get<std::string_view>(v)).value();
         },
         [](const Primitive& p) -> std::optional<FieldValue> { return to_string(std::get<Retreat>(p).target); }},
        {"chunk",
         FieldKind::integer,
         false,
         1,
         1e6,
         false,
         "",
         {},
         "required with \"to\": \"chunk\"",
         [](Primitive& p, const FieldValue& v) { as<Retreat>(p).chunk = std::get<int>(v); },
         [](const Primitive& p) -> std::optional<FieldValue> {
           const auto& r = std::get<Retreat>(p);
           if (r.target != RetreatTarget::chunk_pose) return std::nullopt;
           return r.chunk;
         }}},
       [](const Primitive& p, const std::vector<std::string_view>& present) -> std::string {
         const bool chunk = std::find(present.begin(), present.end(), "chunk") != present.end();
         const bool to_chunk = std::get<Retreat>(p).target == RetreatTarget::chunk_pose;
         if (to_chunk && !chunk) return "\"to\": \"chunk\" needs \"chunk\"";
         if (!to_chunk && chunk) return "\"chunk\" is only for \"to\": \"chunk\"";
         return {};
       }},
      {6,
       "move the two arms synchronously",
       {{"left",
         FieldKind::arm_motion,
         true,
         0,
         rules.max_offset_m,
         false,
         "",
         {},
         "a target as for move_to, or {\"offset_m\": [dx, dy, dz]}",
         [](Primitive& p, const FieldValue& v) { as<MoveBothArms>(p).left = std::get<ArmMotion>(v); },
         [](const Primitive& p) -> std::optional<FieldValue> { return std::get<MoveBothArms>(p).left; }},
        {"right",
         FieldKind::arm_motion,
         true,
         0,
         rules.max_offset_m,
         false,
         "",
         {},
         "as for left",
         [](Primitive& p, const FieldValue& v) { as<MoveBothArms>(p).right = std::get<ArmMotion>(v); },
         [](const Primitive& p) -> std::optional<FieldValue> { return std::get<MoveBothArms>(p).right; }}}},
      {7,
       "let the policy run for some chunks (they are screened too)",
       {{"chunks",
         FieldKind::integer,
         true,
         1,
         static_cast<double>(rules.max_act_chunks_per_step),
         false,
         "chunks",
         {},
         "",
         [](Primitive& p, const FieldValue& v) { as<Act>(p).chunks = std::get<int>(v); },
         [](const Primitive& p) -> std::optional<FieldValue> { return std::get<Act>(p).chunks; }}}},
      {8, "end the takeover; the policy resumes", {}},
  };
  if (rules.arms < 2) std::erase_if(specs, [](const OpSpec& op) { return op.name() == "move_both_arms"; });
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
    out += fmt::format("- {}: {}", op.name(), op.doc);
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
        op.name(), rules.arms - 1);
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
