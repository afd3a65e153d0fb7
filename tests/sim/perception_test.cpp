// The no-network judge's colour perception on rendered scenes, against ground truth the test reads from the world
// (the judge never does): where the point it aims at lands (its pixel lifted with the rendered depth) relative to
// the object's top, over fixed seeds with their distractors, lighting and table textures.
#include <algorithm>
#include <catch2/catch.hpp>
#include <cstdio>

#include "spotter/backends/heuristic/tabletop_supervisor.hpp"
#include "spotter/backends/sim/tabletop_world.hpp"
#include "spotter/primitives/back_projection.hpp"

using namespace spotter;

namespace {
// Half the height of each task object [m]: ground truth from the scene, for the test's measurement only.
double half_height(std::string_view object) { return object == "can" ? 0.04 : object == "cube" ? 0.02 : 0.025; }

struct Localisation {
  std::vector<double> errors_m;  // horizontal distance of the aimed point to the object's centre
  int unseen = 0;                // no region of the colour at all
};

Localisation localise(std::string_view task_id, std::string_view camera, int episodes) {
  auto task = sim::find_task(task_id);
  REQUIRE(task);
  const auto target = heuristic::target_of(task->instruction);
  REQUIRE(target);
  Localisation out;
  for (int e = 0; e < episodes; ++e) {
    auto world = sim::TabletopWorld::create(*task, sim::environment_seed(700, static_cast<std::uint64_t>(e)));
    REQUIRE(world);
    auto view = (*world)->render(camera);
    auto model = (*world)->camera_model(camera);
    REQUIRE(view);
    REQUIRE(model);
    const auto pixel = heuristic::locate(view->rgb, target->colour, true);
    if (!pixel) {
      ++out.unseen;
      continue;
    }
    const Eigen::Vector3d truth =
        task->object.empty() ? (*world)->handle_position() : (*world)->object_position(task->object);
    auto point = back_project_pixel(*model, view->depth, pixel->first, pixel->second);
    REQUIRE(point);
    out.errors_m.push_back((point->head<2>() - truth.head<2>()).norm());
    if (std::getenv("SPOTTER_PROBE"))
      std::printf("%s %s %d: pixel (%d, %d) -> %.3f %.3f %.3f, truth %.3f %.3f %.3f (top %.3f)\n",
                  std::string(task_id).c_str(), std::string(camera).c_str(), e, pixel->first, pixel->second, point->x(),
                  point->y(), point->z(), truth.x(), truth.y(), truth.z(),
                  task->object.empty() ? truth.z() : truth.z() + half_height(task->object));
  }
  std::sort(out.errors_m.begin(), out.errors_m.end());
  return out;
}
double quantile(const std::vector<double>& sorted, double q) {
  return sorted.empty() ? 1e9 : sorted[static_cast<std::size_t>(q * static_cast<double>(sorted.size() - 1))];
}
}  // namespace

TEST_CASE("the judge's colour perception over 16 seeds per task: the error distribution of where it aims",
          "[sim][perception]") {
  // Reported per task and camera (median, 90th percentile, share within 2 cm of the object's centre); the left
  // camera, which the judge aims with, must put half its points within 2 cm and at least 10 of 16 there. The
  // misses are what a colour-word judge gets wrong: a distractor of a similar colour that looks larger.
  for (const char* task :
       {"PickLimeToPlate", "PickCubeToPlate", "PickCanToPlate", "PickLimeFromBowlToPlate", "OpenDrawer"}) {
    for (const char* camera : {"left", "right"}) {
      const Localisation l = localise(task, camera, 16);
      const auto within = [&](double m) {
        return std::count_if(l.errors_m.begin(), l.errors_m.end(), [&](double e) { return e <= m; });
      };
      WARN(task << " " << camera << ": median " << 100 * quantile(l.errors_m, 0.5) << " cm, 90th percentile "
                << 100 * quantile(l.errors_m, 0.9) << " cm, " << within(0.02) << " of " << l.errors_m.size()
                << " within 2 cm, " << l.unseen << " unseen");
      if (std::string_view(camera) == "left") {  // the camera the judge aims with
        CHECK(quantile(l.errors_m, 0.5) < 0.02);
        CHECK(within(0.02) >= 10);  // of 16: distractors of similar colour take the rest (measured: 12-16)
      }
    }
  }
}
