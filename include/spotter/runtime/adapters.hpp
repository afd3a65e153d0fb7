#pragma once
// The type-erased boundary between your adapters and the scheduler: one small interface per concept (AnyClock,
// AnyEnvironment, AnyPolicy, AnyScreener, AnyJudge, AnyRepairExecutor), each modelling its concept itself, and a
// reference wrapper that erases a concrete adapter (EnvironmentRef<E>, ...). A call forwards the adapter's own
// coroutine — no extra coroutine frame — so the scheduler can be compiled once (in spotter::spotter) for every
// combination of adapters, and a backend chosen at run time (from a config) plugs in through the same interface.
#include <asio/io_context.hpp>
#include <chrono>
#include <optional>
#include <string_view>
#include <type_traits>
#include <utility>
#include <vector>

#include "spotter/concepts.hpp"

namespace spotter {

class AnyClock {
 public:
  virtual ~AnyClock() = default;
  virtual duration now() const = 0;
  virtual task<void> sleep_for(duration d) = 0;
  virtual asio::io_context& context() = 0;
  /// When now() is steady real time since this epoch (a RealClock); nullopt for a virtual clock.
  virtual std::optional<std::chrono::steady_clock::time_point> steady_epoch() const { return std::nullopt; }
};

class AnyEnvironment {
 public:
  virtual ~AnyEnvironment() = default;
  virtual task<result<Observation>> observe() = 0;
  virtual task<result<ChunkRecord>> execute(const ActionChunk& chunk) = 0;
  /// Holds the robot (the optional Holds); an environment without it says so with can_hold() == false.
  virtual bool can_hold() const { return false; }
  virtual task<result<void>> hold();  // (default: an error saying there is none; src/runtime/run_episode.cpp)
};

/// An environment the primitive executor drives (CartesianControl, DepthSensing), erased: a world chosen at run time
/// (spotter::eval's make_world).
class AnyCartesianEnvironment : public AnyEnvironment {
 public:
  virtual task<result<std::vector<ArmState>>> servo(const ServoCommand& command) = 0;
  virtual task<result<DepthImage>> depth(std::string_view camera) = 0;
  virtual result<CameraModel> camera_model(std::string_view camera) = 0;
};

class AnyPolicy {
 public:
  virtual ~AnyPolicy() = default;
  virtual task<result<ActionChunk>> infer(const Observation& observation, std::string_view instruction) = 0;
  /// The optional InfersAfterPrefix; conditions_on_prefix() says whether the policy uses it now.
  virtual bool conditions_on_prefix() const { return false; }
  virtual task<result<ActionChunk>> infer(const Observation& observation, std::string_view instruction,
                                          const ActionPrefix& prefix) {
    (void)prefix;
    return infer(observation, instruction);
  }
};

class AnyScreener {
 public:
  virtual ~AnyScreener() = default;
  virtual task<result<Screening>> screen(const Window& window, const EpisodeView& episode) = 0;
};

class AnyJudge {
 public:
  virtual ~AnyJudge() = default;
  virtual task<result<Decision>> decide(const JudgeInput& input) = 0;
  virtual task<result<Review>> review(const ReviewInput& input) = 0;
};

class AnyRepairExecutor {
 public:
  virtual ~AnyRepairExecutor() = default;
  virtual task<result<SegmentReport>> execute(const Segment& segment, RepairContext& context) = 0;
};

static_assert(Environment<AnyEnvironment> && Holds<AnyEnvironment> && Policy<AnyPolicy> && Screener<AnyScreener> &&
              Judge<AnyJudge> && RepairExecutor<AnyRepairExecutor> && TellsTime<AnyClock>);
static_assert(CartesianControl<AnyCartesianEnvironment> && DepthSensing<AnyCartesianEnvironment>);

namespace detail {
/// Whether an erased environment's adapter can hold: one erased itself knows whether what it erases holds.
template <class E>
bool can_hold(const E& env) {
  if constexpr (std::is_base_of_v<AnyEnvironment, E>)
    return env.can_hold();
  else
    return Holds<E>;
}
/// The adapter's hold(), or the erased interface's error saying there is none.
template <class E>
task<result<void>> hold(E& env, AnyEnvironment& erased) {
  if constexpr (Holds<E>)
    return env.hold();
  else
    return erased.AnyEnvironment::hold();
}
/// Whether a policy conditions on a frozen prefix now (the optional InfersAfterPrefix, and its
/// conditions_on_prefix() where it has one).
template <class P>
bool conditions_on_prefix(const P& policy) {
  if constexpr (!InfersAfterPrefix<P>)
    return false;
  else if constexpr (requires { policy.conditions_on_prefix(); })
    return static_cast<bool>(policy.conditions_on_prefix());
  else
    return true;
}
/// The policy's prefix-conditioned infer(), or its plain one when it has none.
template <class P>
task<result<ActionChunk>> infer_after(P& policy, const Observation& observation, std::string_view instruction,
                                      const ActionPrefix& prefix) {
  if constexpr (InfersAfterPrefix<P>)
    return policy.infer(observation, instruction, prefix);
  else
    return policy.infer(observation, instruction);
}
}  // namespace detail

/// Erases a clock. (The scheduler needs only now(), sleep_for() and the io_context; run() stays with you.)
template <class C>
class ClockRef final : public AnyClock {
 public:
  explicit ClockRef(C& clock) : clock_(clock) {}
  duration now() const override { return clock_.now(); }
  task<void> sleep_for(duration d) override { return clock_.sleep_for(d); }
  asio::io_context& context() override { return clock_.context(); }
  std::optional<std::chrono::steady_clock::time_point> steady_epoch() const override {
    if constexpr (requires { clock_.steady_epoch(); })
      return clock_.steady_epoch();
    else
      return std::nullopt;
  }

 private:
  C& clock_;
};

template <class E>
class EnvironmentRef final : public AnyEnvironment {
 public:
  explicit EnvironmentRef(E& env) : env_(env) {}
  task<result<Observation>> observe() override { return env_.observe(); }
  task<result<ChunkRecord>> execute(const ActionChunk& chunk) override { return env_.execute(chunk); }
  bool can_hold() const override { return detail::can_hold(env_); }
  task<result<void>> hold() override { return detail::hold(env_, *this); }

 private:
  E& env_;
};

/// Erases an environment with servo(), depth() and camera_model() (and hold(), if it has one).
template <class E>
class CartesianEnvironmentRef final : public AnyCartesianEnvironment {
  static_assert(CartesianControl<E> && DepthSensing<E>,
                "spotter: CartesianEnvironmentRef needs servo(), depth() and camera_model()");

 public:
  explicit CartesianEnvironmentRef(E& env) : env_(env) {}
  task<result<Observation>> observe() override { return env_.observe(); }
  task<result<ChunkRecord>> execute(const ActionChunk& chunk) override { return env_.execute(chunk); }
  bool can_hold() const override { return detail::can_hold(env_); }
  task<result<void>> hold() override { return detail::hold(env_, *this); }
  task<result<std::vector<ArmState>>> servo(const ServoCommand& command) override { return env_.servo(command); }
  task<result<DepthImage>> depth(std::string_view camera) override { return env_.depth(camera); }
  result<CameraModel> camera_model(std::string_view camera) override { return env_.camera_model(camera); }

 private:
  E& env_;
};

template <class P>
class PolicyRef final : public AnyPolicy {
 public:
  explicit PolicyRef(P& policy) : policy_(policy) {}
  task<result<ActionChunk>> infer(const Observation& observation, std::string_view instruction) override {
    return policy_.infer(observation, instruction);
  }
  bool conditions_on_prefix() const override { return detail::conditions_on_prefix(policy_); }
  task<result<ActionChunk>> infer(const Observation& observation, std::string_view instruction,
                                  const ActionPrefix& prefix) override {
    return detail::infer_after(policy_, observation, instruction, prefix);
  }

 private:
  P& policy_;
};

template <class S>
class ScreenerRef final : public AnyScreener {
 public:
  explicit ScreenerRef(S& screener) : screener_(screener) {}
  task<result<Screening>> screen(const Window& window, const EpisodeView& episode) override {
    return screener_.screen(window, episode);
  }

 private:
  S& screener_;
};

template <class J>
class JudgeRef final : public AnyJudge {
 public:
  explicit JudgeRef(J& judge) : judge_(judge) {}
  task<result<Decision>> decide(const JudgeInput& input) override { return judge_.decide(input); }
  task<result<Review>> review(const ReviewInput& input) override { return judge_.review(input); }

 private:
  J& judge_;
};

template <class R>
class RepairExecutorRef final : public AnyRepairExecutor {
 public:
  explicit RepairExecutorRef(R& repairer) : repairer_(repairer) {}
  task<result<SegmentReport>> execute(const Segment& segment, RepairContext& context) override {
    return repairer_.execute(segment, context);
  }

 private:
  R& repairer_;
};

/// A non-owning `bool()` callable (the termination predicate): a pointer and a function, no allocation.
class PredicateRef {
 public:
  template <class F>
  explicit PredicateRef(F& f) noexcept
      : object_(&f), call_([](void* object) { return static_cast<bool>((*static_cast<F*>(object))()); }) {}
  bool operator()() const { return call_(object_); }

 private:
  void* object_;
  bool (*call_)(void*);
};

namespace runtime {
/// The adapters of one episode, erased. Without a screener, judge and repairer the policy runs alone.
struct Adapters {
  AnyClock& clock;
  AnyEnvironment& env;
  AnyPolicy& policy;
  PredicateRef is_done;  // the caller's termination predicate; never reaches the supervisor
  AnyScreener* screener = nullptr;
  AnyJudge* judge = nullptr;
  AnyRepairExecutor* repairer = nullptr;

  bool supervised() const noexcept { return screener != nullptr && judge != nullptr && repairer != nullptr; }
};

}  // namespace runtime

}  // namespace spotter
