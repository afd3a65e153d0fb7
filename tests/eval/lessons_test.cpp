// General lessons: the file format and its validator (good and broken files, each problem named by file, line and
// field), retrieval on a fixed library, the confidence ladder, the merge of drafts and its conflicts, publication,
// the learning mode's guard of evaluation seeds, and a learned lesson changing what the no-network judge does.
#include <fmt/format.h>

#include <catch2/catch.hpp>
#include <filesystem>
#include <fstream>

#include "spotter/eval/config.hpp"
#include "spotter/eval/examples.hpp"
#include "spotter/eval/learning.hpp"
#include "spotter/eval/results.hpp"
#include "spotter/eval/run.hpp"
#include "spotter/io/read_file.hpp"
#include "spotter/lessons/lesson.hpp"
#include "spotter/lessons/retrieval.hpp"
#include "temp_dir.hpp"

using namespace spotter;
using namespace spotter::lessons;
namespace fs = std::filesystem;

namespace {

const std::string good = R"(+++
id = "grasp-long-objects-in-the-middle"
kind = "strategy"
title = "Grasp a long object in the middle"
applies_when = "A grasp of a bottle, a can or a bar lying or standing on the table."
keywords = ["bottle", "can", "slipped", "let go", "tipped over"]
confidence = "probable"
related = []
evidence = [
  { episode = "PickCanToPlate:195:3", attempt = "a grasp at its end slipped; one at its middle held" },
  { episode = "PickCanToPlate:195:9", attempt = "the same" },
]
+++

A long object grasped near an end turns in the fingers and slips, while one grasped at its middle stays.

## Why

The torque of its weight about the fingers grows with the distance to its centre of mass.

## How to apply

Aim the grasp at the middle of the object's region, half its seen height.

## Falsify

If grasps at the middle slip as often as grasps at an end, the lesson is wrong.
)";

void write(const fs::path& path, const std::string& text) {
  fs::create_directories(path.parent_path());
  std::ofstream(path, std::ios::binary) << text;
}

std::string replaced(std::string text, const std::string& from, const std::string& to) {
  const auto at = text.find(from);
  REQUIRE(at != std::string::npos);
  return text.replace(at, from.size(), to);
}

Lesson lesson(std::string id, LessonKind kind, std::vector<std::string> keywords, Scope scope = Scope::any,
              Confidence confidence = Confidence::single_shot) {
  Lesson l;
  l.id = std::move(id);
  l.kind = kind;
  l.title = "Do " + l.id;
  l.keywords = std::move(keywords);
  l.scope = scope;
  l.confidence = confidence;
  return l;
}

std::vector<std::string> ids(const std::vector<Retrieved>& r) {
  std::vector<std::string> out;
  for (const auto& x : r) out.push_back(x.lesson->id);
  return out;
}

}  // namespace

TEST_CASE("lessons: a good file parses, and formats back to itself", "[lessons]") {
  auto l = parse_lesson(good, "lib/grasp-long-objects-in-the-middle.md");
  REQUIRE(l);
  CHECK(l->kind == LessonKind::strategy);
  CHECK(l->keywords.size() == 5);
  CHECK(l->evidence.size() == 2);
  CHECK(l->evidence[1].episode == "PickCanToPlate:195:9");
  CHECK(l->confidence == Confidence::probable);
  CHECK(l->conclusion.starts_with("A long object grasped near an end"));
  CHECK(l->how_to_apply == "Aim the grasp at the middle of the object's region, half its seen height.");
  auto again = parse_lesson(format_lesson(*l), "x/grasp-long-objects-in-the-middle.md");
  REQUIRE(again);
  CHECK(*again == *l);
}

TEST_CASE("lessons: each broken file is named with its line and field", "[lessons]") {
  const std::string path = "lib/grasp-long-objects-in-the-middle.md";
  const auto problem = [&](const std::string& text) {
    const auto problems = validate_lesson(text, path);
    REQUIRE(problems.size() >= 1);
    return problems.front();
  };
  const auto problems = [&](const std::string& text) { return validate_lesson(text, path); };
  CHECK(problem("# no front matter\n") == path +
                                              ":1: front matter: the file must open with a line \"+++\" (TOML "
                                              "front matter)");
  CHECK(problem("+++\nid = \"x\"\n") == path + ":1: front matter: no closing \"+++\" line");
  CHECK(problem(replaced(good, "kind = \"strategy\"", "kind = \"wisdom\"")) ==
        path + ":3: kind: must be one of \"primitive\" | \"perception\" | \"strategy\" | \"failure\" | \"infra\"");
  CHECK(problem(replaced(good, "confidence = \"probable\"", "confidence = \"probable\"\ncolour = \"red\"")) ==
        path + ":8: colour: unknown field");
  CHECK(problem(replaced(good, R"(, "tipped over"])", "]")) ==
        path + ":6: keywords: needs 5 to 12 symptom keywords, has 4");
  CHECK(problem(replaced(good, R"("bottle", "can")", R"("bottle", "Can")")) ==
        path + ":6: keywords: \"Can\" must be non-empty and lower case");
  CHECK(problem(replaced(good, "title = \"Grasp a long", "title = \"The long")) ==
        path + ":4: title: must be imperative, opening with a verb (\"Grasp ...\")");
  CHECK(problem(replaced(good, "id = \"grasp-long-objects-in-the-middle\"", "id = \"grasp-long\"")) ==
        path + ":2: id: \"grasp-long\" is not the file's name \"grasp-long-objects-in-the-middle\"");
  CHECK(problem(replaced(good, "PickCanToPlate:195:9", "PickCanToPlate:195")) ==
        path + ":11: evidence: episode \"PickCanToPlate:195\" is not TASK:SEED:EPISODE");
  CHECK(problems(replaced(good, "evidence = [", "evidence = []\nold = [")) ==
        std::vector<std::string>{path + ":10: old: unknown field",
                                 path + ":9: evidence: must list at least one {episode = \"TASK:SEED:EPISODE\", "
                                        "attempt = \"...\"}"});
  CHECK(problem(replaced(good, "and slips, while", "and slips. While")) ==
        path + ":15: conclusion: must be one sentence ending with a full stop");
  CHECK(problem(replaced(good, "## How to apply", "## Usage")) ==
        path + ":21: body: expected the heading \"## How to apply\", got \"## Usage\"");
  CHECK(problem(replaced(good,
                         "## Falsify\n\nIf grasps at the middle slip as often as grasps at an end, the lesson is "
                         "wrong.\n",
                         "")) == path + ":25: body: missing the section \"## Falsify\"");
  CHECK(problem(replaced(good,
                         "The torque of its weight about the fingers grows with the distance to its centre of "
                         "mass.",
                         "")) == path + ":17: body: the section \"## Why\" is empty");
  CHECK_THAT(problem(replaced(good, "keywords = [", "keywords = [[")),
             Catch::StartsWith(path + ":7: front matter: Error while parsing array"));  // where toml++ saw it
  CHECK(problem(replaced(good, "## Why", "##")) == path + ":17: body: expected the heading \"## Why\", got \"##\"");
  CHECK(problem(replaced(good, "confidence = \"probable\"", "confidence = \"verified\"")) ==
        path +
            ":7: confidence: \"verified\" claims more than the evidence shows (\"probable\"; verified needs 3 "
            "episodes over 2 tasks, probable 2 episodes)");
  CHECK(problem(replaced(good, "PickCanToPlate:195:9", "PickCanToPlate:0195:3")).find("claims more") !=
        std::string::npos);  // one episode written two ways is one episode
  // Every problem of a file, not just the first.
  CHECK(validate_lesson(replaced(replaced(good, "kind = \"strategy\"", "kind = 3"), "confidence = \"probable\"", ""),
                        path)
            .size() == 2);
}

TEST_CASE("lessons: a library reads every file, names related ids it lacks, and its digest follows the bytes",
          "[lessons]") {
  const fs::path dir = test::fresh_temp_dir("lessons", "library");
  write(dir / "grasp-long-objects-in-the-middle.md", good);
  auto one = read_library(dir);
  REQUIRE(one);
  REQUIRE(one->lessons.size() == 1);
  CHECK(one->digest.size() == 16);
  write(dir / "grasp-long-objects-in-the-middle.md", replaced(good, "related = []", "related = [\"no-such-lesson\"]"));
  const auto report = load_library(dir);
  CHECK(report.problems.empty());
  REQUIRE(report.related_problems.size() == 1);
  CHECK(report.related_problems[0] == (dir / "grasp-long-objects-in-the-middle.md").string() +
                                          ": related: \"no-such-lesson\" names no lesson of "
                                          "the library");
  CHECK(report.library.digest != one->digest);
  fs::create_symlink(dir / "loop.md", dir / "loop.md");                              // a loop: not followed
  fs::create_symlink(dir / "grasp-long-objects-in-the-middle.md", dir / "link.md");  // a link: not a lesson
  CHECK(load_library(dir).library.lessons.size() == 1);
  write(dir / "broken.md", "+++\n");
  auto broken = read_library(dir);
  REQUIRE_FALSE(broken);
  CHECK_THAT(broken.error().message, Catch::Contains("broken.md:1: front matter: no closing"));
  CHECK_FALSE(read_library(dir / "missing"));
  fs::remove_all(dir);
}

TEST_CASE("lessons: the confidence ladder", "[lessons]") {
  const Evidence a{"PickCanToPlate:195:1", "x"}, b{"PickCanToPlate:195:2", "x"}, c{"PickCanToPlate:195:3", "x"},
      d{"PickCubeToPlate:195:1", "x"};
  CHECK(confidence_from({a}) == Confidence::single_shot);
  CHECK(confidence_from({a, a}) == Confidence::single_shot);  // one episode twice is one episode
  CHECK(confidence_from({a, b}) == Confidence::probable);
  CHECK(confidence_from({a, b, c}) == Confidence::probable);  // three episodes of one task
  CHECK(confidence_from({a, b, d}) == Confidence::verified);  // three episodes over two tasks
}

TEST_CASE("lessons: retrieval fills the task, primitive and situation slots, within the limit, deterministically",
          "[lessons]") {
  Library library;
  library.lessons = {
      lesson("aim-with-the-wrist-camera", LessonKind::primitive, {"move to", "wrist camera", "descent", "x1", "x2"}),
      lesson("can-from-the-right", LessonKind::perception, {"can", "closed on nothing", "x3", "x4", "x5"}),
      lesson("cube-from-the-right", LessonKind::perception, {"cube", "closed on nothing", "x3", "x4", "x5"}),
      lesson("drawer-pull-straight", LessonKind::strategy, {"drawer", "handle", "pull", "x6", "x7"}, Scope::mechanism),
      lesson("drop-means-regrasp", LessonKind::failure, {"let go", "in the air", "empty hand", "x8", "x9"}),
      lesson("empty-after-repair", LessonKind::failure, {"after a repair", "empty hand", "x1", "x2", "x3"}),
      lesson("grip-the-can-low", LessonKind::strategy, {"can", "tipped", "x1", "x2", "x3"}, Scope::any,
             Confidence::verified),
      lesson("infra-retry-timeouts", LessonKind::infra, {"timeout", "server", "x1", "x2", "x3"}),
      lesson("unmatched", LessonKind::strategy, {"zebra", "x1", "x2", "x3", "x4"}),
  };
  std::sort(library.lessons.begin(), library.lessons.end(), [](auto& a, auto& b) { return a.id < b.id; });
  Situation s;
  s.instruction = "pick up the blue can and place it on the white plate";
  s.evidence = "two consecutive flagged checks; the gripper closed on nothing (2 mm) at step 40";
  s.gripper_closed = true;

  const auto judging = retrieve(library, s, CallKind::judging);
  // Task slot: the two "can" lessons (the one that also matches the situation first); no primitive lesson matched;
  // then the situation, up to the limit of 5: "closed on nothing" and "empty hand", ties by id.
  CHECK(ids(judging) == std::vector<std::string>{"can-from-the-right", "grip-the-can-low", "cube-from-the-right",
                                                 "drop-means-regrasp", "empty-after-repair"});
  CHECK(judging[0].task_score == 1);
  CHECK(judging[0].situation_score == 1);
  CHECK(judging[2].task_score == 0);
  CHECK(ids(retrieve(library, s, CallKind::judging)) == ids(judging));  // the same again

  // Repairing: the primitive lessons come unmatched too; never a mechanism lesson on a pick-and-place task.
  s.after_intervention = true;
  const auto repairing = retrieve(library, s, CallKind::repairing);
  // (after a repair, the lesson on an empty hand after a repair matches twice and comes first in its slot)
  CHECK(ids(repairing) == std::vector<std::string>{"can-from-the-right", "grip-the-can-low",
                                                   "aim-with-the-wrist-camera", "infra-retry-timeouts",
                                                   "empty-after-repair", "cube-from-the-right", "drop-means-regrasp"});
  for (const auto& r : repairing) CHECK(r.lesson->id != "drawer-pull-straight");

  // The limit holds: 5 when judging.
  Library many;
  for (int i = 0; i < 12; ++i)
    many.lessons.push_back(
        lesson(fmt::format("l{:02}", i), LessonKind::failure, {"closed on nothing", "a", "b", "c", "d"}));
  CHECK(retrieve(many, s, CallKind::judging).size() == 5);
  CHECK(retrieve(many, s, CallKind::repairing).size() == 8);
  CHECK(ids(retrieve(many, s, CallKind::judging)).front() == "l00");  // ties by id

  // A mechanism task sees the drawer lesson, and the title index hides the other family's lessons.
  Situation drawer;
  drawer.instruction = "open the drawer by its yellow handle";
  CHECK(ids(retrieve(library, drawer, CallKind::judging)).front() == "drawer-pull-straight");
  CHECK_THAT(title_index(library, drawer.instruction), Catch::Contains("[drawer-pull-straight]"));
  CHECK(title_index(library, s.instruction).find("drawer-pull-straight") == std::string::npos);
  CHECK(families_of("hold the drawer open and put the red cube in it").pick_and_place);
  CHECK(families_of("hold the drawer open and put the red cube in it").mechanism);
}

TEST_CASE("lessons: corroborating drafts merge up the ladder, conflicting ones go aside, publication validates",
          "[lessons]") {
  const fs::path dir = test::fresh_temp_dir("lessons", "merge");
  const fs::path inbox = dir / "inbox", library = dir / "library";
  auto base = parse_lesson(good, "grasp-long-objects-in-the-middle.md");
  REQUIRE(base);
  Lesson first = *base;
  first.confidence = Confidence::single_shot;
  first.evidence = {{"PickCanToPlate:195:3", "run 1"}};
  first.choice = "grasp.aim-at-centre";
  write(library / (first.id + ".md"), format_lesson(first));
  // A draft of the same lesson from two more episodes, one of another task: verified.
  Lesson draft = first;
  draft.evidence = {{"PickCanToPlate:195:9", "run 2"}, {"PickCubeToPlate:195:4", "run 2"}};
  draft.keywords.push_back("slips");
  write(inbox / (draft.id + ".md"), format_lesson(draft));
  // Two drafts whose choices undo each other in the same situation.
  Lesson right = first;
  right.id = "look-right-first";
  right.title = "Look with the right camera first";
  right.choice = "look.right-camera-first";
  right.applies_when = "A missed grasp of the lime.";
  Lesson left = right;
  left.id = "look-left-first";
  left.title = "Look with the left camera first";
  left.choice = "!look.right-camera-first";
  write(inbox / "look-right-first.md", format_lesson(right));
  write(inbox / "look-left-first.md", format_lesson(left));
  write(inbox / "broken.md", "+++\nid = 1\n+++\n");

  auto merged = eval::merge_lessons(inbox.string(), library.string());
  REQUIRE(merged);
  REQUIRE(merged->merged.size() == 1);
  CHECK(merged->conflicts.size() == 2);
  CHECK_THAT(merged->conflicts[0], Catch::Contains("opposite choices in the same situation"));
  CHECK(merged->problems.size() >= 1);
  CHECK(fs::exists(inbox / "conflicts" / "look-left-first.md"));
  CHECK(fs::exists(inbox / "merged" / (draft.id + ".md")));
  CHECK(fs::exists(inbox / "broken.md"));  // an invalid draft stays where it is
  auto reviewed = parse_lesson(*io::read_text(merged->merged[0], 1 << 20), merged->merged[0]);
  REQUIRE(reviewed);
  CHECK(reviewed->evidence.size() == 3);
  CHECK(reviewed->confidence == Confidence::verified);
  CHECK(std::count(reviewed->keywords.begin(), reviewed->keywords.end(), "slips") == 1);

  auto published = eval::publish_lessons((inbox / "review").string(), library.string());
  REQUIRE(published);
  CHECK(published->size() == 1);
  auto lib = read_library(library);
  REQUIRE(lib);
  CHECK(lib->lessons.front().confidence == Confidence::verified);
  CHECK_FALSE(fs::exists(inbox / "review" / (draft.id + ".md")));

  // A reviewed lesson whose related id names nothing publishes nothing at all.
  Lesson dangling = *reviewed;
  dangling.id = "grip-it-low";
  dangling.title = "Grip it low";
  dangling.related = {"no-such-lesson"};
  write(inbox / "review" / "grip-it-low.md", format_lesson(dangling));
  auto refused = eval::publish_lessons((inbox / "review").string(), library.string());
  REQUIRE_FALSE(refused);
  CHECK_THAT(refused.error().message, Catch::Contains("nothing was published"));
  CHECK_THAT(refused.error().message, Catch::Contains("\"no-such-lesson\" names no lesson"));
  CHECK_FALSE(fs::exists(library / "grip-it-low.md"));
  CHECK(read_library(library));
  fs::remove(inbox / "review" / "grip-it-low.md");
  // A second draft of the same id that makes another choice conflicts with the published lesson.
  Lesson other = *reviewed;
  other.choice = "look.right-camera-first";
  write(inbox / (other.id + ".md"), format_lesson(other));
  auto again = eval::merge_lessons(inbox.string(), library.string());
  REQUIRE(again);
  CHECK(again->merged.empty());
  REQUIRE(again->conflicts.size() == 1);
  CHECK_THAT(again->conflicts[0], Catch::Contains("different choices"));
  fs::remove_all(dir);
}

TEST_CASE("lessons: learning refuses evaluation seeds and sets not marked for it", "[lessons]") {
  const fs::path dir = test::fresh_temp_dir("lessons", "guard");
  eval::EvalConfig config;
  const auto check = [&](const std::string& name) {
    auto set = eval::load_set(config, name);
    REQUIRE(set);
    return eval::check_learning_set(config, name, *set, {});
  };
  CHECK(check("builtin:tabletop-learning"));
  auto evaluation = check("builtin:tabletop-full");
  REQUIRE_FALSE(evaluation);
  CHECK_THAT(evaluation.error().message, Catch::Contains("is not a learning set"));
  write(dir / "unmarked.txt", "PickCubeToPlate:195:0\n");
  CHECK_FALSE(check((dir / "unmarked.txt").string()));
  // Seed 499, episode 1 is the scene of seed 500, episode 0 (256 (seed + episode)).
  write(dir / "sneaky.txt", "# purpose: learning\nPickCubeToPlate:195:0\nPickCubeToPlate:499:1\n");
  auto sneaky = check((dir / "sneaky.txt").string());
  REQUIRE_FALSE(sneaky);
  CHECK_THAT(sneaky.error().message,
             Catch::Contains("PickCubeToPlate:499:1 has the scene (environment seed 128000) of the evaluation "
                             "episode PickCubeToPlate:500:0 of builtin:tabletop-full"));
  // Another task's scene at that seed is no clash; a set named as an evaluation set is guarded too.
  write(dir / "other.txt", "# purpose: learning\nCloseDrawer:195:40\n");
  CHECK(check((dir / "other.txt").string()));
  write(dir / "mine.txt", "# purpose: evaluation\nCloseDrawer:235:0\n");
  auto set = eval::load_set(config, (dir / "other.txt").string());
  REQUIRE(set);
  auto mine = eval::check_learning_set(config, (dir / "other.txt").string(), *set, {(dir / "mine.txt").string()});
  REQUIRE_FALSE(mine);
  CHECK_THAT(mine.error().message, Catch::Contains("CloseDrawer:235:0"));
  fs::remove_all(dir);
}

TEST_CASE("lessons: a VLM judge's draft becomes a lesson with the harness's evidence, or is refused with why",
          "[lessons]") {
  const Evidence evidence{"PickCanToPlate:195:3", "builtin:tabletop-learning: failed; a retry told of it succeeded"};
  const std::string instruction = "pick up the blue can and put it on the plate";
  const auto reply = [](std::string title, std::string keywords, std::string kind = "strategy",
                        std::string how = "Close the fingers around the middle of the object.") {
    return fmt::format(
        R"({{"nothing_general":false,"kind":"{}","title":"{}","applies_when":"A grasp of a tall object.",)"
        R"("keywords":[{}],"conclusion":"A tall object slips when held at its top.","why":"The first grasp held )"
        R"(the top and slipped; the second held the middle and lifted.","how_to_apply":"{}",)"
        R"("falsify":"A tall object held at its top that lifts without slipping."}})",
        kind, title, keywords, how);
  };
  const std::string five = R"("slipped", "let go", "tall object", "top of the object", "in the air")";
  const auto good = eval::read_lesson_draft(reply("Grasp a tall object in its middle", five), instruction, evidence);
  REQUIRE(good.lesson);
  CHECK(good.problems.empty());
  CHECK(good.lesson->id == "grasp-a-tall-object-in-its-middle");
  CHECK(good.lesson->evidence == std::vector<Evidence>{evidence});  // the harness's, not the model's
  CHECK(good.lesson->confidence == Confidence::single_shot);
  CHECK(good.lesson->scope == Scope::pick_and_place);
  CHECK(good.lesson->choice.empty());  // the no-network judge cannot act on it
  // Fenced, with upper-case keywords and a full stop after the title: forgiven, as the judge's replies are.
  const auto fenced =
      eval::read_lesson_draft("Here it is:\n```json\n" +
                                  reply("Grasp a tall object in its middle.", R"("Slipped", "let go", "tall object", )"
                                                                              R"("top of the object", "in the air")") +
                                  "\n```",
                              instruction, evidence);
  REQUIRE(fenced.lesson);
  CHECK(fenced.lesson->id == good.lesson->id);
  CHECK(fenced.lesson->keywords.front() == "slipped");

  const auto nothing = eval::read_lesson_draft(R"({"nothing_general":true,"kind":"","title":"","applies_when":"",)"
                                               R"("keywords":[],"conclusion":"","why":"","how_to_apply":"",)"
                                               R"("falsify":""})",
                                               instruction, evidence);
  CHECK_FALSE(nothing.lesson);
  CHECK(nothing.problems.empty());

  const auto refused = [&](const std::string& text) {
    const auto d = eval::read_lesson_draft(text, instruction, evidence);
    CHECK_FALSE(d.lesson);
    std::string all;
    for (const auto& p : d.problems) all += p + "\n";
    return all;
  };
  CHECK_THAT(refused("I think the grasp slipped."), Catch::Contains("the reply is not JSON"));
  CHECK_THAT(refused(R"({"nothing_general":false,"title":"Grasp it"})"), Catch::Contains("kind: missing"));
  CHECK_THAT(refused(reply("Grasp a tall object in its middle", five, "hunch")),
             Catch::Contains("kind: \"hunch\" is not a kind"));
  CHECK_THAT(refused(reply("Grasp a tall object in its middle", R"("slipped", "let go")")),
             Catch::Contains("keywords: needs 5 to 12 symptom keywords, has 2"));
  CHECK_THAT(refused(reply("The middle of a tall object", five)), Catch::Contains("title: must be imperative"));
  CHECK_THAT(
      refused(reply("Grasp a tall object in its middle", five, "strategy", "On PickCanToPlate move 3 cm lower.")),
      Catch::Contains("names the scene (\"PickCanToPlate\")"));
  CHECK_THAT(refused(reply("Grasp the can of seed 195 in its middle", five)), Catch::Contains("names the scene"));
  // Another world's task, named by the episode.
  const auto other = eval::read_lesson_draft(
      reply("Grasp a tall object in its middle", five, "strategy", "On OpenMicrowave pull harder."),
      "open the microwave", {"OpenMicrowave:3:0", "a learning set"});
  CHECK_FALSE(other.lesson);
  REQUIRE_FALSE(other.problems.empty());
  CHECK_THAT(other.problems.front(), Catch::Contains("names the scene (\"OpenMicrowave\")"));
}

TEST_CASE("lessons: a learning run drafts a lesson that changes what the no-network judge does", "[lessons][eval]") {
  const fs::path dir = test::fresh_temp_dir("lessons", "learn");
  // A learning episode of the can in which the judge's default view (the left camera) fails the regrasp.
  write(dir / "set.txt", "# purpose: learning\nPickCanToPlate:195:2\n");
  eval::EvalConfig config;
  eval::LearnOptions options;
  options.set = (dir / "set.txt").string();
  options.out = (dir / "learn").string();
  auto learned = eval::learn(config, options);
  REQUIRE(learned);
  // One trial per choice, each the same episode from its reset; one of them rescued it.
  CHECK(fs::exists(dir / "learn" / "trials" / "default" / "results.jsonl"));
  CHECK(fs::exists(dir / "learn" / "trials" / "not-grasp-wrist-camera-aim" / "results.jsonl"));
  int rescues = 0;
  for (const auto& t : learned->tallies) rescues += static_cast<int>(t.rescued.size());
  CHECK(rescues >= 1);
  const fs::path draft = dir / "learn" / "inbox" / "look-for-the-can-in-the-right-camera-first.md";
  REQUIRE(fs::exists(draft));
  auto lesson = parse_lesson(*io::read_text(draft.string(), 1 << 20), draft);
  REQUIRE(lesson);
  CHECK(lesson->choice == "look.right-camera-first");
  CHECK(lesson->confidence == Confidence::single_shot);
  REQUIRE(lesson->evidence.size() == 1);
  CHECK(lesson->evidence[0].episode == "PickCanToPlate:195:2");
  CHECK(lesson->scope == Scope::pick_and_place);

  // The drafts as a library: the same episode with and without it, in one run.
  fs::create_directories(dir / "library");
  fs::copy_file(draft, dir / "library" / draft.filename());
  config.supervisor.lessons = (dir / "library").string();
  auto library = read_library(config.supervisor.lessons);
  REQUIRE(library);
  config.supervisor.library = std::make_shared<const Library>(std::move(*library));
  config.run.arms = {eval::Arm::spotter, eval::Arm::spotter_no_lessons};
  config.run.out = (dir / "run").string();
  auto set = eval::load_set(config, options.set);
  REQUIRE(set);
  eval::RunOptions run;
  run.set_name = options.set;
  auto report = eval::run_evaluation(config, *set, run);
  REQUIRE(report);
  REQUIRE_FALSE(report->failure);
  auto lines = eval::read_results(report->results_path);
  REQUIRE(lines);
  REQUIRE(lines->lines.size() == 2);
  for (const auto& line : lines->lines) {
    const std::string trace = *io::read_text((dir / "run" / line.trace).string(), 64 << 20);
    if (line.arm == eval::Arm::spotter) {
      CHECK(line.success);
      CHECK_THAT(trace, Catch::Contains("of the right camera (lessons: look-for-the-can-in-the-right-camera-first)"));
    } else {
      CHECK_FALSE(line.success);
      CHECK_THAT(trace, Catch::Contains("of the left camera"));
      CHECK(trace.find("(lessons:") == std::string::npos);
    }
  }
  // A learning run refuses what is not a learning set.
  options.set = "builtin:tabletop-quick";
  CHECK_FALSE(eval::learn(config, options));
  fs::remove_all(dir);
}

TEST_CASE("lessons: a config names its library and choices, refuses bad ones, and hashes what the lessons say",
          "[lessons]") {
  const fs::path dir = test::fresh_temp_dir("lessons", "config");
  auto bad_choice = eval::parse_config("[supervisor]\nchoices = [\"look.nowhere\"]\n", "c.toml");
  REQUIRE_FALSE(bad_choice);
  CHECK_THAT(bad_choice.error().message,
             Catch::Contains("supervisor.choices: \"look.nowhere\" is not a choice of the no-network judge (known: "
                             "look.right-camera-first"));
  CHECK(eval::parse_config("[supervisor]\nchoices = [\"!grasp.wrist-camera-aim\"]\n", "c.toml"));
  write(dir / "c.toml", "[supervisor]\nlessons = \"" + (dir / "library").string() + "\"\n");
  auto missing = eval::load_config((dir / "c.toml").string());
  REQUIRE_FALSE(missing);
  CHECK_THAT(missing.error().message, Catch::Contains("c.toml: supervisor.lessons: "));
  write(dir / "library" / "grasp-long-objects-in-the-middle.md", good);
  auto loaded = eval::load_config((dir / "c.toml").string());
  REQUIRE(loaded);
  REQUIRE(loaded->supervisor.library);
  CHECK(loaded->supervisor.library->lessons.size() == 1);
  const std::string before = eval::config_hash(*loaded);
  CHECK(before != eval::config_hash(eval::EvalConfig{}));
  CHECK(eval::to_toml(eval::EvalConfig{}).find("lessons") == std::string::npos);  // as before without lessons
  write(dir / "library" / "grasp-long-objects-in-the-middle.md", replaced(good, "half its seen height", "its middle"));
  auto edited = eval::load_config((dir / "c.toml").string());
  REQUIRE(edited);
  CHECK(eval::config_hash(*edited) != before);  // an edited library is another experiment
  fs::rename(dir / "library", dir / "moved");
  write(dir / "c2.toml", "[supervisor]\nlessons = \"" + (dir / "moved").string() + "\"\n");
  auto moved = eval::load_config((dir / "c2.toml").string());
  REQUIRE(moved);
  CHECK(eval::config_hash(*moved) == eval::config_hash(*edited));  // where it lies is not what it says
  fs::remove_all(dir);
}

TEST_CASE("examples: the selection order, approval, and the images dropped in a fixed order", "[lessons]") {
  const auto exemplar = [](std::string id, std::string task, std::string policy, lessons::TaskFamily family,
                           lessons::ExemplarKind kind, double score, bool approved) {
    lessons::Exemplar e;
    e.id = std::move(id);
    e.task = std::move(task);
    e.policy = std::move(policy);
    e.family = family;
    e.kind = kind;
    e.score = score;
    e.approved = approved;
    return e;
  };
  using lessons::ExemplarKind;
  using lessons::TaskFamily;
  std::vector<lessons::Exemplar> bank = {
      exemplar("a-any", "OpenDrawer", "scripted", TaskFamily::drawer, ExemplarKind::repair, 0.9, true),
      exemplar("b-family-pass", "PickLimeToPlate", "scripted", TaskFamily::pick_and_place, ExemplarKind::pass, 0.9,
               true),
      exemplar("c-family-repair", "PickCubeToPlate", "scripted", TaskFamily::pick_and_place, ExemplarKind::repair, 0.1,
               true),
      exemplar("d-task-other-policy", "PickCanToPlate", "openpi", TaskFamily::pick_and_place, ExemplarKind::pass, 0.5,
               true),
      exemplar("e-same-unapproved", "PickCanToPlate", "scripted", TaskFamily::pick_and_place, ExemplarKind::repair, 1.0,
               false),
  };
  const std::string can = "pick up the blue can and place it on the white plate";
  const auto pick = [&](std::string_view policy, std::string_view task, std::string_view instruction) {
    const lessons::Exemplar* e = lessons::select_exemplar(bank, policy, task, instruction);
    return e == nullptr ? std::string("none") : e->id;
  };
  CHECK(pick("scripted", "PickCanToPlate", can) == "d-task-other-policy");  // the same task; never an unapproved one
  bank[4].approved = true;
  CHECK(pick("scripted", "PickCanToPlate", can) == "e-same-unapproved");  // the same policy and task
  bank[4].approved = false;
  CHECK(pick("scripted", "PickLimeFromBowlToPlate", "pick the green lime from the bowl") ==
        "c-family-repair");  // the family, a repair before a better-scored pass
  CHECK(pick("scripted", "TurnOnStove", "turn on the stove") == "a-any");  // nothing closer: the best of the rest
  CHECK(lessons::family_of("open the drawer by its yellow handle") == TaskFamily::drawer);
  CHECK(lessons::family_of("close the cabinet door") == TaskFamily::door);
  CHECK(lessons::family_of("turn on the sink faucet") == TaskFamily::control);
  for (auto& e : bank) e.approved = false;
  CHECK(pick("scripted", "PickCanToPlate", can) == "none");

  lessons::Exemplar many;
  for (int i = 0; i < 14; ++i) many.images.push_back({fmt::format("{:02}.jpg", i), "", {}});
  const auto kept = lessons::exemplar_images(many, 3);
  REQUIRE(kept.size() == 3);
  CHECK(kept.back()->file == "02.jpg");
  CHECK(lessons::exemplar_images(many, 100).size() == 12);
}

TEST_CASE("examples: built from a learning run, validated, approved, and evaluation scenes refused",
          "[lessons][eval]") {
  const fs::path dir = test::fresh_temp_dir("lessons", "examples");
  write(dir / "set.txt", "# purpose: learning\nOpenDrawer:195:0\n");
  eval::EvalConfig config;
  config.run.arms = {eval::Arm::alone, eval::Arm::spotter};
  config.run.out = (dir / "run").string();
  auto set = eval::load_set(config, (dir / "set.txt").string());
  REQUIRE(set);
  eval::RunOptions run;
  run.set_name = (dir / "set.txt").string();
  auto report = eval::run_evaluation(config, *set, run);
  REQUIRE(report);
  REQUIRE_FALSE(report->failure);
  const fs::path bank = dir / "bank";
  auto built = eval::build_examples(config, (dir / "run").string(), bank.string());
  REQUIRE(built);
  CHECK(built->candidates == 1);  // the policy alone fails it, one repair fixes it
  REQUIRE(built->written.size() == 1);
  const fs::path folder = built->written[0];
  CHECK(folder.filename() == "opendrawer-195-0-scripted-spotter");
  auto e = eval::read_exemplar(folder);
  REQUIRE(e);
  CHECK_FALSE(e->approved);
  CHECK(e->family == lessons::TaskFamily::drawer);
  REQUIRE_FALSE(e->images.empty());
  CHECK(e->images[0].bytes.size() > 100);  // the montage the judge was shown, a JPEG
  CHECK(e->images[0].bytes[0] == 0xff);
  CHECK_THAT(e->narrative, Catch::Contains("missed handle: the fingers closed on nothing"));
  CHECK_THAT(e->telemetry, Catch::Contains("verdict"));
  CHECK_FALSE(eval::approve_example(bank.string(), e->id, ""));
  REQUIRE(eval::approve_example(bank.string(), e->id, "A. Reviewer"));
  auto approved = eval::read_bank(bank);
  REQUIRE(approved);
  REQUIRE(approved->exemplars.size() == 1);
  CHECK(approved->exemplars[0].approved_by == "A. Reviewer");
  CHECK(approved->digest.size() == 16);

  // Broken folders are named with the file, line and field.
  const std::string text = *io::read_text((folder / "exemplar.md").string(), 1 << 20);
  write(folder / "exemplar.md", replaced(text, "approved_by = \"A. Reviewer\"", "approved_by = \"\""));
  auto unsigned_approval = eval::read_exemplar(folder);
  REQUIRE_FALSE(unsigned_approval);
  CHECK_THAT(unsigned_approval.error().message,
             Catch::Contains("exemplar.md:10: approved_by: an approved exemplar names the person who approved it"));
  write(folder / "exemplar.md", replaced(text, "01-judge-1.jpg\"", "99.jpg\""));
  auto missing = eval::read_exemplar(folder);
  REQUIRE_FALSE(missing);
  CHECK_THAT(missing.error().message, Catch::Contains("exemplar.md:13: images: 99.jpg is missing"));
  write(folder / "exemplar.md", replaced(text, "id = \"opendrawer-195-0-scripted-spotter\"", "id = \"other\""));
  CHECK_FALSE(eval::read_exemplar(folder));
  write(folder / "exemplar.md", replaced(text, "score = ", "score = nan\nold_score = "));
  CHECK_FALSE(eval::read_exemplar(folder));
  write(folder / "exemplar.md", replaced(text, "01-judge-1.jpg\"", "..\""));
  CHECK_FALSE(eval::read_exemplar(folder));
  fs::create_symlink("/etc/passwd", folder / "02.jpg");  // would be sent to a server
  write(folder / "exemplar.md", replaced(text, "01-judge-1.jpg\"", "02.jpg\""));
  auto linked = eval::read_exemplar(folder);
  REQUIRE_FALSE(linked);
  CHECK_THAT(linked.error().message, Catch::Contains("02.jpg is missing (or not a regular file)"));
  std::string crlf;
  for (const char ch : text) crlf += ch == '\n' ? std::string("\r\n") : std::string(1, ch);
  write(folder / "exemplar.md", crlf);
  CHECK(eval::read_exemplar(folder));
  CHECK_FALSE(eval::approve_example(bank.string(), e->id, "A\x7f"));
  CHECK_FALSE(eval::approve_example(bank.string(), e->id, "\xff\xfe"));
  // Built again, an approved exemplar is kept as the person left it.
  write(folder / "exemplar.md", text);
  auto again = eval::build_examples(config, (dir / "run").string(), bank.string());
  REQUIRE(again);
  CHECK(again->written.empty());
  CHECK(again->kept.size() == 1);

  // A results directory of evaluation episodes is refused: by its set, and by its lines' scenes.
  write(dir / "evaluation" / "manifest.json", *io::read_text((dir / "run" / "manifest.json").string(), 1 << 20));
  eval::ResultLine alone, spotter;
  alone.task = spotter.task = "PickCubeToPlate";
  alone.seed = spotter.seed = 500;
  alone.arm = eval::Arm::alone;
  spotter.success = true;
  spotter.interventions = 1;
  spotter.trace = "traces/x.jsonl";
  write(dir / "evaluation" / "results.jsonl", eval::to_json(alone) + "\n" + eval::to_json(spotter) + "\n");
  auto refused = eval::build_examples(config, (dir / "evaluation").string(), bank.string());
  REQUIRE_FALSE(refused);
  CHECK_THAT(refused.error().message, Catch::Contains("PickCubeToPlate:500:0 has the scene (environment seed 128000) "
                                                      "of the evaluation episode PickCubeToPlate:500:0"));
  eval::RunOptions evaluation_run;
  config.run.out = (dir / "quick").string();
  auto quick = eval::load_set(config, "builtin:tabletop-quick");
  REQUIRE(quick);
  quick->resize(1);
  evaluation_run.set_name = "builtin:tabletop-quick";
  REQUIRE(eval::run_evaluation(config, *quick, evaluation_run));
  auto not_learning = eval::build_examples(config, (dir / "quick").string(), bank.string());
  REQUIRE_FALSE(not_learning);
  CHECK_THAT(not_learning.error().message, Catch::Contains("which is not a learning set"));
  fs::remove_all(dir);
}

TEST_CASE("examples: a bank whose images exceed the limit is refused, not held", "[lessons]") {
  const fs::path dir = test::fresh_temp_dir("lessons", "bank_limit");
  // Two exemplars of 12 and 5 images of 4 MiB each: 68 MiB, more than the 64 MiB a bank may hold.
  const std::string image = "\xff\xd8\xff" + std::string((4u << 20) - 3, '\0');
  for (const int count : {12, 5}) {
    lessons::Exemplar e;
    e.id = fmt::format("ex-{}", count);
    e.episode = "PickCubeToPlate:195:0";
    e.task = "PickCubeToPlate";
    e.instruction = "pick up the red cube and place it on the white plate";
    e.policy = "scripted";
    e.narrative = "Task: the cube.";
    for (int i = 0; i < count; ++i) {
      e.images.push_back({fmt::format("{:02}.jpg", i), "a window", {}});
      write(dir / e.id / e.images.back().file, image);
    }
    write(dir / e.id / "exemplar.md", eval::format_exemplar(e));
  }
  REQUIRE(eval::read_exemplar(dir / "ex-5"));  // each one is valid alone
  const auto report = eval::load_bank(dir);
  CHECK(report.exemplars.empty());
  REQUIRE(report.problems.size() == 1);
  CHECK_THAT(report.problems[0], Catch::Contains("its images total more than 64 MiB"));
  fs::remove(dir / "ex-12" / "exemplar.md");  // 20 MiB: within it
  CHECK(eval::read_bank(dir));
  fs::remove_all(dir);
}
