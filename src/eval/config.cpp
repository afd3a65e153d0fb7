// The evaluation config: TOML through toml++, every key checked and named with its file and line.
#include "spotter/eval/config.hpp"

#include <fmt/format.h>

#include <toml++/toml.h>
#include <cmath>

#include "spotter/backends/heuristic/judge_choices.hpp"
#include "spotter/backends/latency/latency.hpp"
#include "spotter/codec/fnv1a.hpp"
#include "spotter/codec/utf8.hpp"
#include "spotter/eval/examples.hpp"
#include "spotter/io/read_file.hpp"
#include "spotter/transport/url.hpp"
#include "spotter/transport/websocket.hpp"
#include "toml_text.hpp"

namespace spotter::eval {
namespace {

/// One table of the file: typed reads that remember what was read, so that every other key is reported.
class Section {
 public:
  Section(const toml::table* table, std::string prefix, const std::string& file, std::vector<std::string>& errors)
      : table_(table), prefix_(std::move(prefix)), file_(file), errors_(errors) {}

  bool present() const { return table_ != nullptr; }

  void string(const char* key, std::string& out, std::initializer_list<const char*> choices = {}) {
    const toml::node* n = take(key);
    if (n == nullptr) return;
    const auto* v = n->as_string();
    if (v == nullptr) return error(*n, key, "must be a string");
    const std::string value = v->get();
    if (choices.size() > 0) {
      std::string listed;
      bool ok = false;
      for (std::size_t i = 0; i < choices.size(); ++i) {
        if (i > 0) listed += i + 1 == choices.size() ? " or " : ", ";
        listed += fmt::format("\"{}\"", choices.begin()[i]);
        ok = ok || value == choices.begin()[i];
      }
      if (!ok) return error(*n, key, "must be " + listed);
    }
    out = value;
  }
  void strings(const char* key, std::vector<std::string>& out) {
    const toml::node* n = take(key);
    if (n == nullptr) return;
    const auto* a = n->as_array();
    if (a == nullptr) return error(*n, key, "must be an array of strings");
    std::vector<std::string> values;
    for (const auto& item : *a) {
      const auto* s = item.as_string();
      if (s == nullptr) return error(item, key, "must be an array of strings");
      values.push_back(s->get());
    }
    out = std::move(values);
  }
  /// Base URLs of servers: each checked (http(s), a host, no query string or fragment); shown redacted.
  void urls(const char* key, std::vector<std::string>& out) {
    const toml::node* n = take(key);
    if (n == nullptr) return;
    const auto* a = n->as_array();
    if (a == nullptr) return error(*n, key, "must be an array of base URLs");
    std::vector<std::string> values;
    for (const auto& item : *a) {
      const auto* s = item.as_string();
      if (s == nullptr) return error(item, key, "must be an array of base URLs");
      auto url = transport::check_base_url(s->get());
      if (!url) return error(item, key, url.error().message);
      values.push_back(std::move(*url));
    }
    out = std::move(values);
  }
  void boolean(const char* key, bool& out) {
    const toml::node* n = take(key);
    if (n == nullptr) return;
    const auto* v = n->as_boolean();
    if (v == nullptr) return error(*n, key, "must be true or false");
    out = v->get();
  }
  void integer(const char* key, int& out, long long min, long long max) {
    std::optional<int> v;
    optional_integer(key, v, min, max);
    if (v) out = *v;
  }
  void optional_integer(const char* key, std::optional<int>& out, long long min, long long max) {
    const toml::node* n = take(key);
    if (n == nullptr) return;
    const auto* v = n->as_integer();
    if (v == nullptr) return error(*n, key, fmt::format("must be a whole number in {}..{}", min, max));
    if (v->get() < min || v->get() > max)
      return error(*n, key, fmt::format("must be in {}..{} (got {})", min, max, v->get()));
    out = static_cast<int>(v->get());
  }
  void number(const char* key, double& out, double min, double max) {
    std::optional<double> v;
    optional_number(key, v, min, max);
    if (v) out = *v;
  }
  void optional_number(const char* key, std::optional<double>& out, double min, double max) {
    const toml::node* n = take(key);
    if (n == nullptr) return;
    std::optional<double> value;
    if (const auto* f = n->as_floating_point()) value = f->get();
    if (const auto* i = n->as_integer()) value = static_cast<double>(i->get());
    if (!value || !std::isfinite(*value))
      return error(*n, key, fmt::format("must be a number in [{:g}, {:g}]", min, max));
    if (*value < min || *value > max)
      return error(*n, key, fmt::format("must be in [{:g}, {:g}] (got {:g})", min, max, *value));
    out = *value;
  }
  /// One of E's names, refused with the list of them ("must be "a", "b" or "c"").
  template <NamedEnum E>
  void choice(const char* key, E& out) {
    const toml::node* n = take(key);
    if (n == nullptr) return;
    const auto* s = n->as_string();
    if (s == nullptr) return error(*n, key, "must be a string");
    const auto value = from_string<E>(s->get());
    if (!value) {
      std::string listed;
      const auto& names = enum_names<E>::names;
      for (std::size_t i = 0; i < names.size(); ++i)
        listed += fmt::format("{}\"{}\"", i == 0 ? "" : i + 1 == names.size() ? " or " : ", ", names[i]);
      return error(*n, key, "must be " + listed);
    }
    out = *value;
  }
  template <NamedEnum E>
  void named(const char* key, E& out) {
    const toml::node* n = take(key);
    if (n == nullptr) return;
    const auto* s = n->as_string();
    const auto value = s == nullptr ? std::nullopt : from_string<E>(s->get());
    if (!value) return error(*n, key, "must be " + choices_text<E>());
    out = *value;
  }
  void arms(const char* key, std::vector<Arm>& out) {
    const toml::node* n = take(key);
    if (n == nullptr) return;
    const auto* a = n->as_array();
    if (a == nullptr || a->empty()) return error(*n, key, "must be a non-empty array of arm names");
    std::vector<Arm> arms;
    for (const auto& item : *a) {
      const auto* s = item.as_string();
      const auto arm = s == nullptr ? std::nullopt : from_string<Arm>(s->get());
      if (!arm) return error(item, key, "has an unknown arm (known: " + choices_text<Arm>() + ")");
      for (Arm earlier : arms)
        if (earlier == *arm) return error(item, key, "names " + s->get() + " twice");
      arms.push_back(*arm);
    }
    out = std::move(arms);
  }
  /// A sub-table (absent: a Section that reads nothing).
  Section table(const char* key) {
    const toml::node* n = take(key);
    if (n == nullptr) return Section(nullptr, path(key), file_, errors_);
    if (!n->is_table()) {
      error(*n, key, "must be a table");
      return Section(nullptr, path(key), file_, errors_);
    }
    return Section(n->as_table(), path(key), file_, errors_);
  }
  /// Every key that was not read is an error.
  void finish() {
    if (table_ == nullptr) return;
    for (const auto& [key, node] : *table_) {
      bool read = false;
      for (const auto& k : read_) read = read || k == key.str();
      if (!read)
        errors_.push_back(fmt::format("{}:{}: unknown key {}", file_, node.source().begin.line, path(key.str())));
    }
  }

 private:
  std::string path(std::string_view key) const {
    return prefix_.empty() ? std::string(key) : prefix_ + "." + std::string(key);
  }
  const toml::node* take(const char* key) {
    if (table_ == nullptr) return nullptr;
    read_.emplace_back(key);
    return table_->get(key);
  }
  void error(const toml::node& n, const char* key, const std::string& what) {
    errors_.push_back(fmt::format("{}:{}: {} {}", file_, n.source().begin.line, path(key), what));
  }

  const toml::table* table_;
  std::string prefix_;
  const std::string& file_;
  std::vector<std::string>& errors_;
  std::vector<std::string> read_;
};

std::string join(const std::vector<std::string>& lines) {
  std::string out;
  for (const auto& l : lines) out += (out.empty() ? "" : "\n") + l;
  return out;
}

using detail::toml_quoted;

}  // namespace

result<EvalConfig> parse_config(std::string_view text, const std::string& source) {
  toml::table document;
  try {
    document = toml::parse(text, source);
  } catch (const toml::parse_error& e) {
    return fail(errc::invalid_input,
                fmt::format("{}:{}: {}", source, e.source().begin.line, std::string(e.description())));
  }
  EvalConfig c;
  c.source = source;
  std::vector<std::string> errors;
  Section root(&document, "", source, errors);

  Section run = root.table("run");
  run.string("set", c.run.set);
  run.arms("arms", c.run.arms);
  run.integer("lanes", c.run.lanes, 1, 256);
  run.string("out", c.run.out);
  run.number("deadline_s", c.run.deadline_s, 0, 1e7);
  run.finish();

  Section world = root.table("world");
  world.choice("kind", c.world.kind);
  world.integer("image_px", c.world.image_px, 64, 512);
  world.string("url", c.world.url);
  world.string("oracle_url", c.world.oracle_url);
  world.number("timeout_s", c.world.timeout_s, 0.01, 3600);
  world.finish();
  if (c.world.kind == WorldKind::remote)
    for (const auto& [field, url] : {std::pair{"url", &c.world.url}, std::pair{"oracle_url", &c.world.oracle_url}}) {
      if (url->empty())
        errors.push_back(
            fmt::format("{}: world.kind = \"remote\" needs world.{} = \"http://host:port\"", source, field));
      else if (auto checked = transport::check_base_url(*url); !checked)
        errors.push_back(fmt::format("{}: world.{}: {}", source, field, checked.error().message));
    }

  Section policy = root.table("policy");
  policy.choice("kind", c.policy.kind);
  policy.number("missed_grasp", c.policy.missed_grasp, 0, 1);
  policy.number("premature_release", c.policy.premature_release, 0, 1);
  policy.number("wrong_object", c.policy.wrong_object, 0, 1);
  policy.number("stops_early", c.policy.stops_early, 0, 1);
  policy.number("retry_by_chance", c.policy.retry_by_chance, 0, 1);
  policy.string("url", c.policy.url);
  policy.number("timeout_s", c.policy.timeout_s, 0.01, 3600);
  policy.integer("num_queries", c.policy.num_queries, 1, 32);
  policy.integer("image_px", c.policy.image_px, 16, 1024);
  policy.integer("action_dims", c.policy.action_dims, 1, 64);
  policy.integer("keep_dims", c.policy.keep_dims, 1, 64);
  policy.optional_integer("execute_steps", c.policy.execute_steps, 1, 1000);
  policy.string("layout", c.policy.layout, {"libero", "droid", "aloha", "robotwin"});
  policy.strings("cameras", c.policy.cameras);
  policy.string("key_env", c.policy.key_env);
  policy.boolean("compress", c.policy.compress);
  policy.boolean("condition_on_prefix", c.policy.condition_on_prefix);
  policy.finish();
  if (c.policy.kind != PolicyKind::scripted) {
    const bool openpi = c.policy.kind == PolicyKind::openpi;
    const char* scheme = openpi ? "ws://" : "http";
    if (c.policy.url.rfind(scheme, 0) != 0)
      errors.push_back(fmt::format("{}: policy.kind = \"{}\" needs policy.url = \"{}host:port\"", source,
                                   to_string(c.policy.kind), openpi ? "ws://" : "http://"));
    else {
      std::string problem;  // the URL as each client will read it
      if (openpi) {
        if (auto url = transport::parse_ws_url(c.policy.url); !url) problem = url.error().message;
      } else if (auto url = transport::check_base_url(c.policy.url); !url) {
        problem = url.error().message;
      }
      if (!problem.empty()) errors.push_back(fmt::format("{}: policy.url: {}", source, problem));
    }
    if (c.policy.keep_dims > c.policy.action_dims)
      errors.push_back(fmt::format("{}: policy.keep_dims ({}) is more than policy.action_dims ({})", source,
                                   c.policy.keep_dims, c.policy.action_dims));
  }

  Section supervisor = root.table("supervisor");
  supervisor.choice("kind", c.supervisor.kind);
  supervisor.choice("api", c.supervisor.vlm.api);
  const std::size_t errors_before_urls = errors.size();
  supervisor.urls("urls", c.supervisor.vlm.urls);
  const bool urls_refused = errors.size() > errors_before_urls;
  supervisor.string("model", c.supervisor.vlm.model);
  supervisor.string("screener_model", c.supervisor.vlm.screener_model);
  supervisor.choice("thinking", c.supervisor.vlm.thinking);
  supervisor.string("reasoning_effort", c.supervisor.vlm.reasoning_effort, {"", "minimal", "low", "medium", "high"});
  supervisor.string("key_env", c.supervisor.vlm.key_env);
  supervisor.string("key_file", c.supervisor.vlm.key_file);
  supervisor.number("timeout_s", c.supervisor.vlm.timeout_s, 1, 3600);
  supervisor.integer("max_images", c.supervisor.vlm.max_images, 1, 1000);
  supervisor.boolean("stateless", c.supervisor.vlm.stateless);
  supervisor.number("decision_deadline_s", c.supervisor.vlm.decision_deadline_s, 1, 7200);
  supervisor.number("screening_deadline_s", c.supervisor.vlm.screening_deadline_s, 1, 3600);
  supervisor.number("stall_s", c.supervisor.vlm.stall_s, 1, 3600);
  supervisor.boolean("allow_plain_http_key", c.supervisor.vlm.allow_plain_http_key);
  supervisor.string("lessons", c.supervisor.lessons);
  supervisor.strings("choices", c.supervisor.choices);
  supervisor.string("examples", c.supervisor.examples);
  for (const auto& choice : c.supervisor.choices)
    if (!heuristic::JudgeChoices::known(choice)) {
      std::string names;
      for (const auto& n : heuristic::JudgeChoices::names()) names += (names.empty() ? "" : ", ") + n;
      errors.push_back(
          fmt::format("{}: supervisor.choices: \"{}\" is not a choice of the no-network judge (known: {}; "
                      "\"!NAME\" turns one off)",
                      source, printable_excerpt(choice, 80), names));
    }
  supervisor.finish();
  // A URL refused above has said what is wrong; "needs supervisor.urls" would be a second, wrong message.
  if (c.supervisor.kind == SupervisorKind::vlm && !urls_refused &&
      (c.supervisor.vlm.urls.empty() || c.supervisor.vlm.model.empty()))
    errors.push_back(source + ": supervisor.kind = \"vlm\" needs supervisor.urls and supervisor.model");

  Section episode = root.table("episode");
  episode.choice("policy", c.episode.policy);
  episode.named("context", c.episode.context);
  episode.number("budget_factor", c.episode.budget_factor, 0.1, 10);
  episode.optional_integer("lead_limit", c.episode.lead_limit, 1, 64);
  episode.optional_integer("screening_period", c.episode.screening_period, 1, 64);
  episode.optional_integer("risk_threshold", c.episode.risk_threshold, 0, 10);
  episode.optional_integer("max_interventions", c.episode.max_interventions, 0, 100);
  episode.optional_integer("max_segments", c.episode.max_segments, 1, 10);
  episode.optional_integer("max_primitives", c.episode.max_primitives, 1, 64);
  OverlapOptions& overlap = c.episode.overlap;
  episode.boolean("overlap", overlap.enabled);
  episode.integer("overlap_observe_before_end_steps", overlap.observe_before_end_steps, 0, 1000);
  episode.choice("overlap_seam", overlap.seam);
  episode.integer("overlap_blend_steps", overlap.blend_steps, 1, 1000);
  episode.integer("overlap_max_wait_steps", overlap.max_wait_steps, 0, 100000);
  episode.integer("overlap_max_discards", overlap.max_discards, 1, 1000);
  episode.boolean("speculative_judge", c.episode.schedule.speculative_judge);
  episode.boolean("screen_while_judging", c.episode.schedule.screen_while_judging);
  episode.finish();
  // The stand-in reads a served world's state over the oracle port, asynchronously: the frozen prefix's motion could
  // reach the world before the read, and the stand-in would see past its observation.
  if (overlap.enabled && c.world.kind == WorldKind::remote && c.policy.kind == PolicyKind::scripted)
    errors.push_back(source +
                     ": episode.overlap with the scripted policy on a remote world is not supported (its oracle reads "
                     "would race the frozen prefix's motion); use a policy server or world.kind = \"tabletop\"");

  Section latency = root.table("latency");
  latency.choice("profile", c.latency.profile);
  latency.optional_number("inference_s", c.latency.inference_s, 0, 3600);
  latency.optional_number("screener_s", c.latency.screener_s, 0, 3600);
  latency.optional_number("judge_s", c.latency.judge_s, 0, 3600);
  latency.optional_number("review_s", c.latency.review_s, 0, 3600);
  latency.optional_number("jitter", c.latency.jitter, 0, 0.99);
  latency.finish();

  root.finish();
  if (!errors.empty()) return fail(errc::invalid_input, join(errors));
  return c;
}

result<EvalConfig> load_config(const std::string& path) {
  auto text = io::read_text(path, 1u << 20);
  if (!text) return unexpected{text.error()};
  auto config = parse_config(*text, printable_excerpt(path, 300));  // the name every message starts with, escaped
  if (!config) return config;
  if (!config->supervisor.lessons.empty()) {
    auto library = lessons::read_library(config->supervisor.lessons);
    if (!library)
      return fail(errc::invalid_input,
                  printable_excerpt(path, 300) + ": supervisor.lessons: " + library.error().message);
    config->supervisor.library = std::make_shared<const lessons::Library>(std::move(*library));
  }
  if (!config->supervisor.examples.empty()) {
    auto bank = read_bank(config->supervisor.examples);
    if (!bank)
      return fail(errc::invalid_input, printable_excerpt(path, 300) + ": supervisor.examples: " + bank.error().message);
    config->supervisor.bank = std::make_shared<const std::vector<lessons::Exemplar>>(std::move(bank->exemplars));
    config->supervisor.bank_digest = bank->digest;
  }
  return config;
}

std::string to_toml(const EvalConfig& c) {
  std::string arms;
  for (Arm a : c.run.arms) arms += fmt::format("{}\"{}\"", arms.empty() ? "" : ", ", to_string(a));
  std::string urls;
  for (const auto& u : c.supervisor.vlm.urls)
    urls += (urls.empty() ? "" : ", ") + toml_quoted(transport::redact_url(u));
  std::string out;
  out += fmt::format("[run]\nset = {}\narms = [{}]\nlanes = {}\nout = {}\n", toml_quoted(c.run.set), arms, c.run.lanes,
                     toml_quoted(c.run.out));
  if (c.run.deadline_s > 0) out += fmt::format("deadline_s = {}\n", c.run.deadline_s);
  out += "\n";
  out += fmt::format("[world]\nkind = {}\nimage_px = {}\n", toml_quoted(to_string(c.world.kind)), c.world.image_px);
  if (c.world.kind == WorldKind::remote)  // the service's settings only where they mean something (and in the hash)
    out += fmt::format("url = {}\noracle_url = {}\ntimeout_s = {}\n", toml_quoted(transport::redact_url(c.world.url)),
                       toml_quoted(transport::redact_url(c.world.oracle_url)), c.world.timeout_s);
  out += "\n";
  out += fmt::format(
      "[policy]\nkind = {}\nmissed_grasp = {}\npremature_release = {}\nwrong_object = {}\nstops_early = {}\n"
      "retry_by_chance = {}\n",
      toml_quoted(to_string(c.policy.kind)), c.policy.missed_grasp, c.policy.premature_release, c.policy.wrong_object,
      c.policy.stops_early, c.policy.retry_by_chance);
  if (!c.policy.condition_on_prefix) out += "condition_on_prefix = false\n";  // (only where it is not the default)
  if (c.policy.kind !=
      PolicyKind::scripted) {  // the server's settings only where they mean something (and in the hash)
    std::string cameras;
    for (const auto& camera : c.policy.cameras) cameras += (cameras.empty() ? "" : ", ") + toml_quoted(camera);
    out += fmt::format(
        "url = {}\ntimeout_s = {}\nnum_queries = {}\nimage_px = {}\naction_dims = {}\nkeep_dims = {}\nlayout = {}\n"
        "cameras = [{}]\nkey_env = {}\ncompress = {}\n",
        toml_quoted(transport::redact_url(c.policy.url)), c.policy.timeout_s, c.policy.num_queries, c.policy.image_px,
        c.policy.action_dims, c.policy.keep_dims, toml_quoted(c.policy.layout), cameras, toml_quoted(c.policy.key_env),
        c.policy.compress);
    if (c.policy.execute_steps) out += fmt::format("execute_steps = {}\n", *c.policy.execute_steps);
  }
  out += "\n";
  const auto& v = c.supervisor.vlm;
  out += fmt::format(
      "[supervisor]\nkind = {}\napi = {}\nurls = [{}]\nmodel = {}\nscreener_model = {}\nthinking = {}\n"
      "reasoning_effort = {}\nkey_env = {}\nkey_file = {}\ntimeout_s = {}\nmax_images = {}\nstateless = {}\n"
      "decision_deadline_s = {}\nscreening_deadline_s = {}\nstall_s = {}\nallow_plain_http_key = {}\n\n",
      toml_quoted(to_string(c.supervisor.kind)), toml_quoted(to_string(v.api)), urls, toml_quoted(v.model),
      toml_quoted(v.screener_model), toml_quoted(to_string(v.thinking)), toml_quoted(v.reasoning_effort),
      toml_quoted(v.key_env), toml_quoted(v.key_file), v.timeout_s, v.max_images, v.stateless, v.decision_deadline_s,
      v.screening_deadline_s, v.stall_s, v.allow_plain_http_key);
  if (!c.supervisor.lessons.empty() || !c.supervisor.choices.empty() || !c.supervisor.examples.empty()) {
    // (only when set: a config without them renders and hashes as before)
    out.pop_back();
    if (!c.supervisor.lessons.empty()) out += fmt::format("lessons = {}\n", toml_quoted(c.supervisor.lessons));
    std::string choices;
    for (const auto& choice : c.supervisor.choices) choices += (choices.empty() ? "" : ", ") + toml_quoted(choice);
    if (!c.supervisor.choices.empty()) out += "choices = [" + choices + "]\n";
    if (!c.supervisor.examples.empty()) out += fmt::format("examples = {}\n", toml_quoted(c.supervisor.examples));
    out += "\n";
  }
  out += fmt::format("[episode]\npolicy = {}\ncontext = \"{}\"\nbudget_factor = {}\n",
                     toml_quoted(to_string(c.episode.policy)), to_string(c.episode.context), c.episode.budget_factor);
  auto optional = [&](const char* key, const std::optional<int>& value) {
    if (value) out += fmt::format("{} = {}\n", key, *value);
  };
  optional("lead_limit", c.episode.lead_limit);
  optional("screening_period", c.episode.screening_period);
  optional("risk_threshold", c.episode.risk_threshold);
  optional("max_interventions", c.episode.max_interventions);
  optional("max_segments", c.episode.max_segments);
  // The schedules beyond the paper's only when on: a config without them renders (and hashes) as before.
  if (const OverlapOptions& o = c.episode.overlap; o.enabled)
    out += fmt::format(
        "overlap = true\noverlap_observe_before_end_steps = {}\noverlap_seam = \"{}\"\noverlap_blend_steps = {}\n"
        "overlap_max_wait_steps = {}\noverlap_max_discards = {}\n",
        o.observe_before_end_steps, to_string(o.seam), o.blend_steps, o.max_wait_steps, o.max_discards);
  if (c.episode.schedule.speculative_judge) out += "speculative_judge = true\n";
  if (c.episode.schedule.screen_while_judging) out += "screen_while_judging = true\n";
  optional("max_primitives", c.episode.max_primitives);
  out += fmt::format("\n[latency]\nprofile = {}\n", toml_quoted(to_string(c.latency.profile)));
  auto seconds = [&](const char* key, const std::optional<double>& value) {
    if (value) out += fmt::format("{} = {}\n", key, *value);
  };
  seconds("inference_s", c.latency.inference_s);
  seconds("screener_s", c.latency.screener_s);
  seconds("judge_s", c.latency.judge_s);
  seconds("review_s", c.latency.review_s);
  seconds("jitter", c.latency.jitter);
  return out;
}

namespace {
/// What a result depends on: the config less what only says where and how fast it runs.
EvalConfig hashed_part(const EvalConfig& c) {
  EvalConfig what = c;
  what.run.lanes = 0;  // none of these change a result line
  what.run.out.clear();
  what.run.arms.clear();
  what.run.deadline_s = 0;  // how long this run may take, not what an episode does
  what.supervisor.vlm.key_env.clear();
  what.supervisor.vlm.key_file.clear();
  what.supervisor.vlm.allow_plain_http_key = false;
  what.policy.key_env.clear();
  what.world.url.clear();  // a simulator service restarted on another port is the same experiment (resume works)
  what.world.oracle_url.clear();
  // The lessons by what they say, not where they are: an edited library is another experiment.
  if (!what.supervisor.lessons.empty())
    what.supervisor.lessons = what.supervisor.library ? "digest " + what.supervisor.library->digest : "unread";
  if (!what.supervisor.examples.empty())
    what.supervisor.examples = what.supervisor.bank ? "digest " + what.supervisor.bank_digest : "unread";
  return what;
}
}  // namespace

std::string config_hash(const EvalConfig& c) { return fmt::format("{:016x}", fnv1a(to_toml(hashed_part(c)))); }

std::vector<std::pair<std::string, std::string>> config_section_hashes(const EvalConfig& c) {
  std::vector<std::pair<std::string, std::string>> out;
  const std::string text = to_toml(hashed_part(c));
  std::size_t at = 0;
  while ((at = text.find('[', at)) != std::string::npos) {  // every section starts a line with [name]
    const std::size_t close = text.find(']', at);
    const std::size_t next = text.find("\n[", close);
    const std::string_view body =
        std::string_view(text).substr(at, next == std::string::npos ? std::string::npos : next + 1 - at);
    out.emplace_back(text.substr(at + 1, close - at - 1), fmt::format("{:016x}", fnv1a(body)));
    if (next == std::string::npos) break;
    at = next + 1;
  }
  return out;
}

EpisodeConfig episode_config(const EvalConfig& c, Arm arm, const std::string& task_id, const std::string& instruction,
                             int official_steps) {
  EpisodeSpec spec;
  spec.task_id = task_id;
  spec.instruction = instruction;
  spec.policy = preset_of(c.episode.policy);
  spec.context = arm == Arm::spotter_short      ? ContextPreset::short_context
                 : arm == Arm::spotter_full     ? ContextPreset::full_context
                 : arm == Arm::spotter_one_shot ? ContextPreset::one_shot
                                                : c.episode.context;
  const double factor = arm == Arm::alone_1x ? 1.0 : c.episode.budget_factor;
  spec.step_budget = static_cast<std::int64_t>(std::llround(official_steps * factor));
  EpisodeConfig config = make_config(std::move(spec));
  if (c.episode.lead_limit) config.lead_limit_chunks = *c.episode.lead_limit;
  if (c.episode.screening_period) config.screening_period_chunks = *c.episode.screening_period;
  if (c.episode.risk_threshold) config.screening.risk_threshold = *c.episode.risk_threshold;
  if (c.episode.max_interventions) config.repair.max_interventions = *c.episode.max_interventions;
  if (c.episode.max_segments) config.repair.max_segments = *c.episode.max_segments;
  if (c.episode.max_primitives) config.repair.max_primitives = *c.episode.max_primitives;
  config.overlap = c.episode.overlap;  // (the policy's own schedule: every arm, the baselines included)
  // The supervision schedules are Spotter's: a baseline keeps its documented one (a sync arm with a lane is no
  // longer sync).
  if (arm == Arm::spotter || arm == Arm::spotter_short || arm == Arm::spotter_full || arm == Arm::spotter_one_shot ||
      arm == Arm::spotter_no_lessons)
    config.schedule = c.episode.schedule;
  switch (arm) {
    case Arm::no_screener:
      config.trigger = rules::TriggerMode::every_window;
      break;
    case Arm::sync:  // K = W: the policy may run only as far as the next check
      config.lead_limit_chunks = config.screening_period_chunks;
      break;
    case Arm::vlm_led:  // the judge on every window, and the policy waits for it
      config.trigger = rules::TriggerMode::every_window;
      config.lead_limit_chunks = config.screening_period_chunks;
      break;
    case Arm::screener_retry:
    case Arm::oracle_retry:  // one flag suffices for the fixed retry
      config.trigger = rules::TriggerMode::one_flag;
      break;
    default:
      break;
  }
  return config;
}

}  // namespace spotter::eval
