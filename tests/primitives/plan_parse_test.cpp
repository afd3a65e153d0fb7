// Judge replies as real models write them, with the exact accept/reject outcome and message; and 100,000
// mutated replies: nothing crashes, and every accepted plan obeys every cap.
#include "spotter/primitives/plan_parse.hpp"

#include <catch2/catch.hpp>
#include <random>
#include <string>

using namespace spotter;

namespace {
PlanRules rules_with_cameras() {
  PlanRules rules;
  rules.cameras = {{"left", 256, 256}, {"right", 256, 256}, {"wrist", 128, 128}};
  rules.workspace = Eigen::AlignedBox3d(Eigen::Vector3d(-0.5, -0.6, 0.0), Eigen::Vector3d(1.0, 0.6, 1.2));
  return rules;
}

const char* const good_plan =
    R"([{"op":"retreat","to":"pregrasp_anchor"},{"op":"set_gripper","command":"open"},)"
    R"({"op":"move_to","target":{"camera":"left","pixel":[120,88],"dz_m":0.05}},{"op":"move_by","offset_m":[0,0,-0.05]},)"
    R"({"op":"set_gripper","command":"close","checkpoint":true},{"op":"lift","height_m":0.1},{"op":"hand_back"}])";

std::string decision(const std::string& plan) {
  return R"({"verdict":"intervene","diagnosis":"the gripper closed beside the lime","expectation":"aperture above 20 mm after the lift","plan":)" +
         plan + "}";
}

struct Case {
  std::string reply;
  std::string expected;  // "" = accepted
};
}  // namespace

TEST_CASE("judge replies: the exact outcome for each", "[primitives][parse]") {
  const PlanRules rules = rules_with_cameras();
  const std::vector<Case> cases = {
      {decision(good_plan), ""},
      {"The lime is left of the fingers.\n```json\n" + decision(good_plan) + "\n```\nI hope this helps.", ""},
      {"Looking at the montage... " + decision(good_plan) + " That is my answer.", ""},
      {R"({"verdict":"ok","diagnosis":"the grasp looks fine"})", ""},
      {R"({"verdict":"ok","diagnosis":"fine","plan":[]})", ""},
      {R"({"verdict":"giveup","diagnosis":"the lime fell off the table"})", ""},
      {R"({"verdict":"ok","diagnosis":"fine",})", "invalid JSON at byte 35: trailing comma in an object"},
      {decision(R"([{"op":"lift","height_m":0.1},])"), "invalid JSON at byte 161: trailing comma in an array"},
      {R"({"verdict":"OK","diagnosis":"fine"})", R"("verdict" must be "ok" | "intervene" | "giveup")"},
      {R"({"verdict":"ok","diagnosis":3})", R"("diagnosis" must be a string, got number)"},
      {R"({"verdict":"ok","diagnosis":"x","reasoning":"..."})", R"(unknown field "reasoning")"},
      {R"({"verdict":"intervene","diagnosis":"x","plan":[{"op":"lift","height_m":0.1}]})",
       R"("intervene" needs an "expectation" for the next window)"},
      {R"({"verdict":"intervene","diagnosis":"x","expectation":"y"})", R"("intervene" needs a "plan")"},
      {R"({"verdict":"ok","diagnosis":"x","plan":[{"op":"lift","height_m":0.1}]})",
       R"(a "plan" is only for "intervene", not "ok")"},
      {decision(R"({"op":"lift"})"), R"("plan" must be an array of steps, got object)"},
      {decision("[]"), R"("plan" has no steps)"},
      {decision(R"([{"op":"jump"}])"),
       R"(step 1: unknown op "jump" (known: move_to, move_by, lift, rotate_wrist, set_gripper, retreat, act, hand_back))"},
      {decision(R"([{"op":"lift","heigth_m":0.1}])"),
       R"(step 1 (lift): unknown field "heigth_m"; step 1 (lift): missing "height_m")"},
      {decision(R"([{"op":"lift","height_m":"0.1"}])"), R"(step 1 (lift): "height_m" must be a number, got string)"},
      {decision(R"([{"op":"lift","height_m":0}])"), R"(step 1 (lift): "height_m" must be in (0, 0.3] m; got 0)"},
      {decision(R"([{"op":"lift","height_m":1e400}])"), "invalid JSON at byte 156: number out of range (1e400)"},
      {decision(R"([{"op":"lift","height_m":NaN}])"),
       "invalid JSON at byte 156: unexpected character 'N', expected a value"},
      {decision(R"([{"op":"move_by","offset_m":[0.5,0.5,0]}])"),
       R"(step 1 (move_by): "offset_m" is 0.707 m long; at most 0.6 m)"},
      {decision(R"([{"op":"move_by","offset_m":[0.1,0.1]}])"),
       R"(step 1 (move_by): "offset_m" must be an array of 3 numbers)"},
      {decision(R"([{"op":"rotate_wrist","angle_rad":4}])"),
       R"(step 1 (rotate_wrist): "angle_rad" must be in [-3.14159, 3.14159] rad; got 4)"},
      {decision(R"([{"op":"set_gripper","command":"shut"}])"),
       R"(step 1 (set_gripper): "command" must be "open" | "close")"},
      {decision(R"([{"op":"move_to","target":{"camera":"top","pixel":[1,2]}}])"),
       R"(step 1 (move_to) target: unknown camera "top" (known: left, right, wrist))"},
      {decision(R"([{"op":"move_to","target":{"camera":"wrist","pixel":[128,5]}}])"),
       R"(step 1 (move_to) target: "pixel row" must be a whole number in [0, 127]; got 128)"},
      {decision(R"([{"op":"move_to","target":{"camera":"left","pixel":[10.5,5]}}])"),
       R"(step 1 (move_to) target: "pixel row" must be a whole number in [0, 255]; got 10.5)"},
      {decision(R"([{"op":"move_to","target":{"world_m":[3,0,0.5]}}])"),
       R"(step 1 (move_to) target: world point (3.000, 0.000, 0.500) m is outside the workspace)"},
      {decision(R"([{"op":"move_to","target":{"world_m":[0.4,0,0.5],"frame":"base"}}])"),
       R"(step 1 (move_to) target: unknown field "frame" beside "world_m")"},
      {decision(R"([{"op":"retreat","to":"chunk"}])"), R"(step 1 (retreat): "to": "chunk" needs "chunk")"},
      {decision(R"([{"op":"retreat","to":"chunk","chunk":4},{"op":"hand_back"}])"), ""},
      {decision(R"([{"op":"act","chunks":1}])"), "step 1 (act): a plan may not start with act"},
      {decision(R"([{"op":"lift","height_m":0.1},{"op":"act","chunks":3}])"),
       R"(step 2 (act): "chunks" must be a whole number in [1, 2]; got 3)"},
      {decision(
           R"([{"op":"lift","height_m":0.1},{"op":"act","chunks":2},{"op":"act","chunks":2},{"op":"act","chunks":1}])"),
       "act steps run 5 chunks in all; at most 4 per plan"},
      {decision(R"([{"op":"hand_back"},{"op":"lift","height_m":0.1}])"),
       "step 1 (hand_back): hand_back must be the last step"},
      {decision(R"([{"op":"lift","height_m":0.1,"arm":1}])"),
       R"(step 1 (lift): "arm" must be a whole number in [0, 0]; got 1)"},
      {decision(R"([{"op":"move_both_arms","left":{"offset_m":[0,0,0.1]},"right":{"offset_m":[0,0,0.1]}}])"),
       R"(step 1: unknown op "move_both_arms" (known: move_to, move_by, lift, rotate_wrist, set_gripper, retreat, act, hand_back))"},
      {decision(
           R"([{"op":"lift","height_m":0.01},{"op":"lift","height_m":0.01},{"op":"lift","height_m":0.01},{"op":"lift","height_m":0.01},{"op":"lift","height_m":0.01},{"op":"lift","height_m":0.01},{"op":"lift","height_m":0.01},{"op":"lift","height_m":0.01},{"op":"lift","height_m":0.01}])"),
       R"("plan" has 9 steps; at most 8 are allowed)"},
      {decision(R"([{"op":"löft","height_m":0.1}])"),
       R"(step 1: unknown op "löft" (known: move_to, move_by, lift, rotate_wrist, set_gripper, retreat, act, hand_back))"},
      {R"({"verdict":"ok","diagnosis":"\u00e9t\u00e9 \ud83d\ude00"})", ""},
      {"I think the grasp failed but I am not sure what to do.", "the reply contains no JSON object"},
      {R"({"verdict":"intervene","diagnosis":"x","expectation":"y","plan":[{"op":"lift")",
       "the JSON object in the reply is not closed (truncated reply?)"},
      {"```json\n{\"verdict\":\"ok\"", "a ``` code fence is never closed"},
      // Bad input as a new user met it: a one-line fence, duplicates, depth, invalid UTF-8, control characters.
      {"```json {\"verdict\":\"ok\",\"diagnosis\":\"fine\"}```", ""},
      {R"(Here: ```{"verdict":"ok","diagnosis":"fine"}``` done)", ""},
      {R"({"verdict":"ok","verdict":"intervene","diagnosis":"x"})",
       R"(invalid JSON at byte 16: duplicate member "verdict")"},
      {R"({"verdict":"ok","diagnosis":"x","expectation":)" + std::string(40, '[') + std::string(40, ']') + "}",
       "invalid JSON at byte 78: nesting deeper than 32"},
      {"{\"verdict\":\"ok\",\"diagnosis\":\"caf\xc3\"}", "invalid JSON at byte 32: the text is not valid UTF-8"},
      {"{\"verdict\":\"ok\",\"diagnosis\":\"\xff\xfe\"}", "invalid JSON at byte 29: the text is not valid UTF-8"},
      {R"({"verdict":"ok","diagnosis":"x","\u001b[31mred":1})", R"(unknown field "\u001b[31mred")"},
      {decision(R"([{"op":"\u001b[2Jwipe"}])"),
       R"(step 1: unknown op "\u001b[2Jwipe" (known: move_to, move_by, lift, rotate_wrist, set_gripper, retreat, act, hand_back))"},
      {R"({"verdict":"ok","diagnosis":"x",")" + std::string(38, 'k') + "\u00e9\u00e9" + R"(":1})",
       R"(unknown field ")" + std::string(38, 'k') + "\xc3\xa9..." + R"(")"},
  };
  for (const auto& c : cases) {
    INFO(c.reply);
    const auto d = parse_decision(c.reply, JudgeMode::decision, rules);
    if (c.expected.empty()) {
      CHECK(d.has_value());
      if (!d) FAIL_CHECK(d.error().message);
    } else {
      REQUIRE_FALSE(d.has_value());
      CHECK(d.error().message == c.expected);
    }
  }
}

TEST_CASE("a verification must say whether the expectation held", "[primitives][parse]") {
  const PlanRules rules = rules_with_cameras();
  auto held = parse_decision(R"({"verdict":"ok","diagnosis":"it holds","expectation_held":"held"})",
                             JudgeMode::verification, rules);
  REQUIRE(held);
  CHECK(held->expectation_check == ExpectationOutcome::held);
  auto silent = parse_decision(R"({"verdict":"ok","diagnosis":"fine"})", JudgeMode::verification, rules);
  REQUIRE_FALSE(silent);
  CHECK(silent.error().message == R"(a verification must say "expectation_held": "held" | "failed" | "cannot_tell")");
}

TEST_CASE("segment reviews", "[primitives][parse]") {
  const PlanRules rules = rules_with_cameras();
  auto next = parse_review(R"({"decision":"continue","note":"closer","plan":[{"op":"lift","height_m":0.05}]})", rules);
  REQUIRE(next);
  CHECK(next->verdict == ReviewVerdict::continue_repair);
  CHECK(next->next.steps.size() == 1);
  CHECK(parse_review(R"({"decision":"fixed"})", rules)->verdict == ReviewVerdict::fixed);
  CHECK(parse_review(R"({"decision":"continue"})", rules).error().message ==
        R"("continue" needs a "plan" for the next segment)");
  CHECK(parse_review(R"({"decision":"done"})", rules).error().message ==
        R"("decision" must be "continue" | "fixed" | "giveup")");
}

TEST_CASE("the normalized plan round-trips through the validator", "[primitives][parse]") {
  const PlanRules rules = rules_with_cameras();
  auto d = parse_decision(decision(good_plan), JudgeMode::decision, rules);
  REQUIRE(d);
  const std::string normalized = to_json(d->plan);
  CHECK(
      normalized ==
      R"([{"op":"retreat","to":"pregrasp_anchor"},{"op":"set_gripper","command":"open"},)"
      R"({"op":"move_to","target":{"camera":"left","pixel":[120,88],"dz_m":0.05}},{"op":"move_by","offset_m":[0,0,-0.05]},)"
      R"({"op":"set_gripper","command":"close","checkpoint":true},{"op":"lift","height_m":0.1},{"op":"hand_back"}])");
  auto again = parse_plan(*json::parse(normalized), rules);
  REQUIRE(again);
  CHECK(to_json(*again) == normalized);
}

TEST_CASE("the interface text and the JSON Schema come from the same table as the validator", "[primitives][parse]") {
  PlanRules rules = rules_with_cameras();
  rules.max_lift_m = 0.25;
  const std::string text = primitive_interface_text(rules);
  CHECK(text.find("\"height_m\": number in (0, 0.25] m") != std::string::npos);
  CHECK(text.find("Cameras: left (256x256 px), right (256x256 px), wrist (128x128 px)") != std::string::npos);
  CHECK(text.find("move_both_arms") == std::string::npos);  // one arm: not offered
  const std::string schema = step_json_schema(rules);
  CHECK(json::parse(schema).has_value());
  CHECK(schema.find(R"("height_m":{"type":"number","exclusiveMinimum":0,"maximum":0.25})") != std::string::npos);
  auto refused = parse_decision(decision(R"([{"op":"lift","height_m":0.28}])"), JudgeMode::decision, rules);
  CHECK(refused.error().message == R"(step 1 (lift): "height_m" must be in (0, 0.25] m; got 0.28)");
  rules.arms = 2;
  CHECK(primitive_interface_text(rules).find("move_both_arms") != std::string::npos);
  CHECK(parse_decision(
      decision(R"([{"op":"move_both_arms","left":{"offset_m":[0,0,0.1]},"right":{"world_m":[0.4,0.1,0.3]}}])"),
      JudgeMode::decision, rules));
}

namespace {
// Every cap an accepted plan must obey, checked independently of the validator's code.
void check_caps(const Segment& plan, const PlanRules& rules) {
  REQUIRE(!plan.steps.empty());
  REQUIRE(static_cast<int>(plan.steps.size()) <= rules.max_steps);
  int act_chunks = 0;
  for (std::size_t i = 0; i < plan.steps.size(); ++i) {
    const Step& s = plan.steps[i];
    REQUIRE(s.arm >= 0);
    REQUIRE(s.arm < rules.arms);
    if (const auto* lift = std::get_if<Lift>(&s.op))
      REQUIRE((lift->height_m > 0 && lift->height_m <= rules.max_lift_m));
    if (const auto* by = std::get_if<MoveBy>(&s.op))
      REQUIRE((by->offset_m.allFinite() && by->offset_m.norm() <= rules.max_offset_m));
    if (const auto* turn = std::get_if<RotateWrist>(&s.op))
      REQUIRE(std::abs(turn->angle_rad) <= rules.max_rotation_rad);
    if (const auto* act = std::get_if<Act>(&s.op)) {
      REQUIRE((act->chunks >= 1 && act->chunks <= rules.max_act_chunks_per_step));
      REQUIRE(i > 0);
      act_chunks += act->chunks;
    }
    if (std::holds_alternative<HandBack>(s.op)) REQUIRE(i + 1 == plan.steps.size());
    if (const auto* move = std::get_if<MoveTo>(&s.op)) {
      if (const auto* p = std::get_if<Eigen::Vector3d>(&move->target)) REQUIRE(rules.workspace->contains(*p));
      if (const auto* px = std::get_if<PixelTarget>(&move->target)) {
        bool inside = false;
        for (const auto& c : rules.cameras)
          inside = inside ||
                   (c.name == px->camera && px->row >= 0 && px->row < c.height && px->col >= 0 && px->col < c.width);
        REQUIRE(inside);
        REQUIRE(std::abs(px->dz_m) <= rules.max_vertical_offset_m);
      }
    }
  }
  REQUIRE(act_chunks <= rules.max_act_chunks_per_plan);
}

std::string mutate(std::string s, std::mt19937& rng) {
  static const char* const pieces[] = {
      "1e400",   "-1e400",  "NaN",      "-0.0",     "999999",  "0.31", "-0.7", "\"",      "{",
      "}",       "[",       "]",        ",",        ":",       "null", "true", "\"act\"", "\"hand_back\"",
      "\\u0000", "\\ud800", "\xc3\x28", "\"left\"", "[1,2,3]", "2",    "0"};
  std::uniform_int_distribution<int> kind(0, 5);
  const int edits = std::uniform_int_distribution<int>(1, 4)(rng);
  for (int e = 0; e < edits && !s.empty(); ++e) {
    std::uniform_int_distribution<std::size_t> at(0, s.size() - 1);
    const std::size_t i = at(rng);
    switch (kind(rng)) {
      case 0:
        s[i] = static_cast<char>(std::uniform_int_distribution<int>(0, 255)(rng));
        break;
      case 1:
        s.erase(i, std::uniform_int_distribution<std::size_t>(1, 8)(rng));
        break;
      case 2:
        s.insert(i, pieces[std::uniform_int_distribution<std::size_t>(0, std::size(pieces) - 1)(rng)]);
        break;
      case 3: {  // replace a number
        const std::size_t d = s.find_first_of("0123456789", i);
        if (d != std::string::npos) s.replace(d, 1, pieces[std::uniform_int_distribution<std::size_t>(0, 6)(rng)]);
        break;
      }
      case 4:
        s = s.substr(0, i);
        break;    // truncated reply
      default: {  // duplicate a region (more steps, repeated keys)
        const std::size_t n = std::uniform_int_distribution<std::size_t>(1, 60)(rng);
        s.insert(i, s.substr(i, n));
      }
    }
  }
  return s;
}
}  // namespace

TEST_CASE("100,000 mutated replies: no crash, every accepted plan obeys every cap", "[primitives][parse][fuzz]") {
  const PlanRules rules = rules_with_cameras();
  const std::vector<std::string> seeds = {
      decision(good_plan),
      "```json\n" +
          decision(R"([{"op":"move_by","offset_m":[0.05,-0.02,0.0]},{"op":"act","chunks":2},{"op":"hand_back"}])") +
          "\n```",
      decision(
          R"([{"op":"move_to","target":{"world_m":[0.45,0.1,0.2]}},{"op":"rotate_wrist","angle_rad":0.3},{"op":"lift","height_m":0.3}])"),
      R"({"verdict":"ok","diagnosis":"fine"})",
  };
  std::mt19937 rng(2026);
  int accepted = 0, rejected = 0;
  for (int i = 0; i < 100'000; ++i) {
    const std::string reply = mutate(seeds[static_cast<std::size_t>(i) % seeds.size()], rng);
    const auto d = parse_decision(reply, JudgeMode::decision, rules);
    if (!d) {
      ++rejected;
      REQUIRE(!d.error().message.empty());
      continue;
    }
    ++accepted;
    if (d->verdict == Verdict::intervene) {
      check_caps(d->plan, rules);
      REQUIRE(!d->expectation.empty());
    } else {
      REQUIRE(d->plan.steps.empty());
    }
  }
  INFO("accepted " << accepted << ", rejected " << rejected);
  CHECK(accepted > 1000);  // the mutations keep a fair share of valid replies
  CHECK(rejected > 10'000);
}
