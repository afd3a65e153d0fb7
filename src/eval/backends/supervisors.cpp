// supervisor.kind's factory: the no-network screener and judge, and the VLM screener with a chat-completions or a
// Responses API judge.
#include <fmt/format.h>

#include <type_traits>

#include "spotter/backends/heuristic/tabletop_supervisor.hpp"
#include "spotter/backends/vlm/responses.hpp"
#include "spotter/backends/vlm/vlm_judge.hpp"
#include "spotter/backends/vlm/vlm_screener.hpp"
#include "spotter/codec/utf8.hpp"
#include "spotter/eval/backends.hpp"

namespace spotter::eval {
namespace {

// ---- heuristic: the no-network screener and judge --------------------------------------------------------------

class HeuristicSupervisor final : public SupervisorBackend {
 public:
  explicit HeuristicSupervisor(const SupervisorRequest& r) {
    judge_.library = r.lessons;
    judge_.trial_choices = r.choices;
  }
  AnyScreener& screener() override { return screener_ref_; }
  AnyJudge& judge() override { return judge_ref_; }

 private:
  heuristic::TelemetryScreener screener_;
  heuristic::VisionJudge judge_;
  ScreenerRef<heuristic::TelemetryScreener> screener_ref_{screener_};
  JudgeRef<heuristic::VisionJudge> judge_ref_{judge_};
};

// ---- vlm: VLM servers (chat completions, or the Responses API for the judge) ----------------------------------

/// Puts every HTTP attempt of a model client into the episode's trace: status, error, retry delay and tokens.
template <class Clock>
vlm::AttemptObserver attempts_into(Trace& trace, Clock& clock, std::string role) {
  return [&trace, &clock, role = std::move(role)](const vlm::AttemptRecord& a) {
    std::string detail =
        fmt::format("{} {}: {}", role, a.url, a.status != 0 ? fmt::format("HTTP {}", a.status) : "no response");
    if (!a.error.empty()) detail += " (" + printable_excerpt(a.error, 300) + ")";
    if (a.retry_in > duration::zero()) detail += fmt::format("; retry in {:.2f} s", to_seconds(a.retry_in));
    TraceEvent& e = trace.instant(EventKind::http_attempt, clock.now(), std::move(detail));
    e.http_status = static_cast<int>(a.status);
    e.failed = !a.error.empty() && !a.cancelled;  // cut short by the episode's end: its cost, not a failure
    e.cancelled = a.cancelled;
    e.usage = a.usage;
  };
}

/// The VLM screener on its chat client, and the judge's options; the judge's conversation is the API's.
template <class Clock>
class VlmParts {
 public:
  VlmParts(const VlmSettings& v, Clock& clock, const SupervisorRequest& r, const Services& s)
      : judge_chat_(*s.http, clock, endpoint(v, s, v.model), transport::RetryOptions{}, r.env_seed + 11, s.replicas),
        screener_chat_(*s.http, clock, endpoint(v, s, v.screener_model.empty() ? v.model : v.screener_model),
                       transport::RetryOptions{}, r.env_seed + 12, s.replicas),
        screener_(screener_chat_, clock, *s.encoder, screener_options(v, r)),
        judge_options_(judge_options(v, r)) {
    judge_chat_.observe_attempts(attempts_into(r.trace, clock, "judge"));
    screener_chat_.observe_attempts(attempts_into(r.trace, clock, "screener"));
  }
  vlm::ChatClient<Clock>& judge_chat() { return judge_chat_; }
  vlm::VlmScreener<Clock>& screener() { return screener_; }
  const vlm::JudgeOptions& judge_options() const { return judge_options_; }

 private:
  static vlm::ChatEndpoint endpoint(const VlmSettings& v, const Services& s, const std::string& model) {
    return vlm::ChatEndpoint{"", model, s.vlm_key, v.thinking, from_seconds(v.timeout_s), v.max_images};
  }
  static vlm::ScreenerOptions screener_options(const VlmSettings& v, const SupervisorRequest& r) {
    vlm::ScreenerOptions o;
    o.context = r.context;
    o.deadline = from_seconds(v.screening_deadline_s);
    o.layout = r.layout;
    return o;
  }
  static vlm::JudgeOptions judge_options(const VlmSettings& v, const SupervisorRequest& r) {
    vlm::JudgeOptions o;
    o.context = r.context;
    o.session = r.session;
    o.decision_deadline = from_seconds(v.decision_deadline_s);
    o.layout = r.layout;
    o.rules.cameras = r.cameras;
    o.rules.workspace = r.workspace;
    o.lessons = r.lessons;
    o.instruction = r.instruction;
    o.exemplar = r.exemplar;
    o.earlier_attempt = r.earlier_attempt;
    // The example's images within the server's per prompt, less the window's montage; a stored Responses
    // conversation counts every turn's images, so there it takes at most half of them.
    const bool chained = v.api == JudgeApi::responses && !v.stateless;
    o.exemplar_images = std::clamp(chained ? v.max_images / 2 - 1 : v.max_images - 1, 0, lessons::max_exemplar_images);
    return o;
  }
  vlm::ChatClient<Clock> judge_chat_, screener_chat_;
  vlm::VlmScreener<Clock> screener_;
  vlm::JudgeOptions judge_options_;
};

/// supervisor.api = "chat": the judge's conversation on its chat client.
template <class Clock>
class VlmChatSupervisor final : public SupervisorBackend {
 public:
  VlmChatSupervisor(const VlmSettings& v, Clock& clock, const SupervisorRequest& r, const Services& s)
      : parts_(v, clock, r, s),
        conversation_(parts_.judge_chat(), vlm::judge_briefing(parts_.judge_options()), parts_.judge_options()),
        judge_(conversation_, clock, *s.encoder, parts_.judge_options()) {}
  AnyScreener& screener() override { return screener_ref_; }
  AnyJudge& judge() override { return judge_ref_; }

 private:
  using Judge = vlm::VlmJudge<Clock, vlm::ChatConversation<Clock>>;
  VlmParts<Clock> parts_;
  vlm::ChatConversation<Clock> conversation_;
  Judge judge_;
  ScreenerRef<vlm::VlmScreener<Clock>> screener_ref_{parts_.screener()};
  JudgeRef<Judge> judge_ref_{judge_};
};

/// supervisor.api = "responses": the judge on the Responses API (the first URL), the screener on chat completions.
template <class Clock>
class VlmResponsesSupervisor final : public SupervisorBackend {
 public:
  VlmResponsesSupervisor(const VlmSettings& v, Clock& clock, const SupervisorRequest& r, const Services& s,
                         std::int64_t restart_tokens)
      : parts_(v, clock, r, s),
        conversation_(*s.http, clock,
                      vlm::ResponsesEndpoint{v.urls.front(), v.model, s.vlm_key, v.reasoning_effort,
                                             from_seconds(v.timeout_s), v.max_images, v.stateless},
                      vlm::judge_briefing(parts_.judge_options()), transport::RetryOptions{}, r.env_seed + 13,
                      restart_tokens),
        judge_(conversation_, clock, *s.encoder, parts_.judge_options()) {
    conversation_.observe_attempts(attempts_into(r.trace, clock, "judge"));
  }
  AnyScreener& screener() override { return screener_ref_; }
  AnyJudge& judge() override { return judge_ref_; }

 private:
  using Judge = vlm::VlmJudge<Clock, vlm::ResponsesConversation<Clock>>;
  VlmParts<Clock> parts_;
  vlm::ResponsesConversation<Clock> conversation_;
  Judge judge_;
  ScreenerRef<vlm::VlmScreener<Clock>> screener_ref_{parts_.screener()};
  JudgeRef<Judge> judge_ref_{judge_};
};

}  // namespace

template <class Clock>
result<std::unique_ptr<SupervisorBackend>> make_supervisor(const SupervisorSettings& settings, Clock& clock,
                                                           const SupervisorRequest& request, const Services& services) {
  switch (settings.kind) {
    case SupervisorKind::heuristic:
      return std::unique_ptr<SupervisorBackend>(std::make_unique<HeuristicSupervisor>(request));
    case SupervisorKind::vlm:
      if constexpr (std::is_same_v<Clock, RealClock>) {
        if (services.http == nullptr || services.encoder == nullptr || services.replicas == nullptr)
          return fail(errc::invalid_input, "a VLM supervisor needs the run's HTTP client, encoder and replica pool");
        const VlmSettings& v = settings.vlm;
        if (v.model.empty()) return fail(errc::invalid_input, "supervisor.kind = \"vlm\" needs supervisor.model");
        if (v.api == JudgeApi::responses && v.urls.empty())
          return fail(errc::invalid_input, "supervisor.api = \"responses\" needs supervisor.urls (the judge's server)");
        if (v.api == JudgeApi::responses)
          return std::unique_ptr<SupervisorBackend>(std::make_unique<VlmResponsesSupervisor<Clock>>(
              v, clock, request, services, request.context.restart_tokens));
        return std::unique_ptr<SupervisorBackend>(
            std::make_unique<VlmChatSupervisor<Clock>>(v, clock, request, services));
      } else {
        return fail(errc::invalid_input, "supervisor.kind = \"vlm\" runs in real time, not on the virtual clock");
      }
  }
  return fail(errc::invalid_input, "unknown supervisor.kind");
}

template result<std::unique_ptr<SupervisorBackend>> make_supervisor(const SupervisorSettings&, VirtualClock&,
                                                                    const SupervisorRequest&, const Services&);
template result<std::unique_ptr<SupervisorBackend>> make_supervisor(const SupervisorSettings&, RealClock&,
                                                                    const SupervisorRequest&, const Services&);

}  // namespace spotter::eval
