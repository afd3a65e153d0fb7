// Value types: result<T>, JSON escaping, trace JSONL and the trace summary.
#include <catch2/catch.hpp>
#include <sstream>
#include <type_traits>

#include "spotter/codec/json_escape.hpp"
#include "spotter/codec/trace_jsonl.hpp"
#include "spotter/core/error.hpp"
#include "spotter/core/trace_summary.hpp"

using namespace spotter;

TEST_CASE("result<T> holds a value or an error", "[core]") {
  result<int> three = 3;
  REQUIRE(three);
  CHECK(*three == 3);
  result<int> bad = fail(errc::invalid_reply, "field 'verdict' missing");
  REQUIRE_FALSE(bad);
  CHECK(bad.error().describe() == "invalid_reply: field 'verdict' missing");
  result<void> fine = ok();
  CHECK(fine.has_value());
  result<void> broken = fail(errc::timeout, "late");
  CHECK_FALSE(broken);
  CHECK(broken.error().code == errc::timeout);
  result<double> passed_on = unexpected{bad.error()};  // std::unexpected's spelling
  CHECK(passed_on.error().message == "field 'verdict' missing");
  // A success is always written: a result nobody set does not compile.
  STATIC_REQUIRE_FALSE(std::is_default_constructible_v<result<int>>);
  STATIC_REQUIRE_FALSE(std::is_default_constructible_v<result<void>>);
}

TEST_CASE("JSON strings are escaped per RFC 8259", "[core]") {
  CHECK(json_string("plain") == "\"plain\"");
  CHECK(json_string("a\"b\\c") == "\"a\\\"b\\\\c\"");
  CHECK(json_string("line\nnext\ttab") == "\"line\\nnext\\ttab\"");
  CHECK(json_string(std::string("\x01", 1)) == "\"\\u0001\"");
  CHECK(json_string("grün") == "\"grün\"");
}

TEST_CASE("trace events are written as one JSON object per line", "[core][trace]") {
  Trace trace;
  auto id = trace.begin(EventKind::screening, seconds(1), 3, 4);
  trace.end(id, std::chrono::milliseconds(1250)).detail = "risk \"7\"";
  trace.instant(EventKind::flag, std::chrono::milliseconds(1250), "risk 7 >= 3", 3, 4);
  std::ostringstream out;
  write_jsonl(out, trace, "PickLime:500:0");
  const std::string text = out.str();
  CHECK(std::count(text.begin(), text.end(), '\n') == 2);
  CHECK(text.find(R"({"episode":"PickLime:500:0","kind":"screening","t0_s":1.000000,"t1_s":1.250000,)") == 0);
  CHECK(text.find(R"("chunks":[3,4])") != std::string::npos);
  CHECK(text.find(R"("detail":"risk \"7\""})") != std::string::npos);
}

TEST_CASE("the summary derives sync-equivalent and hidden time from the spans", "[core][trace]") {
  Trace t;
  using std::chrono::milliseconds;
  auto span = [&](EventKind k, int a, int b, bool in_repair = false) {
    auto id = t.begin(k, milliseconds(a));
    t[id].in_repair = in_repair;
    t[id].attempt = 1;
    t.end(id, milliseconds(b));
  };
  span(EventKind::inference, 0, 0);
  span(EventKind::execution, 0, 800);
  span(EventKind::screening, 800, 1500);  // hidden behind chunk 2
  span(EventKind::inference, 800, 800);
  span(EventKind::execution, 800, 1600);
  span(EventKind::judge_call, 1500, 2600);
  span(EventKind::lead_pause, 1600, 2600);  // the policy waited for the judge: not hidden
  span(EventKind::repair_pause, 2600, 3000);
  span(EventKind::repair_segment, 2600, 3000, true);
  t.instant(EventKind::verdict, milliseconds(2600)).steps = 16;
  t.instant(EventKind::episode_end, milliseconds(3000));
  const TraceSummary s = summarize(t);
  CHECK(s.wall_s == Approx(3.0));
  CHECK(s.policy_busy_s == Approx(1.6));
  CHECK(s.lead_pause_s == Approx(1.0));
  CHECK(s.supervision_s == Approx(1.8));
  CHECK(s.sync_equivalent_s == Approx(3.8));  // 3.0 - 1.0 waited + 1.8 of supervision
  CHECK(s.hidden_supervision_s == Approx(0.8));
  CHECK(s.repairs == 1);
  CHECK(s.stale_steps_max == 16);
  CHECK(s.judge_calls == 1);
  CHECK(s.screen_calls == 1);
}
