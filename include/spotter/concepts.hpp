#pragma once
// The adapter concepts. This header is the documentation of what spotter asks of your types.
// Every operation is a coroutine (task<result<T>>) on the episode's io_context; failures are values.
#include <concepts>
#include <string_view>
#include <vector>

#include "spotter/core/action_chunk.hpp"
#include "spotter/core/arm_state.hpp"
#include "spotter/core/camera.hpp"
#include "spotter/core/chunk_record.hpp"
#include "spotter/core/image.hpp"
#include "spotter/core/observation.hpp"
#include "spotter/core/repair_context.hpp"
#include "spotter/core/servo.hpp"
#include "spotter/core/supervision.hpp"
#include "spotter/core/task.hpp"
#include "spotter/core/time.hpp"

namespace asio {
class io_context;
}

namespace spotter {

/// Oracle — the task-success predicate of a simulator. Only the evaluation harness holds one, to score and
/// to end an episode; the supervisor never sees it.
/// Concretely, a type O models Oracle if:
///   1. `o.task_succeeded()` is valid on an lvalue O and returns something convertible to bool.
template <class O>
concept Oracle = requires(O& o) {
  { o.task_succeeded() } -> std::convertible_to<bool>;
};

/// Environment — a robot or simulator the policy acts in.
/// Concretely, a type E models Environment if:
///   1. `e.observe()` returns task<result<Observation>>: the sensors now (images, arm states).
///   2. `e.execute(chunk)` with a const ActionChunk& returns task<result<ChunkRecord>>: runs the first
///      chunk.execute_steps actions (the runtime has already cut them to the step budget) and records the
///      chunk: sampled frames, telemetry per arm, gripper events, boundary poses. The runtime numbers the
///      record (index and step range) itself.
template <class E>
concept Environment = requires(E& e, const ActionChunk& chunk) {
  { e.observe() } -> std::same_as<task<result<Observation>>>;
  { e.execute(chunk) } -> std::same_as<task<result<ChunkRecord>>>;
};

/// CartesianControl — an Environment whose arms take one Cartesian control step at a time (repairs).
/// Concretely, a type E models CartesianControl if:
///   1. E models Environment.
///   2. `e.servo(command)` with a const ServoCommand& runs ONE control step and returns
///      task<result<std::vector<ArmState>>>, the state of every arm after it.
template <class E>
concept CartesianControl = Environment<E> && requires(E& e, const ServoCommand& command) {
  { e.servo(command) } -> std::same_as<task<result<std::vector<ArmState>>>>;
};

/// DepthSensing — cameras that report depth and their model (for back-projecting a pixel).
/// Concretely, a type E models DepthSensing if:
///   1. `e.depth(camera)` with a std::string_view returns task<result<DepthImage>> (linear depth [m]).
///   2. `e.camera_model(camera)` returns result<CameraModel> (OpenCV axes, row 0 at the top).
template <class E>
concept DepthSensing = requires(E& e, std::string_view camera) {
  { e.depth(camera) } -> std::same_as<task<result<DepthImage>>>;
  { e.camera_model(camera) } -> std::same_as<result<CameraModel>>;
};

/// Resettable — a simulator that can be put back into a seeded scene (learning and experiments only; the
/// method itself never resets: retreat returns the arm, not the scene).
/// Concretely, a type E models Resettable if:
///   1. `e.reset(seed)` with a std::uint64_t returns task<result<void>>.
template <class E>
concept Resettable = requires(E& e, std::uint64_t seed) {
  { e.reset(seed) } -> std::same_as<task<result<void>>>;
};

/// Policy — the embodied model (System 1).
/// Concretely, a type P models Policy if:
///   1. `p.infer(observation, instruction)` with a const Observation& and a std::string_view returns
///      task<result<ActionChunk>> whose execute_steps is in 1..H.
template <class P>
concept Policy = requires(P& p, const Observation& observation, std::string_view instruction) {
  { p.infer(observation, instruction) } -> std::same_as<task<result<ActionChunk>>>;
};

/// Screener — the fast, high-recall risk scorer of every window.
/// Concretely, a type S models Screener if:
///   1. `s.screen(window, episode)` with a const Window& and a const EpisodeView& returns
///      task<result<Screening>> with a risk in 0..10. An error or any other score is a flag (fail closed).
///   2. S does not model Oracle: the supervisor must not be able to read the success signal.
template <class S>
concept Screener = !Oracle<S> && requires(S & s, const Window& window, const EpisodeView& episode) {
  { s.screen(window, episode) } -> std::same_as<task<result<Screening>>>;
};

/// Judge — the frontier VLM (System 2): decision and verification calls, and segment reviews.
/// Concretely, a type J models Judge if:
///   1. `j.decide(input)` with a const JudgeInput& returns task<result<Decision>>. In verification mode the
///      decision must carry expectation_check; an intervene verdict there is not acted upon.
///   2. `j.review(input)` with a const ReviewInput& returns task<result<Review>>: continue with the next
///      segment, fixed (hand back) or give up.
///   3. J does not model Oracle.
template <class J>
concept Judge = !Oracle<J> && requires(J & j, const JudgeInput& decision_input, const ReviewInput& review_input) {
  { j.decide(decision_input) } -> std::same_as<task<result<Decision>>>;
  { j.review(review_input) } -> std::same_as<task<result<Review>>>;
};

/// RepairExecutor — turns one plan segment into motion (the primitive executor plugs in here).
/// Concretely, a type R models RepairExecutor if:
///   1. `r.execute(segment, context)` with a const Segment& and a RepairContext& returns
///      task<result<SegmentReport>>. It counts every control step with context.count_steps(), stops as
///      soon as context.episode_should_end(), and runs act steps through context.act_chunk().
template <class R>
concept RepairExecutor = requires(R& r, const Segment& segment, RepairContext& context) {
  { r.execute(segment, context) } -> std::same_as<task<result<SegmentReport>>>;
};

/// Clock — time for the runtime and the adapters (runtime/clock.hpp has RealClock and VirtualClock).
/// Concretely, a type C models Clock if:
///   1. `c.now()` returns duration (since the clock's epoch).
///   2. `c.sleep_for(d)` returns task<void>, completing after d.
///   3. `c.context()` returns the asio::io_context& it drives, and `c.run()` drives it until it is idle.
///   4. `c.job_started()` / `c.job_finished()` bracket work offloaded to other threads.
template <class C>
concept Clock = requires(C& c, duration d) {
  { c.now() } -> std::same_as<duration>;
  { c.sleep_for(d) } -> std::same_as<task<void>>;
  { c.context() } -> std::same_as<asio::io_context&>;
  c.run();
  c.job_started();
  c.job_finished();
};

/// Readable diagnostics: run_episode() calls these so that a wrong adapter says what is missing.
namespace diagnose {
template <class E>
constexpr bool environment() {
  static_assert(
      requires(E & e) {
        { e.observe() } -> std::same_as<task<result<Observation>>>;
      },
      "spotter: your environment does not model spotter::Environment: did you implement "
      "`spotter::task<spotter::result<spotter::Observation>> observe()`?");
  static_assert(
      requires(E & e, const ActionChunk& c) {
        { e.execute(c) } -> std::same_as<task<result<ChunkRecord>>>;
      },
      "spotter: your environment does not model spotter::Environment: did you implement "
      "`spotter::task<spotter::result<spotter::ChunkRecord>> execute(const spotter::ActionChunk&)`?");
  return true;
}
template <class P>
constexpr bool policy() {
  static_assert(Policy<P>,
                "spotter: your policy does not model spotter::Policy: did you implement "
                "`spotter::task<spotter::result<spotter::ActionChunk>> infer(const spotter::Observation&, "
                "std::string_view instruction)`?");
  return true;
}
template <class S>
constexpr bool screener() {
  static_assert(!Oracle<S>, "spotter: a screener must not hold the success predicate (it models spotter::Oracle)");
  static_assert(Screener<S>,
                "spotter: your screener does not model spotter::Screener: did you implement "
                "`spotter::task<spotter::result<spotter::Screening>> screen(const spotter::Window&, "
                "const spotter::EpisodeView&)`?");
  return true;
}
template <class J>
constexpr bool judge() {
  static_assert(!Oracle<J>, "spotter: a judge must not hold the success predicate (it models spotter::Oracle)");
  static_assert(
      requires(J & j, const JudgeInput& in) {
        { j.decide(in) } -> std::same_as<task<result<Decision>>>;
      },
      "spotter: your judge does not model spotter::Judge: did you implement "
      "`spotter::task<spotter::result<spotter::Decision>> decide(const spotter::JudgeInput&)`?");
  static_assert(
      requires(J & j, const ReviewInput& in) {
        { j.review(in) } -> std::same_as<task<result<Review>>>;
      },
      "spotter: your judge does not model spotter::Judge: did you implement "
      "`spotter::task<spotter::result<spotter::Review>> review(const spotter::ReviewInput&)`?");
  return true;
}
template <class R>
constexpr bool repair_executor() {
  static_assert(RepairExecutor<R>,
                "spotter: your repair executor does not model spotter::RepairExecutor: did you "
                "implement `spotter::task<spotter::result<spotter::SegmentReport>> "
                "execute(const spotter::Segment&, spotter::RepairContext&)`?");
  return true;
}
template <class C>
constexpr bool clock() {
  static_assert(Clock<C>,
                "spotter: your clock does not model spotter::Clock: use spotter::RealClock or "
                "spotter::VirtualClock, or implement now(), sleep_for(), context(), run(), job_started() "
                "and job_finished()");
  return true;
}
}  // namespace diagnose

}  // namespace spotter
