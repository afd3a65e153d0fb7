// The VLM judge as a scorer of a state's candidates: asked once per candidate, from images only, how likely it is
// that the candidate grasps (the paper's Figure 2 "VLM" scorer).
#include <fmt/format.h>
#include <fmt/ranges.h>

#include <algorithm>
#include <cmath>
#include <memory>
#include <optional>

#include "episode.hpp"
#include "spotter/backends/vlm/chat.hpp"
#include "spotter/backends/vlm/image_encoding.hpp"
#include "spotter/backends/vlm/replicas.hpp"
#include "spotter/codec/json.hpp"
#include "spotter/codec/utf8.hpp"
#include "spotter/eval/experiments.hpp"
#include "spotter/runtime/clock.hpp"
#include "spotter/runtime/run.hpp"
#include "spotter/transport/url.hpp"

namespace spotter::eval {

namespace {

constexpr std::string_view grasp_instructions =
    "You judge a robot arm's candidate motions from camera images only. You are shown the robot's camera before and "
    "at a moment of its task, then the frames its policy imagines for one candidate motion from that moment. Say how "
    "likely it is that, by the end of that candidate, the gripper holds the object the task is about. Answer with "
    "JSON only: {\"p_grasp\": a number from 0 (surely not) to 1 (surely)}.";

constexpr std::string_view grasp_schema =
    R"({"type":"object","properties":{"p_grasp":{"type":"number","minimum":0,"maximum":1}},"required":["p_grasp"],)"
    R"("additionalProperties":false})";

/// p_grasp from a reply: a JSON object, perhaps fenced or after a sentence (the outermost braces are read).
result<double> read_p_grasp(const std::string& content) {
  const auto open = content.find('{');
  const auto close = content.rfind('}');
  const auto wrong = [&] {
    return fail(errc::invalid_reply, fmt::format("the VLM's reply is not {{\"p_grasp\": a number from 0 to 1}}: \"{}\"",
                                                 printable_excerpt(content, 200)));
  };
  if (open == std::string::npos || close == std::string::npos || close < open) return wrong();
  auto value = json::parse(std::string_view(content).substr(open, close - open + 1));
  if (!value || !value->is_object()) return wrong();
  const json::Value* p = value->find("p_grasp");
  if (p == nullptr || !p->is_number() || !(p->number() >= 0 && p->number() <= 1)) return wrong();
  return p->number();
}

/// One client, on its own io_context, driven a request at a time by the synchronous harness.
struct GraspClient {
  asio::io_context context;
  RealClock clock{context};
  transport::HttpClient http;
  vlm::ReplicaPool replicas;
  vlm::ChatClient<RealClock> chat;
  double deadline_s;
  int max_images;
  GraspClient(const VlmSettings& v, std::string key, vlm::ReplicaPool pool)
      : http(context.get_executor(), detail::vlm_http_options(v)),
        replicas(std::move(pool)),
        chat(http, clock,
             vlm::ChatEndpoint{"", v.model, std::move(key), v.thinking, from_seconds(v.timeout_s), v.max_images},
             transport::RetryOptions{}, 1, &replicas),
        deadline_s(v.decision_deadline_s),
        max_images(v.max_images) {}
};

class VlmGraspScorer {
 public:
  explicit VlmGraspScorer(std::unique_ptr<GraspClient> client) : client_(std::move(client)) {}
  std::string name() const { return "vlm grasp"; }
  bool needs_images() const { return true; }
  bool needs_before() const { return true; }
  bool needs_futures() const { return true; }
  result<std::vector<double>> score(const StateView& v) {
    if (v.futures.empty())
      return fail(errc::invalid_input,
                  "the policy imagined no futures (a Cosmos Policy server does, with return_future_images): the VLM "
                  "grasp scorer judges a candidate by its imagined frames");
    if (v.futures.size() != v.candidates.size())
      return fail(errc::invalid_reply,
                  fmt::format("futures for {} of {} candidates", v.futures.size(), v.candidates.size()));
    // The camera before and at the state, then as many of the candidate's last imagined frames as the server takes.
    const int limit = std::max(1, client_->max_images);
    const std::size_t context = std::min<std::size_t>(v.before.size(), static_cast<std::size_t>(limit / 2));
    std::vector<std::string> before;
    for (std::size_t i = v.before.size() - context; i < v.before.size(); ++i) {
      auto url = vlm::data_url(v.before[i]);
      if (!url) return unexpected{url.error()};
      before.push_back(std::move(*url));
    }
    std::vector<double> out;
    for (std::size_t k = 0; k < v.futures.size(); ++k) {
      const std::vector<Image>& frames = v.futures[k];
      const std::size_t shown = std::min(frames.size(), static_cast<std::size_t>(limit) - context);
      if (shown == 0) return fail(errc::invalid_reply, fmt::format("candidate {} imagined no frame", k));
      vlm::ChatMessage user{"user", {}};
      user.parts.push_back(vlm::ContentPart::of_text(
          fmt::format("The task: {}\nThe first {} image(s): the robot's camera at the start of its last motion and "
                      "now. The next {}: what its policy imagines for candidate motion {} of {}, in order. How "
                      "likely is it that the gripper holds the object by the end of this candidate?",
                      v.instruction, context, shown, k + 1, v.futures.size())));
      for (const auto& url : before) user.parts.push_back(vlm::ContentPart::of_image(url));
      for (std::size_t f = frames.size() - shown; f < frames.size(); ++f) {
        auto url = vlm::data_url(frames[f]);
        if (!url) return unexpected{url.error()};
        user.parts.push_back(vlm::ContentPart::of_image(std::move(*url)));
      }
      vlm::ChatRequest request;
      request.messages = {vlm::ChatMessage{"system", {vlm::ContentPart::of_text(std::string(grasp_instructions))}},
                          std::move(user)};
      request.max_tokens = 3000;  // a thinking model's reasoning counts in it
      request.schema_name = "grasp_likelihood";
      request.schema_json = std::string(grasp_schema);
      const duration deadline = client_->clock.now() + from_seconds(client_->deadline_s);
      const std::string session = fmt::format("grasp-{:016x}-{}", v.key, k);
      auto reply = run_to_completion(client_->clock, client_->chat.complete(std::move(request), session, deadline));
      if (!reply) return unexpected{reply.error()};
      if (!*reply) return unexpected{reply->error()};
      auto p = read_p_grasp((*reply)->content);
      if (!p) return fail(p.error().code, fmt::format("candidate {}: {}", k, p.error().message));
      out.push_back(*p);
    }
    return out;
  }

 private:
  std::unique_ptr<GraspClient> client_;  // (movable: the harness holds the scorer once)
};

}  // namespace

result<AnyCandidateScorer> vlm_grasp_scorer(const VlmSettings& v) {
  if (v.urls.empty()) return fail(errc::invalid_input, "the VLM grasp scorer needs supervisor.urls");
  if (v.model.empty()) return fail(errc::invalid_input, "the VLM grasp scorer needs supervisor.model");
  auto key = detail::api_key(v);
  if (!key) return unexpected{key.error()};
  if (auto allowed = detail::refuse_plain_http_key(v, !key->empty(), nullptr); !allowed)
    return unexpected{allowed.error()};
  auto pool = vlm::ReplicaPool::parse(fmt::format("{}", fmt::join(v.urls, ",")));
  if (!pool) return fail(errc::invalid_input, "supervisor.urls: " + pool.error().message);
  return any_scorer(VlmGraspScorer(std::make_unique<GraspClient>(v, std::move(*key), std::move(*pool))));
}

}  // namespace spotter::eval
