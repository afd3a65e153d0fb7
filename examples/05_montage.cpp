// What a VLM sees: one window of the embedded world (4 frames while the arm moves toward the object) as the montage
// the screener and the judge are sent, written as JPEG files: the plain grid (128 px tiles) and the VLM layout
// (labelled tiles, separators, left and right cameras cropped to the table, objects >= 24 px).
//   spotter_montage OUT_DIR [--task PickLimeToPlate] [--episode 0] [--image-px 128] [--png]
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <string>
#include <vector>

#include "spotter/backends/sim/tabletop_env.hpp"
#include "spotter/backends/vlm/image_encoding.hpp"
#include "spotter/backends/vlm/montage_labels.hpp"

using namespace spotter;

int main(int argc, char** argv) {
  if (argc < 2)
    return std::fprintf(stderr, "usage: %s OUT_DIR [--task NAME] [--episode N] [--image-px N] [--png]\n", argv[0]), 2;
  const std::string out = argv[1];
  std::string task_name = "PickLimeToPlate";
  int image_px = 128;
  std::uint64_t episode = 0;  // of seed 500: each episode its own layout, lighting, table and distractors
  bool png = false;
  for (int i = 2; i < argc; ++i) {
    const std::string flag = argv[i];
    if (flag == "--png") png = true;
    if (flag == "--task" && i + 1 < argc) task_name = argv[++i];
    if (flag == "--image-px" && i + 1 < argc) image_px = std::atoi(argv[++i]);
    if (flag == "--episode" && i + 1 < argc) episode = std::strtoull(argv[++i], nullptr, 10);
  }
  auto task = sim::find_task(task_name);
  if (!task) return std::fprintf(stderr, "%s\n", task.error().message.c_str()), 2;
  sim::WorldOptions options;
  options.image_px = image_px;
  auto world = sim::TabletopWorld::create(*task, sim::environment_seed(500, episode), options);
  if (!world) return std::fprintf(stderr, "%s\n", world.error().message.c_str()), 1;
  // Four frames, 8 control steps apart, while the hand moves toward the object (privileged: a demo, not a policy).
  auto chunk = std::make_shared<ChunkRecord>();
  for (int f = 0; f < 4; ++f) {
    for (int s = 0; s < 8; ++s) {
      const Eigen::Vector3d to =
          (*world)->object_position(task->object) + Eigen::Vector3d(0, 0, 0.08) - (*world)->arm().ee_pose.translation();
      Eigen::Matrix<double, 7, 1> action = Eigen::Matrix<double, 7, 1>::Zero();
      action.head<3>() = (to / sim::TabletopWorld::translation_scale_m).cwiseMax(-1).cwiseMin(1) * 0.5;
      action[6] = -1;
      (*world)->step(action);
    }
    Frame frame;
    frame.step = (*world)->steps();
    for (const char* camera : sim::TabletopWorld::cameras) {
      auto view = (*world)->render(camera);
      if (!view) return std::fprintf(stderr, "%s\n", view.error().message.c_str()), 1;
      frame.images.push_back(NamedImage{camera, view->rgb});
    }
    chunk->frames.push_back(std::move(frame));
  }
  std::vector<ChunkPtr> chunks{chunk};
  const auto write = [&](const std::string& name, const MontageLayout& layout) {
    Montage montage = build_montage(chunks, layout);
    vlm::draw_labels(montage);
    auto bytes = vlm::encode(montage.image, png ? vlm::ImageFormat::png : vlm::ImageFormat::jpeg, 85);
    if (!bytes) return false;
    const std::string file = out + "/" + name + (png ? ".png" : ".jpg");
    std::ofstream(file, std::ios::binary)
        .write(reinterpret_cast<const char*>(bytes->data()), static_cast<std::streamsize>(bytes->size()));
    std::printf("%s: %dx%d px; %s\n", file.c_str(), montage.image.width, montage.image.height,
                montage_caption(montage).c_str());
    return true;
  };
  const bool ok = write("montage-plain", MontageLayout{}) && write("montage-vlm", sim::vlm_montage_layout(**world));
  return ok ? 0 : 1;
}
