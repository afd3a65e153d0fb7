// Must NOT compile: one adapter misses one requirement (chosen with -DWRONG_<CONCEPT>). The tests check that the
// compiler's message names the concept and the missing member, not a wall of template errors. Without a
// -DWRONG_... it must compile (the control).
#include "spotter/runtime/clock.hpp"
#include "spotter/runtime/run_episode.hpp"
#include "spotter/testing/doubles.hpp"

namespace wrong {
struct Environment {  // forgot execute()
  spotter::task<spotter::result<spotter::Observation>> observe();
};
struct Policy {  // infer() without the instruction
  spotter::task<spotter::result<spotter::ActionChunk>> infer(const spotter::Observation&);
};
struct Screener {  // returns a bare int
  spotter::task<int> screen(const spotter::Window&, const spotter::EpisodeView&);
};
struct Judge {  // forgot review()
  spotter::task<spotter::result<spotter::Decision>> decide(const spotter::JudgeInput&);
};
struct OmniscientJudge {  // a judge that could read the success oracle
  spotter::task<spotter::result<spotter::Decision>> decide(const spotter::JudgeInput&);
  spotter::task<spotter::result<spotter::Review>> review(const spotter::ReviewInput&);
  bool task_succeeded() const;
};
struct RepairExecutor {  // takes no RepairContext
  spotter::task<spotter::result<spotter::SegmentReport>> execute(const spotter::Segment&);
};
struct Clock {  // a clock without an io_context
  spotter::duration now() const;
  spotter::task<void> sleep_for(spotter::duration);
};
}  // namespace wrong

spotter::task<spotter::EpisodeResult> attempt(spotter::VirtualClock& clock, spotter::Trace& trace,
                                              const spotter::EpisodeConfig& config) {
  spotter::testing::ScriptedEnvironment env(clock);
  spotter::testing::ScriptedPolicy policy(clock, 32, 16);
  spotter::testing::ScriptedScreener screener(clock);
  spotter::testing::ScriptedJudge judge(clock);
  spotter::testing::ScriptedRepairExecutor repairer(clock);
  auto never = [] { return false; };
#if defined(WRONG_ENVIRONMENT)
  wrong::Environment bad;
  return spotter::run_episode(clock, spotter::Robot{bad, policy}, never, config, trace);
#elif defined(WRONG_POLICY)
  wrong::Policy bad;
  return spotter::run_episode(clock, spotter::Robot{env, bad}, never, config, trace);
#elif defined(WRONG_SCREENER)
  wrong::Screener bad;
  return spotter::run_episode(clock, spotter::Robot{env, policy}, spotter::Supervision{bad, judge, repairer}, never,
                              config, trace);
#elif defined(WRONG_JUDGE)
  wrong::Judge bad;
  return spotter::run_episode(clock, spotter::Robot{env, policy}, spotter::Supervision{screener, bad, repairer}, never,
                              config, trace);
#elif defined(OMNISCIENT_JUDGE)
  wrong::OmniscientJudge bad;
  return spotter::run_episode(clock, spotter::Robot{env, policy}, spotter::Supervision{screener, bad, repairer}, never,
                              config, trace);
#elif defined(WRONG_REPAIR_EXECUTOR)
  wrong::RepairExecutor bad;
  return spotter::run_episode(clock, spotter::Robot{env, policy}, spotter::Supervision{screener, judge, bad}, never,
                              config, trace);
#elif defined(WRONG_CLOCK)
  wrong::Clock bad;
  return spotter::run_episode(bad, spotter::Robot{env, policy}, never, config, trace);
#else  // the control: with the right adapters the same call compiles
  return spotter::run_episode(clock, spotter::Robot{env, policy}, spotter::Supervision{screener, judge, repairer},
                              never, config, trace);
#endif
}
