// The evaluation config: every bad file gets file:line:key; the echo reads back; the hash says what results depend
// on; the episode configuration of each arm is what the README says it is.
#include <catch2/catch.hpp>
#include <string>

#include "spotter/eval/config.hpp"

using namespace spotter;
using namespace spotter::eval;

namespace {
std::string message_of(std::string_view text) {
  auto c = parse_config(text, "configs/x.toml");
  REQUIRE_FALSE(c);
  return c.error().message;
}
}  // namespace

TEST_CASE("a bad config names the file, the line and the key", "[eval][config]") {
  struct Case {
    const char* text;
    const char* message;
  };
  const Case cases[] = {
      {"[run]\nlanes = 0\n", "configs/x.toml:2: run.lanes must be in 1..256 (got 0)"},
      {"[run]\nlanes = \"2\"\n", "configs/x.toml:2: run.lanes must be a whole number in 1..256"},
      {"[run]\nlanes = 2.5\n", "configs/x.toml:2: run.lanes must be a whole number in 1..256"},
      {"[run]\narms = []\n", "configs/x.toml:2: run.arms must be a non-empty array of arm names"},
      {"[run]\narms = [\"alone\", \"spoter\"]\n", "configs/x.toml:2: run.arms has an unknown arm (known: "},
      {"[run]\narms = [\"alone\", \"alone\"]\n", "configs/x.toml:2: run.arms names alone twice"},
      {"[run]\nsets = \"x\"\n", "configs/x.toml:2: unknown key run.sets"},
      {"\n\n[runn]\n", "configs/x.toml:3: unknown key runn"},
      {"run = 3\n", "configs/x.toml:1: run must be a table"},
      {"[world]\nkind = \"robosuite\"\n", "configs/x.toml:2: world.kind must be \"tabletop\""},
      {"[world]\nimage_px = 4096\n", "configs/x.toml:2: world.image_px must be in 64..512 (got 4096)"},
      {"[policy]\nmissed_grasp = 1.5\n", "configs/x.toml:2: policy.missed_grasp must be in [0, 1] (got 1.5)"},
      {"[policy]\nmissed_grasp = nan\n", "configs/x.toml:2: policy.missed_grasp must be a number in [0, 1]"},
      {"[policy]\nkind = \"lerobot\"\n",
       "configs/x.toml:2: policy.kind must be \"scripted\", \"http-npz\" or \"openpi\""},
      {"[policy]\nkind = \"http-npz\"\n",
       "configs/x.toml: policy.kind = \"http-npz\" needs policy.url = \"http://host:port\""},
      {"[policy]\nkind = \"openpi\"\nurl = \"http://gpu:8000\"\n",
       "configs/x.toml: policy.kind = \"openpi\" needs policy.url = \"ws://host:port\""},
      {"[policy]\nkind = \"http-npz\"\nurl = \"http://gpu:8777/?tok=1\"\n",
       "configs/x.toml: policy.url: the base URL \"http://gpu:8777/?***\" has a query string"},
      {"[policy]\nkind = \"http-npz\"\nurl = \"http://gpu:8777\"\naction_dims = 7\nkeep_dims = 12\n",
       "configs/x.toml: policy.keep_dims (12) is more than policy.action_dims (7)"},
      {"[policy]\nkind = \"openpi\"\nurl = \"ws://gpu:99999\"\n",
       "configs/x.toml: policy.url: \"ws://gpu:99999\" has no valid host and port"},
      {"[policy]\nlayout = \"bridge\"\n",
       "configs/x.toml:2: policy.layout must be \"libero\", \"droid\", \"aloha\" or \"robotwin\""},
      {"[policy]\nnum_queries = 33\n", "configs/x.toml:2: policy.num_queries must be in 1..32 (got 33)"},
      {"[policy]\ncameras = \"left\"\n", "configs/x.toml:2: policy.cameras must be an array of strings"},
      {"[supervisor]\nkind = \"vlm\"\napi = \"completions\"\n",
       "configs/x.toml:3: supervisor.api must be \"chat\" or \"responses\""},
      {"[supervisor]\nkind = \"vlm\"\n",
       "configs/x.toml: supervisor.kind = \"vlm\" needs supervisor.urls and supervisor.model"},
      {"[supervisor]\nurls = \"http://a\"\n", "configs/x.toml:2: supervisor.urls must be an array of base URLs"},
      {"[supervisor]\nurls = [\"http://a\", 3]\n", "configs/x.toml:2: supervisor.urls must be an array of base URLs"},
      {"[supervisor]\nurls = [\"http://u:pw@a:8000/?tok=s3cret\"]\n",
       "configs/x.toml:2: supervisor.urls the base URL \"http://***@a:8000/?***\" has a query string"},
      {"[supervisor]\nstateless = \"yes\"\n", "configs/x.toml:2: supervisor.stateless must be true or false"},
      {"[supervisor]\nmax_images = 0\n", "configs/x.toml:2: supervisor.max_images must be in 1..1000 (got 0)"},
      {"[supervisor]\nthinking = \"off\"\n",
       "configs/x.toml:2: supervisor.thinking must be \"chat_template_kwargs\", \"reasoning_effort_none\" or \"none\""},
      {"[episode]\ncontext = \"medium\"\n", "configs/x.toml:2: episode.context must be "},
      {"[episode]\npolicy = \"octo\"\n", "configs/x.toml:2: episode.policy must be \"cosmos\" or \"pi05\""},
      {"[episode]\nlead_limit = 0\n", "configs/x.toml:2: episode.lead_limit must be in 1..64 (got 0)"},
      {"[episode]\nrisk_threshold = 11\n", "configs/x.toml:2: episode.risk_threshold must be in 0..10 (got 11)"},
      {"[latency]\nprofile = \"fast\"\n", "configs/x.toml:2: latency.profile must be \"none\" or \"paper-qwen\""},
      {"[latency]\njitter = 1.0\n", "configs/x.toml:2: latency.jitter must be in [0, 0.99] (got 1)"},
      {"[latency]\njudge_s = -1\n", "configs/x.toml:2: latency.judge_s must be in [0, 3600] (got -1)"},
      {"[run\n", "configs/x.toml:1: "},
      {"[run]\nlanes = 2\nlanes = 3\n", "configs/x.toml:3: "},
  };
  for (const auto& c : cases) {
    INFO(c.text);
    CHECK_THAT(message_of(c.text), Catch::Contains(c.message));
  }
}

TEST_CASE("every problem of a config is reported at once, each on its line", "[eval][config]") {
  const std::string m = message_of("[run]\nlanes = 0\nfoo = 1\n[episode]\nbudget_factor = 100\n");
  CHECK_THAT(m, Catch::Contains("configs/x.toml:2: run.lanes"));
  CHECK_THAT(m, Catch::Contains("configs/x.toml:3: unknown key run.foo"));
  CHECK_THAT(m, Catch::Contains("configs/x.toml:5: episode.budget_factor must be in [0.1, 10] (got 100)"));
}

TEST_CASE("a missing config file is named", "[eval][config]") {
  auto c = load_config("/nonexistent/x.toml");
  REQUIRE_FALSE(c);
  CHECK_THAT(c.error().message, Catch::Contains("/nonexistent/x.toml"));
}

TEST_CASE("the config echo reads back to the same config and hash", "[eval][config]") {
  auto c = parse_config(
      "[run]\nset = \"sets/a.txt\"\narms = [\"alone\", \"sync\"]\nlanes = 5\n"
      "[supervisor]\nkind = \"vlm\"\napi = \"responses\"\nurls = [\"http://127.0.0.1:1\", \"http://127.0.0.1:2\"]\n"
      "model = \"m \\\"quoted\\\"\"\nkey_env = \"KEY\"\n"
      "[episode]\npolicy = \"pi05\"\ncontext = \"short\"\nlead_limit = 3\n"
      "[latency]\nprofile = \"paper-qwen\"\njudge_s = 12.5\njitter = 0.1\n",
      "a.toml");
  REQUIRE(c);
  auto back = parse_config(to_toml(*c), "echo");
  REQUIRE(back);
  CHECK(to_toml(*back) == to_toml(*c));
  CHECK(config_hash(*back) == config_hash(*c));
  CHECK(back->supervisor.vlm.model == "m \"quoted\"");
  CHECK(back->supervisor.vlm.urls.size() == 2);
  CHECK(back->episode.lead_limit == 3);
  CHECK(back->latency.judge_s == 12.5);
}

TEST_CASE("the faster schedules read back, reach the episode and change the hash, and off they leave it as it was",
          "[eval][config][overlap]") {
  auto plain = parse_config("[episode]\npolicy = \"cosmos\"\n", "a.toml");
  REQUIRE(plain);
  CHECK_THAT(to_toml(*plain), !Catch::Contains("overlap"));  // (the hashes of earlier runs stay valid)
  auto c = parse_config(
      "[episode]\noverlap = true\noverlap_observe_before_end_steps = 10\noverlap_seam = \"hold\"\n"
      "overlap_blend_steps = 3\noverlap_max_wait_steps = 5\noverlap_max_discards = 2\nspeculative_judge = true\n"
      "screen_while_judging = true\n[policy]\ncondition_on_prefix = false\n",
      "a.toml");
  REQUIRE(c);
  auto back = parse_config(to_toml(*c), "echo");
  REQUIRE(back);
  CHECK(to_toml(*back) == to_toml(*c));
  CHECK(config_hash(*back) == config_hash(*c));
  CHECK(config_hash(*c) != config_hash(*plain));
  CHECK(!back->policy.condition_on_prefix);
  const EpisodeConfig e = episode_config(*back, Arm::spotter, "PickLime", "pick the lime", 400);
  CHECK(e.overlap.enabled);
  CHECK(e.overlap.observe_before_end_steps == 10);
  CHECK(e.overlap.seam == SeamRule::hold);
  CHECK(e.overlap.blend_steps == 3);
  CHECK(e.overlap.max_wait_steps == 5);
  CHECK(e.overlap.max_discards == 2);
  CHECK(e.schedule.speculative_judge);
  CHECK(e.schedule.screen_while_judging);
  CHECK(message_of("[episode]\noverlap_seam = \"smooth\"\n") ==
        "configs/x.toml:2: episode.overlap_seam must be \"hold\" or \"blend\"");
  CHECK(message_of("[episode]\noverlap_blend_steps = 0\n") ==
        "configs/x.toml:2: episode.overlap_blend_steps must be in 1..1000 (got 0)");
  CHECK(message_of("[episode]\noverlap = \"yes\"\n") == "configs/x.toml:2: episode.overlap must be true or false");
  CHECK_THAT(
      message_of("[world]\nkind = \"remote\"\nurl = \"http://127.0.0.1:1\"\noracle_url = \"http://127.0.0.1:2\"\n"
                 "[episode]\noverlap = true\n"),
      Catch::Contains("episode.overlap with the scripted policy on a remote world is not supported"));
  // The supervision schedules are Spotter's: a baseline arm keeps the paper's.
  for (Arm baseline : {Arm::sync, Arm::vlm_led, Arm::oracle_retry}) {
    const EpisodeConfig b = episode_config(*back, baseline, "PickLime", "pick the lime", 400);
    CHECK(!b.schedule.speculative_judge);
    CHECK(!b.schedule.screen_while_judging);
    CHECK(b.overlap.enabled);  // (the policy's own schedule is every arm's)
  }
}

TEST_CASE("a policy server's settings read back, and change the hash", "[eval][config]") {
  auto c = parse_config(
      "[policy]\nkind = \"openpi\"\nurl = \"ws://gpu-3:8000\"\nlayout = \"droid\"\ncameras = [\"left\", \"wrist\"]\n"
      "action_dims = 8\nexecute_steps = 8\nkey_env = \"OPENPI_KEY\"\ntimeout_s = 5\n",
      "a.toml");
  REQUIRE(c);
  auto back = parse_config(to_toml(*c), "echo");
  REQUIRE(back);
  CHECK(to_toml(*back) == to_toml(*c));
  CHECK(back->policy.cameras == std::vector<std::string>{"left", "wrist"});
  CHECK(back->policy.execute_steps == 8);
  CHECK(back->policy.layout == "droid");
  EvalConfig other = *c;
  other.policy.layout = "libero";
  CHECK(config_hash(other) != config_hash(*c));
  other = *c;
  other.policy.key_env = "ANOTHER";  // where the key comes from changes no result
  CHECK(config_hash(other) == config_hash(*c));
  // The scripted policy's echo (and so every hash of earlier runs) holds none of the server settings.
  auto scripted = parse_config("[policy]\nurl = \"http://unused:1\"\n", "b.toml");
  REQUIRE(scripted);
  CHECK_THAT(to_toml(*scripted), !Catch::Contains("unused"));
}

TEST_CASE("the config echo never shows credentials of a URL, and they do not change the hash", "[eval][config]") {
  auto c = parse_config("[supervisor]\nurls = [\"http://user:s3cret@gpu-7:8000\"]\n", "a.toml");
  REQUIRE(c);
  CHECK(c->supervisor.vlm.urls.at(0) == "http://user:s3cret@gpu-7:8000");  // what requests go to
  const std::string echo = to_toml(*c);
  CHECK_THAT(echo, Catch::Contains("urls = [\"http://***@gpu-7:8000\"]"));
  CHECK_THAT(echo, !Catch::Contains("s3cret"));
  auto other = parse_config("[supervisor]\nurls = [\"http://user:other@gpu-7:8000\"]\n", "b.toml");
  REQUIRE(other);
  CHECK(config_hash(*other) == config_hash(*c));
}

TEST_CASE("the hash changes with what a result depends on, not with lanes, output, arms or the key", "[eval][config]") {
  const EvalConfig base;
  const std::string h = config_hash(base);
  EvalConfig same = base;
  same.run.lanes = 17;
  same.run.out = "elsewhere";
  same.run.arms = {Arm::sync};
  same.supervisor.vlm.key_env = "OTHER_KEY";
  CHECK(config_hash(same) == h);
  EvalConfig other = base;
  other.policy.missed_grasp = 0.31;
  CHECK(config_hash(other) != h);
  other = base;
  other.episode.lead_limit = 3;
  CHECK(config_hash(other) != h);
  other = base;
  other.latency.profile = eval::LatencyProfileName::paper_qwen;
  CHECK(config_hash(other) != h);
  other = base;
  other.run.set = "builtin:tabletop-quick";
  CHECK(config_hash(other) != h);
}

TEST_CASE("each arm's episode configuration is its documented schedule", "[eval][config]") {
  EvalConfig c;
  auto config = [&](Arm arm) { return episode_config(c, arm, "PickLime", "pick the lime", 300); };
  CHECK(config(Arm::alone_1x).step_budget == 300);
  CHECK(config(Arm::alone).step_budget == 540);
  CHECK(config(Arm::spotter).step_budget == 540);
  CHECK(config(Arm::spotter).lead_limit_chunks == 4);
  CHECK(config(Arm::spotter).screening_period_chunks == 2);
  CHECK(config(Arm::spotter).trigger == rules::TriggerMode::two_consecutive_flags);
  CHECK(config(Arm::spotter_short).trigger == rules::TriggerMode::one_flag);
  CHECK(config(Arm::spotter_short).repair.max_interventions == 3);
  CHECK(config(Arm::spotter_full).repair.max_interventions == 8);
  CHECK(config(Arm::no_screener).trigger == rules::TriggerMode::every_window);
  CHECK(config(Arm::sync).lead_limit_chunks == config(Arm::sync).screening_period_chunks);
  CHECK(config(Arm::vlm_led).trigger == rules::TriggerMode::every_window);
  CHECK(config(Arm::vlm_led).lead_limit_chunks == config(Arm::vlm_led).screening_period_chunks);
  CHECK(config(Arm::screener_retry).trigger == rules::TriggerMode::one_flag);
  c.episode.policy = eval::ChunkingPreset::pi05;
  c.episode.lead_limit = 7;
  CHECK(config(Arm::spotter).lead_limit_chunks == 7);
  CHECK(config(Arm::sync).lead_limit_chunks == 1);  // K = W for pi0.5
}

TEST_CASE("a refused base URL is the one message, not followed by a wrong second one", "[eval][config]") {
  const std::string message =
      message_of("[supervisor]\nkind = \"vlm\"\nmodel = \"m\"\nurls = [\"http://gpu-7:8000/?token=x\"]\n");
  CHECK_THAT(message, Catch::Contains("has a query string or a fragment"));
  CHECK_THAT(message, !Catch::Contains("needs supervisor.urls"));
}

TEST_CASE("the config echo writes control characters escaped and reads back to the same values", "[eval][config]") {
  auto c = parse_config("[run]\nset = \"sets/\\u001b[2Jx.txt\"\nout = \"out/\\u0007bell\"\n", "configs/x.toml");
  REQUIRE(c);
  CHECK(c->run.set == "sets/\x1b[2Jx.txt");
  const std::string echo = to_toml(*c);
  CHECK(echo.find('\x1b') == std::string::npos);
  CHECK(echo.find('\x07') == std::string::npos);
  CHECK_THAT(echo, Catch::Contains(R"(set = "sets/\u001B[2Jx.txt")"));
  auto back = parse_config(echo, "echo");
  REQUIRE(back);
  CHECK(back->run.set == c->run.set);
  CHECK(back->run.out == c->run.out);
  CHECK(config_hash(*back) == config_hash(*c));
}

TEST_CASE("a file name that cannot be read is quoted escaped, never raw to the terminal", "[eval][config]") {
  auto missing = load_config("/nonexistent/\x1b[2J\xff.toml");
  REQUIRE_FALSE(missing);
  CHECK_THAT(missing.error().message, Catch::Contains("cannot read /nonexistent/\\u001b[2J\\xff.toml"));
  CHECK(missing.error().message.find('\x1b') == std::string::npos);
}
