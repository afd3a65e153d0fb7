#pragma once
// From a judge's reply to a validated Decision or Review: tolerant extraction of the JSON object from real
// model output, then strict validation against the primitive table (plan_schema.hpp), which also drives the
// parser and the normalized JSON written back (to_json). Every problem is reported, each naming the step, the
// field and why, in words that can go back to the judge verbatim (printable, valid UTF-8).
#include <fmt/format.h>

#include <cmath>
#include <initializer_list>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/codec/json.hpp"
#include "spotter/codec/json_escape.hpp"
#include "spotter/codec/utf8.hpp"
#include "spotter/core/plan.hpp"
#include "spotter/core/supervision.hpp"
#include "spotter/primitives/plan_rules.hpp"
#include "spotter/primitives/plan_schema.hpp"

namespace spotter {

namespace detail {

// Text from the reply quoted in a message: short, printable, valid UTF-8.
inline std::string reply_excerpt(std::string_view s) { return printable_excerpt(s, 40); }

class PlanReader {
 public:
  explicit PlanReader(const PlanRules& rules) : rules_(rules), specs_(primitive_specs(rules)) {}

  std::vector<std::string> errors;

  Segment steps(const json::Value& plan) {
    Segment segment;
    if (!plan.is_array()) {
      errors.push_back(fmt::format("\"plan\" must be an array of steps, got {}", json::type_name(plan)));
      return segment;
    }
    const auto& items = plan.array();
    if (items.empty()) errors.push_back("\"plan\" has no steps");
    if (static_cast<int>(items.size()) > rules_.max_steps)
      errors.push_back(fmt::format("\"plan\" has {} steps; at most {} are allowed", items.size(), rules_.max_steps));
    int act_chunks = 0;
    for (std::size_t i = 0; i < items.size() && i < 64; ++i) {
      auto step = one_step(items[i], static_cast<int>(i) + 1);
      if (!step) continue;
      if (const auto* act = std::get_if<Act>(&step->op)) {
        act_chunks += act->chunks;
        if (i == 0 && rules_.forbid_leading_act) errors.push_back("step 1 (act): a plan may not start with act");
      }
      if (std::holds_alternative<HandBack>(step->op) && i + 1 != items.size())
        errors.push_back(fmt::format("step {} (hand_back): hand_back must be the last step", i + 1));
      segment.steps.push_back(std::move(*step));
    }
    if (act_chunks > rules_.max_act_chunks_per_plan)
      errors.push_back(fmt::format("act steps run {} chunks in all; at most {} per plan", act_chunks,
                                   rules_.max_act_chunks_per_plan));
    return segment;
  }

 private:
  std::optional<Step> one_step(const json::Value& item, int position) {
    if (!item.is_object()) {
      errors.push_back(fmt::format("step {}: expected an object, got {}", position, json::type_name(item)));
      return std::nullopt;
    }
    const json::Value* op_value = item.find("op");
    if (op_value == nullptr || !op_value->is_string()) {
      errors.push_back(fmt::format("step {}: missing \"op\" (a string)", position));
      return std::nullopt;
    }
    const OpSpec* spec = nullptr;
    for (const auto& s : specs_)
      if (s.name() == op_value->string()) spec = &s;
    if (spec == nullptr) {
      std::string known;
      for (const auto& s : specs_) known += (known.empty() ? "" : ", ") + std::string(s.name());
      errors.push_back(
          fmt::format("step {}: unknown op \"{}\" (known: {})", position, reply_excerpt(op_value->string()), known));
      return std::nullopt;
    }
    const std::string where = fmt::format("step {} ({})", position, spec->name());
    const std::size_t errors_before = errors.size();
    for (const auto& [key, value] : item.object()) {
      bool known = key == "op" || key == "arm" || key == "checkpoint";
      for (const auto& f : spec->fields) known = known || f.name == key;
      if (!known) errors.push_back(fmt::format("{}: unknown field \"{}\"", where, reply_excerpt(key)));
    }
    Step step;
    step.op = make_primitive(spec->index);
    if (const auto* arm = item.find("arm")) step.arm = integer(*arm, where, "arm", 0, rules_.arms - 1).value_or(0);
    if (const auto* checkpoint = item.find("checkpoint")) {
      if (checkpoint->is_bool())
        step.checkpoint = checkpoint->boolean();
      else
        errors.push_back(
            fmt::format("{}: \"checkpoint\" must be true or false, got {}", where, json::type_name(*checkpoint)));
    }
    std::vector<std::string_view> present;
    for (const auto& f : spec->fields) {
      const json::Value* v = item.find(f.name);
      if (v == nullptr) {
        if (f.required) errors.push_back(fmt::format("{}: missing \"{}\"", where, f.name));
        continue;
      }
      present.push_back(f.name);
      if (auto value = read(*v, where, f)) f.store(step.op, *value);
    }
    if (errors.size() == errors_before && spec->check != nullptr)
      if (std::string problem = spec->check(step.op, present); !problem.empty())
        errors.push_back(where + ": " + problem);
    if (errors.size() != errors_before) return std::nullopt;
    return step;
  }

  std::optional<FieldValue> read(const json::Value& v, const std::string& where, const FieldSpec& f) {
    switch (f.kind) {
      case FieldKind::number:
        if (auto x = number(v, where, f)) return *x;
        return std::nullopt;
      case FieldKind::integer:
        if (auto x = integer(v, where, f.name, static_cast<int>(f.min), static_cast<int>(f.max))) return *x;
        return std::nullopt;
      case FieldKind::choice:
        if (auto x = choice(v, where, f)) return *x;
        return std::nullopt;
      case FieldKind::vector3:
        if (auto x = vector3(v, where, f.name, f.max, f.unit)) return *x;
        return std::nullopt;
      case FieldKind::target:
        if (auto x = target(v, where, f.name)) return *x;
        return std::nullopt;
      case FieldKind::arm_motion:
        if (auto x = arm_motion(v, where, f.name)) return *x;
        return std::nullopt;
    }
    return std::nullopt;
  }

  std::optional<double> finite(const json::Value& v, const std::string& where, std::string_view name) {
    if (!v.is_number()) {
      errors.push_back(fmt::format("{}: \"{}\" must be a number, got {}", where, name, json::type_name(v)));
      return std::nullopt;
    }
    if (!std::isfinite(v.number())) {
      errors.push_back(fmt::format("{}: \"{}\" must be finite", where, name));
      return std::nullopt;
    }
    return v.number();
  }
  std::optional<double> number(const json::Value& v, const std::string& where, const FieldSpec& f) {
    auto x = finite(v, where, f.name);
    if (!x) return std::nullopt;
    const bool low = f.min_exclusive ? *x <= f.min : *x < f.min;
    if (low || *x > f.max) {
      errors.push_back(fmt::format("{}: \"{}\" must be in {}{:g}, {:g}] {}; got {:g}", where, f.name,
                                   f.min_exclusive ? "(" : "[", f.min, f.max, f.unit, *x));
      return std::nullopt;
    }
    return x;
  }
  std::optional<int> integer(const json::Value& v, const std::string& where, std::string_view name, int min, int max) {
    auto x = finite(v, where, name);
    if (!x) return std::nullopt;
    if (*x != std::floor(*x) || *x < min || *x > max) {
      errors.push_back(
          fmt::format("{}: \"{}\" must be a whole number in [{}, {}]; got {:g}", where, name, min, max, *x));
      return std::nullopt;
    }
    return static_cast<int>(*x);
  }
  std::optional<std::string_view> choice(const json::Value& v, const std::string& where, const FieldSpec& f) {
    if (v.is_string())
      for (auto c : f.choices)
        if (c == v.string()) return c;
    std::string options;
    for (auto c : f.choices) options += (options.empty() ? "\"" : " | \"") + std::string(c) + "\"";
    errors.push_back(fmt::format("{}: \"{}\" must be {}", where, f.name, options));
    return std::nullopt;
  }
  std::optional<Eigen::Vector3d> vector3(const json::Value& v, const std::string& where, std::string_view name,
                                         double max_norm, std::string_view unit) {
    if (!v.is_array() || v.array().size() != 3) {
      errors.push_back(fmt::format("{}: \"{}\" must be an array of 3 numbers", where, name));
      return std::nullopt;
    }
    Eigen::Vector3d out;
    for (int i = 0; i < 3; ++i) {
      auto x = finite(v.array()[static_cast<std::size_t>(i)], where, name);
      if (!x) return std::nullopt;
      out[i] = *x;
    }
    if (out.norm() > max_norm) {
      errors.push_back(
          fmt::format("{}: \"{}\" is {:.3f} {} long; at most {:g} {}", where, name, out.norm(), unit, max_norm, unit));
      return std::nullopt;
    }
    return out;
  }
  std::optional<Target> target(const json::Value& v, const std::string& where, std::string_view name) {
    if (!v.is_object()) {
      errors.push_back(fmt::format("{}: \"{}\" must be an object", where, name));
      return std::nullopt;
    }
    const std::string inner = fmt::format("{} {}", where, name);
    if (const auto* world = v.find("world_m")) {
      for (const auto& [key, _] : v.object())
        if (key != "world_m")
          errors.push_back(fmt::format("{}: unknown field \"{}\" beside \"world_m\"", inner, reply_excerpt(key)));
      auto p = vector3(*world, inner, "world_m", 1e3, "m");
      if (!p) return std::nullopt;
      if (rules_.workspace && !rules_.workspace->contains(*p)) {
        errors.push_back(fmt::format("{}: world point ({:.3f}, {:.3f}, {:.3f}) m is outside the workspace", inner,
                                     (*p)[0], (*p)[1], (*p)[2]));
        return std::nullopt;
      }
      return *p;
    }
    const auto* camera = v.find("camera");
    const auto* pixel = v.find("pixel");
    if (camera == nullptr || pixel == nullptr) {
      errors.push_back(fmt::format("{}: needs \"world_m\", or \"camera\" and \"pixel\"", inner));
      return std::nullopt;
    }
    for (const auto& [key, _] : v.object())
      if (key != "camera" && key != "pixel" && key != "dz_m")
        errors.push_back(fmt::format("{}: unknown field \"{}\"", inner, reply_excerpt(key)));
    const CameraInfo* info = nullptr;
    if (camera->is_string())
      for (const auto& c : rules_.cameras)
        if (c.name == camera->string()) info = &c;
    if (info == nullptr) {
      std::string known;
      for (const auto& c : rules_.cameras) known += (known.empty() ? "" : ", ") + c.name;
      errors.push_back(fmt::format("{}: unknown camera{} (known: {})", inner,
                                   camera->is_string() ? " \"" + reply_excerpt(camera->string()) + "\"" : "", known));
      return std::nullopt;
    }
    if (!pixel->is_array() || pixel->array().size() != 2) {
      errors.push_back(fmt::format("{}: \"pixel\" must be [row, col]", inner));
      return std::nullopt;
    }
    auto row = integer(pixel->array()[0], inner, "pixel row", 0, info->height - 1);
    auto col = integer(pixel->array()[1], inner, "pixel col", 0, info->width - 1);
    double dz = 0;
    if (const auto* d = v.find("dz_m")) {
      FieldSpec dz_spec{
          "dz_m", FieldKind::number, false, -rules_.max_vertical_offset_m, rules_.max_vertical_offset_m, false, "m", {},
          ""};
      auto x = number(*d, inner, dz_spec);
      if (!x) return std::nullopt;
      dz = *x;
    }
    if (!row || !col) return std::nullopt;
    return PixelTarget{info->name, *row, *col, dz};
  }
  std::optional<ArmMotion> arm_motion(const json::Value& v, const std::string& where, std::string_view name) {
    if (v.is_object())
      if (const auto* offset = v.find("offset_m")) {
        if (v.object().size() != 1) errors.push_back(fmt::format("{} {}: \"offset_m\" stands alone", where, name));
        auto o = vector3(*offset, fmt::format("{} {}", where, name), "offset_m", rules_.max_offset_m, "m");
        if (!o) return std::nullopt;
        return ArmMotion{MoveBy{*o}};
      }
    auto t = target(v, where, name);
    if (!t) return std::nullopt;
    if (auto* p = std::get_if<Eigen::Vector3d>(&*t)) return ArmMotion{*p};
    return ArmMotion{std::get<PixelTarget>(*t)};
  }

  const PlanRules& rules_;
  std::vector<OpSpec> specs_;
};

inline std::string join_errors(const std::vector<std::string>& errors) {
  std::string out;
  for (const auto& e : errors) out += (out.empty() ? "" : "; ") + e;
  return out;
}

inline result<json::Value> reply_object(std::string_view reply) {
  auto text = json::extract_object(reply);
  if (!text) return unexpected{text.error()};
  auto value = json::parse(*text);
  if (!value) return value;
  if (!value->is_object()) return fail(errc::invalid_reply, "the reply's JSON is not an object");
  return value;
}

inline void refuse_unknown_keys(const json::Value& object, std::initializer_list<std::string_view> known,
                                std::vector<std::string>& errors) {
  for (const auto& [key, _] : object.object()) {
    bool ok = false;
    for (auto k : known) ok = ok || k == key;
    if (!ok) errors.push_back(fmt::format("unknown field \"{}\"", reply_excerpt(key)));
  }
}

inline std::string optional_string(const json::Value& object, std::string_view key, std::vector<std::string>& errors) {
  const auto* v = object.find(key);
  if (v == nullptr) return {};
  if (!v->is_string()) {
    errors.push_back(fmt::format("\"{}\" must be a string, got {}", key, json::type_name(*v)));
    return {};
  }
  return v->string();
}

/// An enum member by its names (enum_names<E>); a message naming the choices if it is absent or not one.
template <NamedEnum E>
std::optional<E> named_member(const json::Value& object, std::string_view key, std::vector<std::string>& errors) {
  const auto* v = object.find(key);
  std::optional<E> value = v != nullptr && v->is_string() ? from_string<E>(v->string()) : std::nullopt;
  if (!value) errors.push_back(fmt::format("\"{}\" must be {}", key, choices_text<E>()));
  return value;
}

/// The "plan" member: required (and validated) when `wanted`, otherwise absent, null or empty.
inline Segment plan_member(const json::Value& object, bool wanted, std::string_view wanted_for, std::string_view actual,
                           std::string_view missing, const PlanRules& rules, std::vector<std::string>& errors) {
  const json::Value* plan = object.find("plan");
  if (!wanted) {
    if (plan != nullptr && !plan->is_null() && !(plan->is_array() && plan->array().empty()))
      errors.push_back(fmt::format("a \"plan\" is only for \"{}\", not \"{}\"", wanted_for, actual));
    return {};
  }
  if (plan == nullptr) {
    errors.emplace_back(missing);
    return {};
  }
  PlanReader reader(rules);
  Segment segment = reader.steps(*plan);
  errors.insert(errors.end(), reader.errors.begin(), reader.errors.end());
  return segment;
}

}  // namespace detail

/// Validates a JSON array of steps (e.g. a plan file) into a segment.
inline result<Segment> parse_plan(const json::Value& plan, const PlanRules& rules) {
  detail::PlanReader reader(rules);
  Segment segment = reader.steps(plan);
  if (!reader.errors.empty()) return fail(errc::invalid_reply, detail::join_errors(reader.errors));
  return segment;
}

/// A decision reply: {"verdict": "ok"|"intervene"|"giveup", "diagnosis": "...", "expectation": "...",
/// "plan": [...], "expectation_held": "held"|"failed"|"cannot_tell"} (the last required in verification mode).
inline result<Decision> parse_decision(std::string_view reply, JudgeMode mode, const PlanRules& rules) {
  auto object = detail::reply_object(reply);
  if (!object) return unexpected{object.error()};
  std::vector<std::string> errors;
  detail::refuse_unknown_keys(*object, {"verdict", "diagnosis", "expectation", "plan", "expectation_held"}, errors);
  Decision d;
  const auto verdict = detail::named_member<Verdict>(*object, "verdict", errors);
  if (verdict) d.verdict = *verdict;
  const bool intervene = verdict == Verdict::intervene;
  d.diagnosis = detail::optional_string(*object, "diagnosis", errors);
  d.expectation = detail::optional_string(*object, "expectation", errors);
  if (intervene && d.expectation.empty())
    errors.push_back("\"intervene\" needs an \"expectation\" for the next window");
  d.plan = detail::plan_member(*object, intervene, "intervene", verdict ? to_string(*verdict) : "",
                               "\"intervene\" needs a \"plan\"", rules, errors);
  if (object->find("expectation_held") != nullptr) {
    d.expectation_check = detail::named_member<ExpectationOutcome>(*object, "expectation_held", errors);
  } else if (mode == JudgeMode::verification) {
    errors.push_back("a verification must say \"expectation_held\": " + choices_text<ExpectationOutcome>());
  }
  if (!errors.empty()) return fail(errc::invalid_reply, detail::join_errors(errors));
  return d;
}

/// A segment review reply: {"decision": "continue"|"fixed"|"giveup", "note": "...", "plan": [...]}.
inline result<Review> parse_review(std::string_view reply, const PlanRules& rules) {
  auto object = detail::reply_object(reply);
  if (!object) return unexpected{object.error()};
  std::vector<std::string> errors;
  detail::refuse_unknown_keys(*object, {"decision", "note", "plan"}, errors);
  Review r;
  const auto decision = detail::named_member<ReviewVerdict>(*object, "decision", errors);
  if (decision) r.verdict = *decision;
  r.note = detail::optional_string(*object, "note", errors);
  r.next = detail::plan_member(*object, decision == ReviewVerdict::continue_repair, "continue",
                               decision ? to_string(*decision) : "",
                               "\"continue\" needs a \"plan\" for the next segment", rules, errors);
  if (!errors.empty()) return fail(errc::invalid_reply, detail::join_errors(errors));
  return r;
}

/// The normalized JSON of a segment (what the validator understood), one step per element, written from the
/// same table the parser reads with.
inline std::string to_json(const Segment& segment) {
  PlanRules every_op;
  every_op.arms = 2;  // the table with move_both_arms; limits do not matter for writing
  const std::vector<OpSpec> specs = primitive_specs(every_op);
  auto vec = [](const Eigen::Vector3d& v) { return fmt::format("[{},{},{}]", v[0], v[1], v[2]); };
  auto target = [&](const Target& t) -> std::string {
    if (const auto* p = std::get_if<Eigen::Vector3d>(&t)) return fmt::format("{{\"world_m\":{}}}", vec(*p));
    const auto& px = std::get<PixelTarget>(t);
    std::string camera;
    append_json_string(camera, px.camera);
    return fmt::format("{{\"camera\":{},\"pixel\":[{},{}],\"dz_m\":{}}}", camera, px.row, px.col, px.dz_m);
  };
  auto value = [&](const FieldValue& v) -> std::string {
    if (const auto* x = std::get_if<double>(&v)) return fmt::format("{}", *x);
    if (const auto* x = std::get_if<int>(&v)) return fmt::format("{}", *x);
    if (const auto* x = std::get_if<std::string_view>(&v)) return fmt::format("\"{}\"", *x);
    if (const auto* x = std::get_if<Eigen::Vector3d>(&v)) return vec(*x);
    if (const auto* x = std::get_if<Target>(&v)) return target(*x);
    const auto& m = std::get<ArmMotion>(v).motion;
    if (const auto* o = std::get_if<MoveBy>(&m)) return fmt::format("{{\"offset_m\":{}}}", vec(o->offset_m));
    if (const auto* p = std::get_if<Eigen::Vector3d>(&m)) return target(*p);
    return target(std::get<PixelTarget>(m));
  };
  std::string out = "[";
  for (const auto& step : segment.steps) {
    if (out.size() > 1) out += ",";
    out += fmt::format("{{\"op\":\"{}\"", op_name(step.op));
    for (const auto& spec : specs)
      if (spec.index == step.op.index())
        for (const auto& f : spec.fields)
          if (auto v = f.load(step.op)) out += fmt::format(",\"{}\":{}", f.name, value(*v));
    if (step.arm != 0) out += fmt::format(",\"arm\":{}", step.arm);
    if (step.checkpoint) out += ",\"checkpoint\":true";
    out += "}";
  }
  return out + "]";
}

}  // namespace spotter
