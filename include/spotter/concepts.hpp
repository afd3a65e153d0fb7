#pragma once
// The adapter concepts. This header is the documentation of what spotter asks of your types.
// Every operation is a coroutine (task<result<T>>) on the episode's io_context; failures are values.
// Each concept is composed of named sub-concepts, one per requirement; the readable diagnostics at the end
// check the same sub-concepts one by one, so that a wrong adapter is told which requirement it misses.
#include <concepts>
#include <cstdint>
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

// ---- the requirements, one each ----------------------------------------------------------------------------

/// `o.task_succeeded()` returns something convertible to bool: the task-success predicate of a simulator.
template <class O>
concept ReadsSuccess = requires(O& o) {
  { o.task_succeeded() } -> std::convertible_to<bool>;
};
/// `e.observe()` returns task<result<Observation>>: the sensors now (images, arm states).
template <class E>
concept Observes = requires(E& e) {
  { e.observe() } -> std::same_as<task<result<Observation>>>;
};
/// `e.execute(chunk)` with a const ActionChunk& returns task<result<ChunkRecord>>: runs the first
/// chunk.execute_steps actions (already cut to the step budget) and records the chunk — sampled frames, telemetry
/// per arm, gripper events (each in the chunk in which it happened), boundary poses. The runtime numbers the
/// record (index and step range) itself.
template <class E>
concept ExecutesChunks = requires(E& e, const ActionChunk& chunk) {
  { e.execute(chunk) } -> std::same_as<task<result<ChunkRecord>>>;
};
/// `e.hold()` returns task<result<void>> — OPTIONAL: stop the robot where it is and keep it there (servo-hold the
/// arms at their pose, grippers as commanded), as on an emergency stop. run_episode() calls it exactly once when
/// the episode is cancelled, after every other call on the environment has returned; it is not itself
/// cancellable, so it must return promptly. An environment without it is named in the trace at the cancellation
/// ("environment has no hold(): its own safety layer must stop the robot"); a hold() of another signature is an
/// error (diagnose::environment), never silently skipped. Make execute() honour the cancellation slot too (a
/// robot streaming a chunk stops streaming), so that the hold comes at once.
template <class E>
concept Holds = requires(E& e) {
  { e.hold() } -> std::same_as<task<result<void>>>;
};
/// `e.servo(command)` with a const ServoCommand& runs ONE control step and returns
/// task<result<std::vector<ArmState>>>, the state of every arm after it.
template <class E>
concept Servos = requires(E& e, const ServoCommand& command) {
  { e.servo(command) } -> std::same_as<task<result<std::vector<ArmState>>>>;
};
/// `e.depth(camera)` with a std::string_view returns task<result<DepthImage>> (linear depth [m]).
template <class E>
concept ReportsDepth = requires(E& e, std::string_view camera) {
  { e.depth(camera) } -> std::same_as<task<result<DepthImage>>>;
};
/// `e.camera_model(camera)` returns result<CameraModel> (OpenCV axes, row 0 at the top).
template <class E>
concept ModelsCameras = requires(E& e, std::string_view camera) {
  { e.camera_model(camera) } -> std::same_as<result<CameraModel>>;
};
/// `e.reset(seed)` with a std::uint64_t returns task<result<void>>.
template <class E>
concept Resets = requires(E& e, std::uint64_t seed) {
  { e.reset(seed) } -> std::same_as<task<result<void>>>;
};
/// `p.infer(observation, instruction)` with a const Observation& and a std::string_view returns
/// task<result<ActionChunk>> whose execute_steps is in 1..H.
template <class P>
concept InfersChunks = requires(P& p, const Observation& observation, std::string_view instruction) {
  { p.infer(observation, instruction) } -> std::same_as<task<result<ActionChunk>>>;
};
/// `p.infer(observation, instruction, prefix)` with a const ActionPrefix& as well — OPTIONAL: real-time chunking.
/// With inference overlapped with execution (EpisodeConfig::overlap), the robot executes `prefix` while the call
/// runs; a policy that conditions on it returns a chunk whose first prefix.delay_steps() rows are the prefix and
/// whose rest continues from it (Black et al. 2025 inpaint it with a soft mask). Without this member the runtime
/// applies its seam rule instead (OverlapOptions::seam). A policy whose support depends on its server may also
/// have `bool conditions_on_prefix() const` (false: the runtime uses the two-argument infer and its seam rule).
template <class P>
concept InfersAfterPrefix = requires(P& p, const Observation& observation, std::string_view instruction,
                                     const ActionPrefix& prefix) {
  { p.infer(observation, instruction, prefix) } -> std::same_as<task<result<ActionChunk>>>;
};
/// `s.screen(window, episode)` with a const Window& and a const EpisodeView& returns task<result<Screening>>
/// with a risk in 0..10. An error or any other score is a flag (fail closed).
template <class S>
concept ScreensWindows = requires(S& s, const Window& window, const EpisodeView& episode) {
  { s.screen(window, episode) } -> std::same_as<task<result<Screening>>>;
};
/// `j.decide(input)` with a const JudgeInput& returns task<result<Decision>>. In verification mode the decision
/// must carry expectation_check; an intervene verdict there is not acted upon.
template <class J>
concept Decides = requires(J& j, const JudgeInput& input) {
  { j.decide(input) } -> std::same_as<task<result<Decision>>>;
};
/// `j.review(input)` with a const ReviewInput& returns task<result<Review>>: continue with the next segment,
/// fixed (hand back) or give up.
template <class J>
concept Reviews = requires(J& j, const ReviewInput& input) {
  { j.review(input) } -> std::same_as<task<result<Review>>>;
};
/// `r.execute(segment, context)` with a const Segment& and a RepairContext& returns task<result<SegmentReport>>.
/// It counts every control step with context.count_steps(), stops as soon as context.episode_should_end(), and
/// runs act steps through context.act_chunk().
template <class R>
concept ExecutesSegments = requires(R& r, const Segment& segment, RepairContext& context) {
  { r.execute(segment, context) } -> std::same_as<task<result<SegmentReport>>>;
};
/// `c.now()` returns duration since the clock's epoch; `c.sleep_for(d)` returns task<void>.
template <class C>
concept TellsTime = requires(C& c, duration d) {
  { c.now() } -> std::same_as<duration>;
  { c.sleep_for(d) } -> std::same_as<task<void>>;
};
/// `c.context()` returns the asio::io_context& it drives; `c.run()` drives it until it is idle;
/// `c.job_started()` / `c.job_finished()` bracket work offloaded to other threads.
template <class C>
concept DrivesContext = requires(C& c) {
  { c.context() } -> std::same_as<asio::io_context&>;
  c.run();
  c.job_started();
  c.job_finished();
};

// ---- the concepts ------------------------------------------------------------------------------------------

/// Oracle — the task-success predicate of a simulator. Only the evaluation harness holds one, to score and to
/// end an episode; the supervisor never sees it.
template <class O>
concept Oracle = ReadsSuccess<O>;

/// Environment — a robot or simulator the policy acts in: Observes and ExecutesChunks (and, optionally, Holds).
template <class E>
concept Environment = Observes<E> && ExecutesChunks<E>;

/// CartesianControl — an Environment whose arms take one Cartesian control step at a time (repairs): Servos.
template <class E>
concept CartesianControl = Environment<E> && Servos<E>;

/// DepthSensing — cameras that report depth and their model (for back-projecting a pixel).
template <class E>
concept DepthSensing = ReportsDepth<E> && ModelsCameras<E>;

/// Resettable — a simulator that can be put back into a seeded scene (learning and experiments only; the method
/// itself never resets: retreat returns the arm, not the scene).
template <class E>
concept Resettable = Resets<E>;

/// Policy — the embodied model (System 1): InfersChunks (and, optionally, InfersAfterPrefix).
template <class P>
concept Policy = InfersChunks<P>;

/// Screener — the fast, high-recall risk scorer of every window: ScreensWindows, and it must not be an Oracle
/// (the supervisor must not be able to read the success signal).
template <class S>
concept Screener = ScreensWindows<S> && !Oracle<S>;

/// Judge — the frontier VLM (System 2): Decides (decision and verification calls) and Reviews (segments), and
/// it must not be an Oracle.
template <class J>
concept Judge = Decides<J> && Reviews<J> && !Oracle<J>;

/// RepairExecutor — turns one plan segment into motion (the primitive executor plugs in here).
template <class R>
concept RepairExecutor = ExecutesSegments<R>;

/// Clock — time for the runtime and the adapters (runtime/clock.hpp has RealClock and VirtualClock).
template <class C>
concept Clock = TellsTime<C> && DrivesContext<C>;

/// Readable diagnostics: run_episode() calls these so that a wrong adapter says which requirement it misses.
/// Each checks the sub-concepts above, one static_assert per requirement.
namespace diagnose {
template <class E>
constexpr bool environment() {
  static_assert(Observes<E>,
                "spotter: your environment does not model spotter::Environment: did you implement "
                "`spotter::task<spotter::result<spotter::Observation>> observe()`?");
  static_assert(ExecutesChunks<E>,
                "spotter: your environment does not model spotter::Environment: did you implement "
                "`spotter::task<spotter::result<spotter::ChunkRecord>> execute(const spotter::ActionChunk&)`?");
  if constexpr (requires { &E::hold; })  // a hold() of the wrong signature would be skipped on a cancellation
    static_assert(Holds<E>,
                  "spotter: your environment's hold() is not `spotter::task<spotter::result<void>> hold()`: "
                  "run_episode() could not tell it to hold when the episode is cancelled");
  return true;
}
template <class P>
constexpr bool policy() {
  static_assert(InfersChunks<P>,
                "spotter: your policy does not model spotter::Policy: did you implement "
                "`spotter::task<spotter::result<spotter::ActionChunk>> infer(const spotter::Observation&, "
                "std::string_view instruction)`?");
  if constexpr (requires { &P::conditions_on_prefix; })
    static_assert(
        requires(const P& p) {
          { p.conditions_on_prefix() } -> std::convertible_to<bool>;
        },
        "spotter: your policy's conditions_on_prefix() is not `bool conditions_on_prefix() const`");
  return true;
}
template <class S>
constexpr bool screener() {
  static_assert(!Oracle<S>, "spotter: a screener must not hold the success predicate (it models spotter::Oracle)");
  static_assert(ScreensWindows<S>,
                "spotter: your screener does not model spotter::Screener: did you implement "
                "`spotter::task<spotter::result<spotter::Screening>> screen(const spotter::Window&, "
                "const spotter::EpisodeView&)`?");
  return true;
}
template <class J>
constexpr bool judge() {
  static_assert(!Oracle<J>, "spotter: a judge must not hold the success predicate (it models spotter::Oracle)");
  static_assert(Decides<J>,
                "spotter: your judge does not model spotter::Judge: did you implement "
                "`spotter::task<spotter::result<spotter::Decision>> decide(const spotter::JudgeInput&)`?");
  static_assert(Reviews<J>,
                "spotter: your judge does not model spotter::Judge: did you implement "
                "`spotter::task<spotter::result<spotter::Review>> review(const spotter::ReviewInput&)`?");
  return true;
}
template <class R>
constexpr bool repair_executor() {
  static_assert(ExecutesSegments<R>,
                "spotter: your repair executor does not model spotter::RepairExecutor: did you "
                "implement `spotter::task<spotter::result<spotter::SegmentReport>> "
                "execute(const spotter::Segment&, spotter::RepairContext&)`?");
  return true;
}
template <class C>
constexpr bool clock() {
  static_assert(TellsTime<C>,
                "spotter: your clock does not model spotter::Clock: did you implement `spotter::duration now()` "
                "and `spotter::task<void> sleep_for(spotter::duration)`? (or use spotter::RealClock or "
                "spotter::VirtualClock)");
  static_assert(DrivesContext<C>,
                "spotter: your clock does not model spotter::Clock: did you implement `asio::io_context& "
                "context()`, `run()`, `job_started()` and `job_finished()`? (or use spotter::RealClock or "
                "spotter::VirtualClock)");
  return true;
}
}  // namespace diagnose

}  // namespace spotter
