// Archetypes (minimal models) of every concept, and types that miss one requirement each.
#include "spotter/concepts.hpp"

#include "spotter/runtime/clock.hpp"
#include "spotter/testing/doubles.hpp"

using namespace spotter;

namespace archetype {
struct Environment {
  task<result<Observation>> observe();
  task<result<ChunkRecord>> execute(const ActionChunk&);
};
struct CartesianEnvironment : Environment {
  task<result<std::vector<ArmState>>> servo(const ServoCommand&);
};
struct Depth {
  task<result<DepthImage>> depth(std::string_view);
  result<CameraModel> camera_model(std::string_view);
};
struct Reset {
  task<result<void>> reset(std::uint64_t);
};
struct Oracle {
  bool task_succeeded();
};
struct Policy {
  task<result<ActionChunk>> infer(const Observation&, std::string_view);
};
struct Screener {
  task<result<Screening>> screen(const Window&, const EpisodeView&);
};
struct Judge {
  task<result<Decision>> decide(const JudgeInput&);
  task<result<Review>> review(const ReviewInput&);
};
struct Repairer {
  task<result<SegmentReport>> execute(const Segment&, RepairContext&);
};
}  // namespace archetype

namespace negative {
struct NoExecute {
  task<result<Observation>> observe();
};
struct SyncObserve {  // returns the value instead of a task
  result<Observation> observe();
  task<result<ChunkRecord>> execute(const ActionChunk&);
};
struct ThrowingStyle {  // no result<>: failures would have to be exceptions
  task<Observation> observe();
  task<ChunkRecord> execute(const ActionChunk&);
};
struct PolicyWithoutInstruction {
  task<result<ActionChunk>> infer(const Observation&);
};
struct OmniscientScreener : archetype::Screener {  // can read the success signal: refused
  bool task_succeeded();
};
struct JudgeWithoutReview {
  task<result<Decision>> decide(const JudgeInput&);
};
struct OmniscientJudge : archetype::Judge {
  bool task_succeeded();
};
struct DepthWithoutModel {
  task<result<DepthImage>> depth(std::string_view);
};
}  // namespace negative

static_assert(Environment<archetype::Environment>);
static_assert(!Environment<negative::NoExecute>);
static_assert(!Environment<negative::SyncObserve>);
static_assert(!Environment<negative::ThrowingStyle>);
static_assert(CartesianControl<archetype::CartesianEnvironment>);
static_assert(!CartesianControl<archetype::Environment>);
static_assert(DepthSensing<archetype::Depth>);
static_assert(!DepthSensing<negative::DepthWithoutModel>);
static_assert(Resettable<archetype::Reset>);
static_assert(!Resettable<archetype::Environment>);
static_assert(Oracle<archetype::Oracle>);
static_assert(!Oracle<archetype::Screener>);
static_assert(Policy<archetype::Policy>);
static_assert(!Policy<negative::PolicyWithoutInstruction>);
static_assert(Screener<archetype::Screener>);
static_assert(!Screener<negative::OmniscientScreener>);
static_assert(Judge<archetype::Judge>);
static_assert(!Judge<negative::JudgeWithoutReview>);
static_assert(!Judge<negative::OmniscientJudge>);
static_assert(RepairExecutor<archetype::Repairer>);
static_assert(!RepairExecutor<archetype::Judge>);
static_assert(Clock<VirtualClock>);
static_assert(Clock<RealClock>);
static_assert(!Clock<archetype::Policy>);

// The test doubles model what they stand in for.
static_assert(CartesianControl<testing::ScriptedEnvironment>);
static_assert(Policy<testing::ScriptedPolicy>);
static_assert(Screener<testing::ScriptedScreener>);
static_assert(Judge<testing::ScriptedJudge>);
static_assert(RepairExecutor<testing::ScriptedRepairExecutor>);

// The readable diagnostics accept every model (their failing branches are compile errors by design).
static_assert(diagnose::environment<archetype::Environment>());
static_assert(diagnose::policy<archetype::Policy>());
static_assert(diagnose::screener<archetype::Screener>());
static_assert(diagnose::judge<archetype::Judge>());
static_assert(diagnose::repair_executor<archetype::Repairer>());
static_assert(diagnose::clock<VirtualClock>());

// Every check in this file is a static_assert: it fails the build, not a test run.
static_assert(Environment<archetype::Environment>);
static_assert(!Screener<negative::OmniscientScreener>);
