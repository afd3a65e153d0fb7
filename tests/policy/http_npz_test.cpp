// The HTTP + NPZ policy client against a fixture server that speaks the protocol with numpy (started by the test).
#include <catch2/catch.hpp>
#include <cmath>
#include <cstdio>

#include "co_test.hpp"
#include "policy/constant_image.hpp"
#include "policy/peak_memory.hpp"
#include "policy/python_server.hpp"
#include "spotter/backends/policy/http_npz_policy.hpp"
#include "spotter/codec/npz.hpp"

using namespace spotter;
using namespace spotter::policy;
using namespace spotter::npz;
using namespace spotter::transport;

namespace {

using test::constant_image;

/// Three 128 px cameras of constant brightness 51, 102 and 204 (means 0.2, 0.4, 0.8 of 255 at any size) and one arm.
Observation observation() {
  Observation o;
  o.images.push_back({"left", constant_image(128, 51)});
  o.images.push_back({"right", constant_image(128, 102)});
  o.images.push_back({"wrist", constant_image(128, 204)});
  ArmState arm;
  arm.ee_pose.translation() = Eigen::Vector3d(0.1, -0.2, 0.3);
  arm.aperture_mm = 40;
  o.arms.push_back(arm);
  return o;
}

test::PythonServer& server() {
  static test::PythonServer s("npz_policy_server.py");
  return s;
}

HttpNpzOptions options(const std::string& mode) {
  HttpNpzOptions o;
  o.base_url = server().http("/" + mode);
  o.num_queries = 3;
  o.seed = 1000;
  o.timeout = std::chrono::seconds(10);
  return o;
}

}  // namespace

CO_TEST_CASE("an inference round trip sends the observation as the server reads it and executes its selection",
             "[policy][npz]") {
  transport::HttpClient http(co.context.get_executor());
  for (const char* mode : {"ok", "meta"}) {
    CAPTURE(mode);
    HttpNpzPolicy<RealClock> policy(http, co.clock, options(mode));
    std::vector<PolicyAttempt> attempts;
    policy.observe_attempts([&](const PolicyAttempt& a) { attempts.push_back(a); });
    const Observation o = observation();
    for (int call = 0; call < 2; ++call) {
      auto chunk = co_await policy.infer(o, "pick the lime and place it on the plate");
      REQUIRE(chunk.has_value());
      REQUIRE(chunk->horizon() == 32);
      CHECK(chunk->execute_steps == 16);
      REQUIRE(chunk->actions.cols() == 7);
      // Row 0 echoes what the server read: the three images' brightness, the eef position, the selected seed.
      CHECK(chunk->actions(0, 0) == Approx(0.2));
      CHECK(chunk->actions(0, 1) == Approx(0.4));
      CHECK(chunk->actions(0, 2) == Approx(0.8));
      CHECK(chunk->actions(0, 3) == Approx(0.1));
      CHECK(chunk->actions(0, 4) == Approx(-0.2));
      CHECK(chunk->actions(0, 5) == Approx(0.3));
      CHECK(chunk->actions(0, 6) == 1000 + 3 * call + 1);  // candidate 1 (the middle one has the highest value)
      CHECK(chunk->actions(5, 2) == Approx(0.001 * 7 + 0.1));
      // The fixture reports 42.1 ms whatever it took: taken as the inference's time only if the round trip was
      // longer (a server time beyond the round trip is the report's fault).
      REQUIRE(!attempts.empty());
      REQUIRE(attempts.back().server_time.has_value());
      CHECK(to_seconds(*attempts.back().server_time) == Approx(0.0421));
      CHECK(chunk->server_time.has_value() == !attempts.back().server_time_exceeds());
    }
    REQUIRE(attempts.size() == 2);
    CHECK(attempts[0].status == 200);
    CHECK(attempts[0].error.empty());
    CHECK(policy.counters().calls == 2);
    CHECK(policy.counters().failures == 0);
  }
  HttpNpzPolicy<RealClock> health(http, co.clock, options("ok"));
  CHECK((co_await health.health()).has_value());
}

CO_TEST_CASE("a 12-D pi0.5 reply keeps the arm's 7 dimensions for a one-arm world", "[policy][npz]") {
  transport::HttpClient http(co.context.get_executor());
  HttpNpzOptions o = options("dims12");
  o.action_dims = 12;
  o.keep_dims = 7;
  o.execute_steps = 25;
  HttpNpzPolicy<RealClock> policy(http, co.clock, o);
  auto chunk = co_await policy.infer(observation(), "open the drawer");
  REQUIRE(chunk.has_value());
  CHECK(chunk->actions.cols() == 7);
  CHECK(chunk->execute_steps == 25);
  o.action_dims = 7;  // a server that sends 12-D where 7-D are expected is refused
  HttpNpzPolicy<RealClock> wrong(http, co.clock, o);
  auto refused = co_await wrong.infer(observation(), "open the drawer");
  REQUIRE_FALSE(refused.has_value());
  CHECK_THAT(refused.error().message, Catch::Contains("'actions' are 12-D; 7-D were expected"));
}

CO_TEST_CASE(
    "429 is retried once with the same request id and a server that stays unavailable fails after two attempts",
    "[policy][npz]") {
  transport::HttpClient http(co.context.get_executor());
  HttpNpzPolicy<RealClock> busy(http, co.clock, options("busy"));
  std::vector<long> statuses;
  busy.observe_attempts([&](const PolicyAttempt& a) { statuses.push_back(a.status); });
  auto chunk = co_await busy.infer(observation(), "pick the lime");
  REQUIRE(chunk.has_value());
  CHECK(statuses == std::vector<long>{429, 200});  // the server counted the retry under the same request_id

  HttpNpzPolicy<RealClock> down(http, co.clock, options("unavailable"));
  auto failed = co_await down.infer(observation(), "pick the lime");
  REQUIRE_FALSE(failed.has_value());
  CHECK(failed.error().code == errc::unavailable);
  CHECK_THAT(failed.error().message, Catch::Contains("HTTP 503"));
  CHECK(down.counters().attempts == 2);
  CHECK(down.counters().failures == 1);

  HttpNpzOptions absent = options("ok");
  absent.base_url = "http://127.0.0.1:1";  // nothing listens on port 1: refused, retried once
  HttpNpzPolicy<RealClock> nobody(http, co.clock, absent);
  auto refused_connection = co_await nobody.infer(observation(), "pick the lime");
  REQUIRE_FALSE(refused_connection.has_value());
  CHECK(refused_connection.error().code == errc::unavailable);
  CHECK(nobody.counters().attempts == 2);

  HttpNpzPolicy<RealClock> bad(http, co.clock, options("bad_request"));
  auto refused = co_await bad.infer(observation(), "pick the lime");
  REQUIRE_FALSE(refused.has_value());
  CHECK(refused.error().code == errc::invalid_reply);
  CHECK_THAT(refused.error().message, Catch::Contains("num_queries out of range"));
  CHECK(bad.counters().attempts == 1);  // a 400 is not retried
}

CO_TEST_CASE("npz: sample() returns every candidate with the caller's seeds, its values and, asked, its futures",
             "[policy][npz]") {
  transport::HttpClient http(co.context.get_executor());
  HttpNpzPolicy<RealClock> policy(http, co.clock, options("ok"));
  const Observation o = observation();
  const NpzSampling with_futures{5000, 4, true};
  auto drawn = co_await policy.sample(o, "pick the lime", with_futures);
  REQUIRE(drawn.has_value());
  REQUIRE(drawn->chunks.size() == 4);
  CHECK(drawn->seeds == std::vector<std::int64_t>{5000, 5001, 5002, 5003});
  CHECK(drawn->values == std::vector<double>{-1.5, -0.5, -0.5, -1.5});
  CHECK(drawn->selected_index == 1);
  REQUIRE(drawn->futures.size() == 4);
  for (std::size_t k = 0; k < 4; ++k) {
    CAPTURE(k);
    CHECK(drawn->chunks[k].actions(0, 6) == 5000.0 + static_cast<double>(k));  // candidate k's own seed
    CHECK(drawn->chunks[k].execute_steps == 16);
    REQUIRE(drawn->futures[k].size() == 1);  // the fixture's one future_image per candidate
    CHECK(drawn->futures[k][0].width == 16);
    CHECK(drawn->futures[k][0].rgb[0] == 20 * k);
  }
  const NpzSampling without{7000, 2, false};
  auto plain = co_await policy.sample(o, "pick the lime", without);
  REQUIRE(plain.has_value());
  CHECK(plain->futures.empty());
  // infer()'s own seeds are not moved by sample(): its first call still draws from options.seed.
  auto chunk = co_await policy.infer(o, "pick the lime");
  REQUIRE(chunk.has_value());
  CHECK(chunk->actions(0, 6) == 1001);
  CHECK(policy.counters().calls == 3);
  // The same retry and checks as infer(): a 429 is retried once, a reply of the wrong width refused.
  HttpNpzPolicy<RealClock> busy(http, co.clock, options("busy"));
  std::vector<long> statuses;
  busy.observe_attempts([&](const PolicyAttempt& a) { statuses.push_back(a.status); });
  auto retried = co_await busy.sample(o, "pick the lime", without);
  REQUIRE(retried.has_value());
  CHECK(statuses == std::vector<long>{429, 200});
  HttpNpzPolicy<RealClock> narrow(http, co.clock, options("wrong_dims"));
  auto refused = co_await narrow.sample(o, "pick the lime", without);
  REQUIRE_FALSE(refused.has_value());
  CHECK(refused.error().code == errc::invalid_reply);
  CHECK(narrow.counters().refused == 1);
  CHECK(narrow.counters().failures == 1);
}

CO_TEST_CASE("a reply slower than the call's deadline is never executed", "[policy][npz]") {
  transport::HttpClient http(co.context.get_executor());
  HttpNpzOptions o = options("slow");
  o.timeout = std::chrono::milliseconds(300);  // the fixture answers after 2 s
  HttpNpzPolicy<RealClock> policy(http, co.clock, o);
  auto chunk = co_await policy.infer(observation(), "pick the lime");
  REQUIRE_FALSE(chunk.has_value());
  CHECK(chunk.error().code == errc::timeout);
  CHECK(policy.counters().failures == 1);
}

CO_TEST_CASE("replies with wrong shapes, NaN, another request's id or a malicious archive are refused",
             "[policy][npz]") {
  transport::HttpClient http(co.context.get_executor());
  const std::vector<std::pair<std::string, std::string>> cases{
      {"nan", "non-finite action (candidate 1, step 3, dimension 2)"},
      {"wrong_dims", "'actions' are 6-D; 7-D were expected"},
      {"wrong_rank", "'actions' has 2 dimensions"},
      {"other_request", "answers request 'someone-else'"},
      {"bad_version", "'protocol_version' is 1, not 2"},
      // What the reference's own reply validator refuses, field by field.
      {"float32", "'actions' is <f4, not float64"},
      {"inf_values", "'values' holds a value that is not finite"},
      {"no_kind", "the reply's metadata has no 'kind'"},
      {"no_request_id", "the reply's metadata has no 'request_id'"},
      {"no_protocol_version", "the reply's metadata has no 'protocol_version'"},
      {"no_selected_index", "the reply's metadata has no 'selected_index'"},
      {"no_elapsed", "the reply's metadata has no 'elapsed_seconds'"},
      // Over the 16 MB limit: invalid, not unavailable, so not retried; a declared length is refused at once.
      {"oversized", "larger than 16777216 bytes"},
      {"huge_length", "larger than 16777216 bytes"},
      {"long_header", "headers are over the limit"},
      {"not_npz", "not a valid NPZ archive"},
      {"bomb", "inflates to more than"},
      {"object", "object arrays are refused"},
      {"fortran", "Fortran-order arrays are refused"},
      {"truncated", "not a valid NPZ archive"},
  };
  for (const auto& [mode, words] : cases) {
    CAPTURE(mode);
    HttpNpzPolicy<RealClock> policy(http, co.clock, options(mode));
    auto chunk = co_await policy.infer(observation(), "pick the lime");
    REQUIRE_FALSE(chunk.has_value());
    CHECK(chunk.error().code == errc::invalid_reply);
    CHECK_THAT(chunk.error().message, Catch::Contains(words));
    CHECK(policy.counters().attempts == 1);
  }
}

CO_TEST_CASE("a server time beyond the round trip is reported as such, never as the inference's time",
             "[policy][npz]") {
  transport::HttpClient http(co.context.get_executor());
  HttpNpzPolicy<RealClock> policy(http, co.clock, options("slower_than_rtt"));  // reports 30 s, answers at once
  std::vector<PolicyAttempt> attempts;
  policy.observe_attempts([&](const PolicyAttempt& a) { attempts.push_back(a); });
  auto chunk = co_await policy.infer(observation(), "pick the lime");
  REQUIRE(chunk.has_value());
  CHECK_FALSE(chunk->server_time.has_value());
  REQUIRE(attempts.size() == 1);
  CHECK(attempts[0].server_time_exceeds());
  Trace trace;
  policy_attempts_into(trace, co.clock)(attempts[0]);
  REQUIRE(trace.events().size() == 1);
  CHECK_THAT(trace.events()[0].detail, Catch::Contains("the server reports 30000.0 ms, more than the round trip"));
}

CO_TEST_CASE("an observation without a configured camera or arm fails before anything is sent", "[policy][npz]") {
  transport::HttpClient http(co.context.get_executor());
  HttpNpzOptions o = options("ok");
  o.wrist_camera = "gripper";
  HttpNpzPolicy<RealClock> policy(http, co.clock, o);
  std::vector<PolicyAttempt> attempts;
  policy.observe_attempts([&](const PolicyAttempt& a) { attempts.push_back(a); });
  auto chunk = co_await policy.infer(observation(), "pick the lime");
  REQUIRE_FALSE(chunk.has_value());
  CHECK(chunk.error().code == errc::invalid_input);
  CHECK_THAT(chunk.error().message, Catch::Contains("no image from camera 'gripper'"));
  Observation armless = observation();
  armless.arms.clear();
  HttpNpzPolicy<RealClock> second(http, co.clock, options("ok"));
  auto no_arm = co_await second.infer(armless, "pick the lime");
  REQUIRE_FALSE(no_arm.has_value());
  CHECK_THAT(no_arm.error().message, Catch::Contains("no arm 0"));
  CHECK(attempts.empty());
}

CO_TEST_CASE("a reply at the 16 MB limit raises peak memory by the limit, not a multiple of it", "[policy][npz]") {
  if (!test::peak_memory_measurable) co_return;  // measured in the plain build (test.sh)
  transport::HttpClient http(co.context.get_executor());
  HttpNpzPolicy<RealClock> policy(http, co.clock, options("at_limit"));  // valid, 16 MB less 64 KB, stored
  auto warm = co_await policy.infer(observation(), "pick the lime");     // the allocator's first growth
  REQUIRE(warm.has_value());
  REQUIRE(test::reset_peak());
  const long before = test::status_kib("VmRSS:");
  auto chunk = co_await policy.infer(observation(), "pick the lime");
  const long peak = test::status_kib("VmHWM:");
  REQUIRE(chunk.has_value());
  REQUIRE(before > 0);
  const double raised_mb = (peak - before) / 1024.0;
  std::printf("peak memory of one call with a reply at the 16 MB limit: +%.1f MB\n", raised_mb);
  CHECK(raised_mb < 16 + 4);  // the body once; the future images it holds are never inflated
}

TEST_CASE("a request the reference would refuse is refused before it is sent, naming the field", "[policy][npz]") {
  NpzInferRequest r;
  r.request_id = "spotter-0";
  r.task_description = "pick the lime";
  r.num_queries = 4;
  r.primary = r.secondary = r.wrist = test::constant_image(224, 10);
  r.proprio.assign(9, 0.0);
  r.seed = 9223372036854775807ull - 4;  // 2^63 - 1 - K: the largest the reference takes
  CHECK(encode_infer_request(r).has_value());
  const auto refused = [](const NpzInferRequest& bad, const char* words) {
    auto e = encode_infer_request(bad);
    REQUIRE_FALSE(e);
    CHECK(e.error().code == errc::invalid_input);
    CHECK_THAT(e.error().message, Catch::Contains(words));
  };
  NpzInferRequest bad = r;
  bad.seed += 1;
  refused(bad, "seed must be at most 2^63 - 1 - 4");
  bad = r;
  bad.task_description = "pick \xff lime";
  refused(bad, "task_description is not valid UTF-8 (byte 5)");
  bad = r;
  bad.proprio[3] = std::nan("");
  refused(bad, "proprio[3] is not finite");
  bad = r;
  bad.denoising_steps = 0;
  refused(bad, "num_denoising_steps_action must be 1-100");
}

namespace {
/// A frozen prefix of `d` rows and a continuation of 3, each value distinct and in the server's 7 dimensions.
ActionPrefix npz_prefix(int d) {
  ActionPrefix p;
  p.actions =
      Eigen::MatrixXd::NullaryExpr(d, 7, [](Eigen::Index r, Eigen::Index c) { return 0.5 + 0.01 * r + 0.1 * c; });
  p.continuation = Eigen::MatrixXd::Constant(3, 7, -0.25);
  return p;
}
}  // namespace

CO_TEST_CASE("npz: a server that declares rtc_prefix gets the prefix and keeps it, and others never see it",
             "[policy][npz][rtc]") {
  transport::HttpClient http(co.context.get_executor());
  HttpNpzOptions o = options("rtc");
  o.condition_on_prefix = true;
  HttpNpzPolicy<RealClock> policy(http, co.clock, o);
  CHECK_FALSE(policy.conditions_on_prefix());                          // nothing is known before /health answered
  auto first = co_await policy.infer(observation(), "pick the lime");  // asks /health once, first
  REQUIRE(first.has_value());
  REQUIRE(policy.conditions_on_prefix());
  const ActionPrefix prefix = npz_prefix(4);
  auto chunk = co_await policy.infer(observation(), "pick the lime", prefix);
  REQUIRE(chunk.has_value());
  // The fixture's rows t < inference_delay are the left-over's (the prefix), the rest its own.
  CHECK(chunk->actions.topRows(4).isApprox(prefix.actions));
  CHECK(chunk->actions(5, 2) == Approx(0.001 * 7 + 0.1));

  // Not declared (the reference's /health), not asked for, or a column cut: plain requests, which the strict
  // fixture accepts (it refuses prev_chunk_left_over in every mode but rtc).
  struct Case {
    const char* mode;
    bool condition;
    int action_dims;
  };
  for (const Case c : {Case{"ok", true, 7}, Case{"rtc", false, 7}, Case{"dims12", true, 12}}) {
    CAPTURE(c.mode, c.condition, c.action_dims);
    HttpNpzOptions plain = options(c.mode);
    plain.condition_on_prefix = c.condition;
    plain.action_dims = c.action_dims;
    HttpNpzPolicy<RealClock> other(http, co.clock, plain);
    REQUIRE((co_await other.health()).has_value());
    CHECK_FALSE(other.conditions_on_prefix());
    auto reply = co_await other.infer(observation(), "pick the lime", prefix);
    REQUIRE(reply.has_value());
    CHECK(reply->actions(0, 0) == Approx(0.2));  // row 0 is the fixture's echo of the images, not the prefix
  }
}

CO_TEST_CASE("npz: a prefix that is not finite or of the wrong size fails before anything is sent",
             "[policy][npz][rtc]") {
  transport::HttpClient http(co.context.get_executor());
  HttpNpzOptions o = options("rtc");
  o.condition_on_prefix = true;
  HttpNpzPolicy<RealClock> policy(http, co.clock, o);
  std::vector<PolicyAttempt> attempts;
  policy.observe_attempts([&](const PolicyAttempt& a) { attempts.push_back(a); });
  REQUIRE((co_await policy.health()).has_value());
  ActionPrefix nan = npz_prefix(2);
  nan.actions(1, 3) = std::nan("");
  auto refused = co_await policy.infer(observation(), "pick the lime", nan);
  REQUIRE_FALSE(refused.has_value());
  CHECK_THAT(refused.error().message, Catch::Contains("non-finite action (row 1, dimension 3)"));
  ActionPrefix narrow;
  narrow.actions = Eigen::MatrixXd::Zero(2, 6);
  refused = co_await policy.infer(observation(), "pick the lime", narrow);
  REQUIRE_FALSE(refused.has_value());
  CHECK_THAT(refused.error().message, Catch::Contains("the prefix is 6-D; the server's actions are 7-D"));
  CHECK(attempts.empty());
}

TEST_CASE("npz: /health declares rtc_prefix only as a JSON true", "[policy][npz][rtc]") {
  CHECK(declares_rtc_prefix(R"({"status":"ok","rtc_prefix":true})"));
  CHECK_FALSE(declares_rtc_prefix(R"({"status":"ok"})"));
  CHECK_FALSE(declares_rtc_prefix(R"({"rtc_prefix":"true"})"));
  CHECK_FALSE(declares_rtc_prefix(R"({"rtc_prefix":1})"));
  CHECK_FALSE(declares_rtc_prefix("OK\n"));
  CHECK_FALSE(declares_rtc_prefix(R"([true])"));
}

TEST_CASE("npz: every candidate's actions, and the imagined futures only when asked for", "[policy][npz]") {
  // A reply of 3 candidates of 2 steps x 7, candidate k's entries all k + step / 10; the server selected 1; and
  // one imagined image per candidate (2 x 1 px, candidate k's bytes all 10 k).
  std::vector<double> actions;
  for (int k = 0; k < 3; ++k)
    for (int step = 0; step < 2; ++step)
      for (int d = 0; d < 7; ++d) actions.push_back(k + step / 10.0);
  std::string future;
  for (int k = 0; k < 3; ++k) future += std::string(2 * 1 * 3, static_cast<char>(10 * k));
  std::string seeds;
  for (std::int64_t seed : {7, 8, 9}) seeds.append(reinterpret_cast<const char*>(&seed), 8);
  // `future_shape` empty: a reply without the future array.
  const auto body = [&](std::vector<std::int64_t> future_shape) {
    std::vector<npz::NamedArray> arrays{
        {"__metadata__", npz::Array::from_text(R"({"kind":"inference_response","protocol_version":2,)"
                                               R"("request_id":"r1","selected_index":1,"elapsed_seconds":0.5})")},
        {"actions", npz::Array::from_doubles(actions, {3, 2, 7})},
        {"values", npz::Array::from_doubles({0.1, 0.9, 0.4}, {3})},
        {"seeds", npz::Array::from_bytes(npz::DType::i8, {3}, seeds)}};
    if (!future_shape.empty())
      arrays.push_back(
          {"future_primary_image", npz::Array::from_bytes(npz::DType::u1, std::move(future_shape), future)});
    auto packed = npz::write_npz(arrays);
    REQUIRE(packed);
    return *packed;
  };
  NpzReplyCheck check{"r1", 3, 7, "the test's server"};
  auto plain = decode_infer_reply(body({3, 1, 2, 3}), check);
  REQUIRE(plain);
  REQUIRE(plain->candidates.size() == 3);
  CHECK(plain->candidates[2](1, 6) == Approx(2.1));
  CHECK(plain->actions == plain->candidates[1]);  // the selection, as before
  CHECK(plain->futures.empty());                  // counted, never inflated
  check.keep_futures = true;
  auto with_futures = decode_infer_reply(body({3, 1, 2, 3}), check);
  REQUIRE(with_futures);
  REQUIRE(with_futures->futures.size() == 3);
  CHECK(with_futures->future_names == std::vector<std::string>{"future_primary_image"});
  const Image& image = with_futures->futures[2].at(0);
  CHECK(image.width == 2);
  CHECK(image.height == 1);
  CHECK(image.rgb[5] == 20);
  // Asked of a server that imagines nothing: no futures at all, not one empty list per candidate.
  auto none = decode_infer_reply(body({}), check);
  REQUIRE(none);
  CHECK(none->futures.empty());
  CHECK(none->future_names.empty());
  // A future that is not one image per candidate is the server's error, named.
  auto wrong = decode_infer_reply(body({1, 3, 2, 3}), check);
  REQUIRE_FALSE(wrong);
  CHECK_THAT(wrong.error().message, Catch::Contains("'future_primary_image' is not uint8 [3, H, W, 3]"));
}
