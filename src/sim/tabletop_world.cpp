// The MuJoCo tabletop world: scene generation from a task and a seed, control, rendering, the oracle.
#include "spotter/backends/sim/tabletop_world.hpp"

#include <GL/osmesa.h>
#include <fmt/format.h>
#include <mujoco/mujoco.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <mutex>
#include <random>

namespace spotter::sim {

const std::vector<TaskSpec>& builtin_tasks() {
  static const std::vector<TaskSpec> tasks = {
      {"PickLimeToPlate", "pick up the green lime and place it on the white plate", TaskKind::pick_place, "lime", false,
       300},
      {"PickCubeToPlate", "pick up the red cube and place it on the white plate", TaskKind::pick_place, "cube", false,
       300},
      {"PickCanToPlate", "pick up the blue can and place it on the white plate", TaskKind::pick_place, "can", false,
       300},
      {"PickLimeFromBowlToPlate", "take the green lime out of the bowl and place it on the white plate",
       TaskKind::pick_place, "lime", true, 320},
      {"OpenDrawer", "open the drawer by its yellow handle", TaskKind::open_drawer, "", false, 260},
      {"CloseDrawer", "push the drawer closed", TaskKind::close_drawer, "", false, 260},
      {"PutCubeInDrawer",
       "hold the drawer open by its yellow handle with the left arm and put the red cube in it with the right arm",
       TaskKind::pick_place, "cube", false, 360, 2},
  };
  return tasks;
}

result<TaskSpec> find_task(std::string_view id) {
  for (const auto& t : builtin_tasks())
    if (t.id == id) return t;
  std::string known;
  for (const auto& t : builtin_tasks()) known += (known.empty() ? "" : ", ") + t.id;
  return fail(errc::invalid_input, fmt::format("unknown task \"{}\" (known: {})", id, known));
}

namespace {

// Hand body origins at zero joint offsets [m]: one arm; or the left arm by the drawer and the right one.
constexpr double hand_home[3] = {0.5, 0.0, 0.25};
constexpr double bimanual_home[2][3] = {{0.55, 0.22, 0.25}, {0.5, -0.15, 0.25}};
constexpr double finger_drop_m = 0.045;    // the end-effector point lies this far below the hand origin
constexpr double finger_travel_m = 0.035;  // fully closed: the inner faces touch
constexpr double finger_gap_m = 0.035;     // inner face to the centre line when open [m]
constexpr int substeps = 25;               // 2 ms physics steps per 50 ms control step
constexpr double drawer_travel_m = 0.2;
constexpr double plate_radius_m = 0.07;
constexpr double drawer_spring_n_per_m = 12;  // bimanual: the drawer closes by itself (to ~2.5 cm) unless held
constexpr int joints_per_arm = 6;             // x, y, z, yaw, left finger, right finger (and as many actuators)

// An arm's joint, body or geom name: arm 0's as they always were, another arm's with its number appended.
std::string arm_name(const char* base, int arm) { return arm == 0 ? base : fmt::format("{}{}", base, arm); }

// OSMesa (llvmpipe) crashes when two threads create, bind or free contexts at once: all GL work is serialised
// (physics is not).
std::mutex& gl_lock() {
  static std::mutex lock;
  return lock;
}

// A small object that is not part of the task: a colour near one the instruction names (so colour perception can
// confuse it), a flat mat or a low block, placed clear of the task's objects.
struct Distractor {
  Eigen::Vector3d position;
  Eigen::Vector3d half_size;
  std::array<double, 3> rgb;
};

struct Layout {
  Eigen::Vector3d lime, cube, can, plate;
  double drawer_open = 0;
  std::array<double, 3> table_rgb{0.62, 0.5, 0.38};
  double table_contrast = 0.9;  // the checker's second tone, relative to the first
  int table_repeat = 8;
  Eigen::Vector3d light_dir{0, 0, -1};
  double light_diffuse = 0.8, light_ambient = 0.2;
  std::vector<Distractor> distractors;
};

std::array<double, 3> rgb_from_hsv(double hue_deg, double s, double v) {
  const double h = std::fmod(std::fmod(hue_deg, 360.0) + 360.0, 360.0) / 60.0;
  const double c = v * s, x = c * (1 - std::abs(std::fmod(h, 2.0) - 1)), m = v - c;
  const int sector = static_cast<int>(h) % 6;
  const std::array<std::array<double, 3>, 6> rgb{{{c, x, 0}, {x, c, 0}, {0, c, x}, {0, x, c}, {x, 0, c}, {c, 0, x}}};
  const auto& p = rgb[static_cast<std::size_t>(sector)];
  return {p[0] + m, p[1] + m, p[2] + m};
}

// The hue of what the task is about (the object, or the drawer's handle) [deg], for distractors near it.
double task_hue_deg(const TaskSpec& task) {
  if (task.kind != TaskKind::pick_place) return 49;  // the handle's yellow
  return task.object == "lime" ? 103 : task.object == "cube" ? 1.5 : 228;
}

Layout make_layout(const TaskSpec& task, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0, 1);
  Layout l;
  l.plate = {0.45 + 0.13 * u(rng), 0.12 + 0.08 * u(rng), 0.0};
  const Eigen::Vector3d main_spot(0.42 + 0.14 * u(rng), -0.2 + 0.12 * u(rng), 0.0);
  // The two other objects go to spots away from the main one and the plate.
  std::vector<Eigen::Vector3d> spots = {Eigen::Vector3d(0.66, -0.06, 0), Eigen::Vector3d(0.36, 0.02, 0),
                                        Eigen::Vector3d(0.66, -0.22, 0)};
  std::shuffle(spots.begin(), spots.end(), rng);
  Eigen::Vector3d* objects[3] = {&l.lime, &l.cube, &l.can};
  const char* names[3] = {"lime", "cube", "can"};
  int next_spot = 0;
  for (int i = 0; i < 3; ++i) {
    if (task.kind == TaskKind::pick_place && task.object == names[i])
      *objects[i] = main_spot;
    else
      *objects[i] = spots[static_cast<std::size_t>(next_spot++)] + Eigen::Vector3d(0.02 * u(rng), 0.02 * u(rng), 0);
  }
  if (task.kind != TaskKind::pick_place) l.lime = main_spot;
  l.drawer_open = task.kind == TaskKind::close_drawer ? 0.13 + 0.05 * u(rng) : 0.0;
  // Appearance, drawn from a second stream so that the layout above stays what it was for a seed.
  std::mt19937_64 look(seed ^ 0x5eed'a11e'0f'7ab1eULL);
  l.table_rgb = rgb_from_hsv(20 + 20 * u(look), 0.25 + 0.2 * u(look), 0.5 + 0.2 * u(look));
  l.table_contrast = 0.82 + 0.12 * u(look);
  l.table_repeat = 4 + static_cast<int>(8 * u(look));
  l.light_dir = Eigen::Vector3d(0.8 * (u(look) - 0.5), 0.8 * (u(look) - 0.5), -1).normalized();
  l.light_diffuse = 0.55 + 0.4 * u(look);
  l.light_ambient = 0.15 + 0.2 * u(look);
  const std::vector<Eigen::Vector3d> keep_clear = {l.lime, l.cube, l.can, l.plate};
  for (int d = 0; d < 2; ++d) {
    // In half the scenes one distractor near the task's hue (either side, 15-50 deg away); the others any hue.
    const bool near_hue = d == 0 && u(look) < 0.5;
    const double side = u(look) < 0.5 ? -1 : 1, offset = 15 + 35 * u(look), any = 360 * u(look);
    const double hue = near_hue ? task_hue_deg(task) + side * offset : any;
    Distractor x;
    x.rgb = rgb_from_hsv(hue, 0.5 + 0.4 * u(look), 0.6 + 0.35 * u(look));
    x.half_size = u(look) < 0.5 ? Eigen::Vector3d(0.02 + 0.015 * u(look), 0.02 + 0.015 * u(look), 0.003)
                                : Eigen::Vector3d::Constant(0.014 + 0.008 * u(look));
    for (int attempt = 0; attempt < 50; ++attempt) {
      const Eigen::Vector3d at(0.34 + 0.36 * u(look), -0.28 + 0.5 * u(look), 0);
      bool clear = !(at.x() > 0.6 && at.y() > 0.14);  // not in front of the drawer
      for (const auto& other : keep_clear) clear = clear && (at - other).head<2>().norm() > 0.11;
      for (const auto& other : l.distractors) clear = clear && (at - other.position).head<2>().norm() > 0.08;
      if (clear) {
        x.position = at;
        l.distractors.push_back(x);
        break;
      }
    }
  }
  return l;
}

std::string look_at_axes(const Eigen::Vector3d& eye, const Eigen::Vector3d& target) {
  const Eigen::Vector3d f = (target - eye).normalized();
  const Eigen::Vector3d x = f.cross(Eigen::Vector3d::UnitZ()).normalized();
  const Eigen::Vector3d y = x.cross(f);
  return fmt::format("{:.6f} {:.6f} {:.6f} {:.6f} {:.6f} {:.6f}", x.x(), x.y(), x.z(), y.x(), y.y(), y.z());
}

// One arm: a hand on x, y, z and yaw slides with two fingers and a wrist camera ("wrist", "wrist1").
std::string hand_xml(int arm, const double home[3]) {
  const std::string s = arm_name("", arm);
  return fmt::format(
      R"(<body name="hand{s}" pos="{hx} {hy} {hz}">
      <joint name="x{s}" type="slide" axis="1 0 0" damping="50" range="-0.35 0.45"/>
      <joint name="y{s}" type="slide" axis="0 1 0" damping="50" range="-0.45 0.5"/>
      <joint name="z{s}" type="slide" axis="0 0 1" damping="50" range="-0.25 0.3"/>
      <joint name="yaw{s}" type="hinge" axis="0 0 1" damping="5" range="-3 3"/>
      <geom name="palm{s}" type="box" size="0.015 0.05 0.01" mass="0.5" rgba="0.2 0.2 0.22 1"/>
      <body name="left_finger{s}" pos="0 0.04 -{drop}">
        <joint name="left{s}" type="slide" axis="0 -1 0" range="0 {travel}" damping="5"/>
        <geom name="left_finger{s}" type="box" size="0.012 0.005 0.03" mass="0.05" rgba="0.3 0.3 0.32 1" condim="6" friction="1.5 0.05 0.001"/>
      </body>
      <body name="right_finger{s}" pos="0 -0.04 -{drop}">
        <joint name="right{s}" type="slide" axis="0 1 0" range="0 {travel}" damping="5"/>
        <geom name="right_finger{s}" type="box" size="0.012 0.005 0.03" mass="0.05" rgba="0.3 0.3 0.32 1" condim="6" friction="1.5 0.05 0.001"/>
      </body>
      {camera}
    </body>
)",
      fmt::arg("s", s), fmt::arg("hx", home[0]), fmt::arg("hy", home[1]), fmt::arg("hz", home[2]),
      fmt::arg("drop", finger_drop_m), fmt::arg("travel", finger_travel_m),
      fmt::arg("camera",
               fmt::format(R"(<camera name="wrist{}" pos="0.03 0 -0.005" xyaxes="0 -1 0 1 0 0" fovy="75"/>)", s)));
}

std::string actuators_xml(int arm) {
  const std::string s = arm_name("", arm);
  return fmt::format(R"(
    <position name="ax{s}" joint="x{s}" kp="3000"/>
    <position name="ay{s}" joint="y{s}" kp="3000"/>
    <position name="az{s}" joint="z{s}" kp="3000"/>
    <position name="ayaw{s}" joint="yaw{s}" kp="40"/>
    <position name="grip_left{s}" joint="left{s}" kp="300" forcerange="-15 15" ctrlrange="0 {travel}"/>
    <position name="grip_right{s}" joint="right{s}" kp="300" forcerange="-15 15" ctrlrange="0 {travel}"/>)",
                     fmt::arg("s", s), fmt::arg("travel", finger_travel_m));
}

// The drawer: a solid box; on a bimanual task a tray (floor and four walls) on a spring, under a cabinet whose
// top is solid (nothing goes in unless the drawer is held open).
std::string drawer_xml(const TaskSpec& task) {
  const bool tray = task.arms == 2;
  const std::string box =
      tray ? R"(<geom type="box" pos="0.08 0 -0.03" size="0.08 0.1 0.005" rgba="0.7 0.6 0.45 1" mass="0.3"/>
        <geom type="box" pos="0.003 0 0" size="0.003 0.1 0.035" rgba="0.7 0.6 0.45 1" mass="0.1"/>
        <geom type="box" pos="0.157 0 0" size="0.003 0.1 0.035" rgba="0.7 0.6 0.45 1" mass="0.1"/>
        <geom type="box" pos="0.08 0.097 0" size="0.08 0.003 0.035" rgba="0.7 0.6 0.45 1" mass="0.05"/>
        <geom type="box" pos="0.08 -0.097 0" size="0.08 0.003 0.035" rgba="0.7 0.6 0.45 1" mass="0.05"/>)"
           : R"(<geom type="box" pos="0.08 0 0" size="0.08 0.1 0.035" rgba="0.7 0.6 0.45 1" mass="0.6"/>)";
  return fmt::format(
      R"(<body name="cabinet" pos="0.86 0.34 0">
      <geom type="box" pos="0 0 0.1" size="0.09 0.11 0.1" rgba="0.45 0.35 0.3 1" contype="0" conaffinity="0"/>
      {top}
      <body name="drawer" pos="-0.09 0 0.06">
        <joint name="drawer" type="slide" axis="-1 0 0" range="0 {dt}" {resistance}/>
        {box}
        <!-- the bar's supports: thinner than the bar, so the fingers close on the bar, not on them -->
        <geom type="box" pos="-0.012 0 0.022" size="0.012 0.003 0.005" rgba="0.2 0.2 0.2 1"/>
        <geom type="box" pos="-0.012 0 -0.022" size="0.012 0.003 0.005" rgba="0.2 0.2 0.2 1"/>
        <geom name="handle" type="capsule" pos="-0.03 0 0" size="0.007 0.025" rgba="0.9 0.75 0.1 1" mass="0.05"/>
      </body>
    </body>)",
      fmt::arg("top", tray ? R"(<geom type="box" pos="0 0 0.15" size="0.09 0.11 0.05" rgba="0.45 0.35 0.3 1"/>)" : ""),
      fmt::arg("dt", drawer_travel_m),
      // The spring drawer runs lighter, so that the fingers' friction (about 6 N on the bar) holds it open.
      fmt::arg("resistance", tray ? fmt::format(R"(damping="4" frictionloss="0.3" stiffness="{}" springref="0")",
                                                drawer_spring_n_per_m)
                                  : R"(damping="8" frictionloss="1")"),
      fmt::arg("box", box));
}

std::string scene_xml(const TaskSpec& task, const Layout& l, int image_px) {
  const double bowl_floor = task.from_bowl ? 0.006 : 0.0;
  auto obj_z = [&](const char* name, double half_height) {
    const bool in_bowl = task.from_bowl && task.object == name;
    return (in_bowl ? bowl_floor : 0.0) + half_height + 0.001;
  };
  std::string bowl;
  if (task.from_bowl) {
    const Eigen::Vector3d& b = task.object == "lime" ? l.lime : task.object == "cube" ? l.cube : l.can;
    bowl = fmt::format(R"(
    <body name="bowl" pos="{0} {1} 0">
      <geom type="box" pos="0 0 0.003" size="0.06 0.06 0.003" rgba="0.8 0.55 0.2 1"/>
      <geom type="box" pos="0.063 0 0.012" size="0.003 0.066 0.012" rgba="0.8 0.55 0.2 1"/>
      <geom type="box" pos="-0.063 0 0.012" size="0.003 0.066 0.012" rgba="0.8 0.55 0.2 1"/>
      <geom type="box" pos="0 0.063 0.012" size="0.066 0.003 0.012" rgba="0.8 0.55 0.2 1"/>
      <geom type="box" pos="0 -0.063 0.012" size="0.066 0.003 0.012" rgba="0.8 0.55 0.2 1"/>
    </body>)",
                       b.x(), b.y());
  }
  // Framed on the table area like robosuite's agentview cameras: the objects 15-25 px across in a 128 px image.
  const Eigen::Vector3d left_eye(0.3, -0.42, 0.56), left_target(0.58, 0.06, 0.0);
  const Eigen::Vector3d right_eye(0.3, 0.42, 0.56), right_target(0.56, -0.02, 0.0);
  std::string hands, actuators;
  for (int arm = 0; arm < task.arms; ++arm) {
    hands += hand_xml(arm, task.arms == 2 ? bimanual_home[arm] : hand_home);
    actuators += actuators_xml(arm);
  }
  std::string distractors;
  for (std::size_t i = 0; i < l.distractors.size(); ++i) {
    const Distractor& d = l.distractors[i];
    distractors += fmt::format(
        R"(<body name="distractor{0}" pos="{1} {2} {3}"><freejoint/><geom type="box" size="{4} {5} {6}" mass="0.05" )"
        R"(rgba="{7} {8} {9} 1"/></body>)",
        i, d.position.x(), d.position.y(), d.half_size.z() + 0.001, d.half_size.x(), d.half_size.y(), d.half_size.z(),
        d.rgb[0], d.rgb[1], d.rgb[2]);
  }
  return fmt::format(
      R"(<mujoco model="spotter-tabletop">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" cone="elliptic" impratio="10"/>
  <visual><global offwidth="{px}" offheight="{px}"/><quality shadowsize="1024" offsamples="0"/><map znear="0.01" zfar="5"/>
    <headlight ambient="{amb} {amb} {amb}" diffuse="0.15 0.15 0.15" specular="0 0 0"/></visual>
  <asset>
    <texture name="table" type="2d" builtin="checker" width="64" height="64" rgb1="{tr} {tg} {tb}" rgb2="{tr2} {tg2} {tb2}"/>
    <material name="table" texture="table" texrepeat="{rep} {rep}"/>
  </asset>
  <default><geom friction="1.2 0.02 0.001" solref="0.01 1" solimp="0.95 0.99 0.001"/></default>
  <worldbody>
    <light pos="0.5 0 2.0" dir="{ldx} {ldy} {ldz}" directional="true" diffuse="{ld} {ld} {ld}"/>
    <geom name="table" type="plane" size="1.2 1.2 0.05" material="table"/>
    {distractors}
    <geom name="plate" type="cylinder" pos="{plx} {ply} 0.004" size="{plr} 0.004" rgba="0.96 0.96 0.96 1"/>
    {bowl}
    <body name="lime" pos="{lx} {ly} {lz}"><freejoint/>
      <geom name="lime" type="sphere" size="0.025" mass="0.06" rgba="0.35 0.85 0.15 1" condim="6"/></body>
    <body name="cube" pos="{cx} {cy} {cz}"><freejoint/>
      <geom name="cube" type="box" size="0.02 0.02 0.02" mass="0.05" rgba="0.9 0.12 0.1 1" condim="6"/></body>
    <body name="can" pos="{nx} {ny} {nz}"><freejoint/>
      <geom name="can" type="cylinder" size="0.022 0.04" mass="0.07" rgba="0.15 0.3 0.9 1" condim="6"/></body>
    {drawer}
    {hands}
    <camera name="left" pos="{left_pos}" xyaxes="{left_axes}" fovy="54"/>
    <camera name="right" pos="{right_pos}" xyaxes="{right_axes}" fovy="50"/>
  </worldbody>
  <actuator>{actuators}
  </actuator>
</mujoco>
)",
      fmt::arg("px", image_px), fmt::arg("tr", l.table_rgb[0]), fmt::arg("tg", l.table_rgb[1]),
      fmt::arg("tb", l.table_rgb[2]), fmt::arg("tr2", l.table_contrast * l.table_rgb[0]),
      fmt::arg("tg2", l.table_contrast * l.table_rgb[1]), fmt::arg("tb2", l.table_contrast * l.table_rgb[2]),
      fmt::arg("rep", l.table_repeat), fmt::arg("amb", l.light_ambient), fmt::arg("ld", l.light_diffuse),
      fmt::arg("ldx", l.light_dir.x()), fmt::arg("ldy", l.light_dir.y()), fmt::arg("ldz", l.light_dir.z()),
      fmt::arg("distractors", distractors), fmt::arg("plx", l.plate.x()), fmt::arg("ply", l.plate.y()),
      fmt::arg("plr", plate_radius_m), fmt::arg("bowl", bowl), fmt::arg("lx", l.lime.x()), fmt::arg("ly", l.lime.y()),
      fmt::arg("lz", obj_z("lime", 0.025)), fmt::arg("cx", l.cube.x()), fmt::arg("cy", l.cube.y()),
      fmt::arg("cz", obj_z("cube", 0.02)), fmt::arg("nx", l.can.x()), fmt::arg("ny", l.can.y()),
      fmt::arg("nz", obj_z("can", 0.04)), fmt::arg("drawer", drawer_xml(task)), fmt::arg("hands", hands),
      fmt::arg("actuators", actuators),
      fmt::arg("left_pos", fmt::format("{} {} {}", left_eye.x(), left_eye.y(), left_eye.z())),
      fmt::arg("right_pos", fmt::format("{} {} {}", right_eye.x(), right_eye.y(), right_eye.z())),
      fmt::arg("left_axes", look_at_axes(left_eye, left_target)),
      fmt::arg("right_axes", look_at_axes(right_eye, right_target)));
}

}  // namespace

struct TabletopWorld::Impl {
  TaskSpec task;
  WorldOptions options;
  mjModel* model = nullptr;
  mjData* data = nullptr;
  std::int64_t steps = 0;
  std::function<void()> after_step;
  int arms = 1;
  std::array<std::array<double, 4>, 2> target{};  // per arm: x, y, z offsets [m] and yaw [rad] the actuators hold
  std::array<double, 2> gripper{-1.0, -1.0};      // per arm: the latched command
  // Rendering, created on first use.
  OSMesaContext gl = nullptr;
  std::vector<unsigned char> gl_buffer;
  bool render_ready = false;
  mjvScene scene{};
  mjrContext context{};
  mjvOption visual{};

  int joint(const std::string& name) const { return model->jnt_qposadr[mj_name2id(model, mjOBJ_JOINT, name.c_str())]; }
  int body(std::string_view name) const { return mj_name2id(model, mjOBJ_BODY, std::string(name).c_str()); }
  int geom(const std::string& name) const { return mj_name2id(model, mjOBJ_GEOM, name.c_str()); }

  ~Impl() {
    if (gl != nullptr) {
      std::lock_guard lock(gl_lock());
      // The GL objects are freed with the context current on this thread, whichever thread rendered.
      if (render_ready && OSMesaMakeCurrent(gl, gl_buffer.data(), GL_UNSIGNED_BYTE, options.image_px, options.image_px))
        mjr_freeContext(&context);
      OSMesaMakeCurrent(nullptr, nullptr, 0, 0, 0);
      OSMesaDestroyContext(gl);
    }
    if (render_ready) mjv_freeScene(&scene);
    if (data != nullptr) mj_deleteData(data);
    if (model != nullptr) mj_deleteModel(model);
  }

  result<void> prepare_rendering() {
    const int px = options.image_px;
    if (gl == nullptr) {
      gl = OSMesaCreateContextExt(OSMESA_RGBA, 24, 8, 0, nullptr);
      if (gl == nullptr) return fail(errc::adapter_failure, "OSMesa could not create a GL context");
      gl_buffer.assign(static_cast<std::size_t>(px * px * 4), 0);
    }
    if (!OSMesaMakeCurrent(gl, gl_buffer.data(), GL_UNSIGNED_BYTE, px, px))
      return fail(errc::adapter_failure, "OSMesa could not make its context current");
    if (!render_ready) {
      mjv_defaultScene(&scene);
      mjv_makeScene(model, &scene, 2000);
      mjr_defaultContext(&context);
      mjr_makeContext(model, &context, mjFONTSCALE_100);
      mjr_setBuffer(mjFB_OFFSCREEN, &context);
      mjv_defaultOption(&visual);
      render_ready = true;
    }
    return ok();
  }
};

TabletopWorld::TabletopWorld(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
TabletopWorld::~TabletopWorld() = default;

result<std::unique_ptr<TabletopWorld>> TabletopWorld::create(const TaskSpec& task, std::uint64_t env_seed,
                                                             const WorldOptions& options) {
  if (options.image_px < 16 || options.image_px > 1024)
    return fail(errc::invalid_input, fmt::format("image_px must be in 16..1024 (got {})", options.image_px));
  if (task.arms < 1 || task.arms > 2)
    return fail(errc::invalid_input,
                fmt::format("task {} has {} arms (this world has one or two)", task.id, task.arms));
  auto impl = std::make_unique<Impl>();
  impl->task = task;
  impl->arms = task.arms;
  impl->options = options;
  const Layout layout = make_layout(task, env_seed);
  const std::string xml = scene_xml(task, layout, options.image_px);
  // MuJoCo 2.2 loads XML from a virtual file system.
  mjVFS vfs;
  mj_defaultVFS(&vfs);
  if (mj_makeEmptyFileVFS(&vfs, "scene.xml", static_cast<int>(xml.size())) != 0)
    return fail(errc::adapter_failure, "MuJoCo could not allocate the scene file");
  std::memcpy(vfs.filedata[vfs.nfile - 1], xml.data(), xml.size());
  char error[1000] = {0};
  {
    static std::mutex parser;  // MuJoCo 2.2's XML loader keeps global state
    std::lock_guard lock(parser);
    impl->model = mj_loadXML("scene.xml", &vfs, error, sizeof error);
  }
  mj_deleteVFS(&vfs);
  if (impl->model == nullptr) return fail(errc::adapter_failure, std::string("MuJoCo rejected the scene: ") + error);
  impl->data = mj_makeData(impl->model);
  impl->data->qpos[impl->joint("drawer")] = layout.drawer_open;
  mj_forward(impl->model, impl->data);
  auto world = std::unique_ptr<TabletopWorld>(new TabletopWorld(std::move(impl)));
  // Let the objects settle with the hand still.
  for (int i = 0; i < 10; ++i)
    world->step(Eigen::Matrix<double, 7, 1>::Zero() + Eigen::Matrix<double, 7, 1>::Unit(6) * -1.0);
  world->impl_->steps = 0;
  return world;
}

void TabletopWorld::step(const Eigen::Matrix<double, 7, 1>& action) { step_arms(action); }

void TabletopWorld::step_arms(const Eigen::VectorXd& raw) {
  Impl& w = *impl_;
  static constexpr double low[3] = {-0.35, -0.45, -0.245}, high[3] = {0.45, 0.5, 0.3};
  for (int arm = 0; arm < w.arms && raw.size() >= 7 * (arm + 1); ++arm) {
    Eigen::Matrix<double, 7, 1> a = raw.segment<7>(7 * arm).cwiseMax(-1.0).cwiseMin(1.0);
    if (!a.allFinite()) a.setZero();
    auto& target = w.target[static_cast<std::size_t>(arm)];
    for (int i = 0; i < 3; ++i) target[i] = std::clamp(target[i] + translation_scale_m * a[i], low[i], high[i]);
    target[3] = std::clamp(target[3] + rotation_scale_rad * a[5], -3.0, 3.0);
    w.gripper[static_cast<std::size_t>(arm)] = a[6] > 0 ? 1.0 : -1.0;
  }
  for (int k = 0; k < substeps; ++k) {
    for (int arm = 0; arm < w.arms; ++arm) {
      const auto a = static_cast<std::size_t>(arm);
      double* ctrl = w.data->ctrl + joints_per_arm * arm;
      // The commanded point moves smoothly within the control step, as a Cartesian controller would.
      for (int i = 0; i < 4; ++i)
        ctrl[i] += (w.target[a][static_cast<std::size_t>(i)] - ctrl[i]) / static_cast<double>(substeps - k);
      ctrl[4] = ctrl[5] = w.gripper[a] > 0 ? finger_travel_m : 0.0;
    }
    mj_step(w.model, w.data);
  }
  mj_forward(w.model, w.data);  // positions, cameras and contacts consistent with the state
  ++w.steps;
  if (w.after_step) w.after_step();
}

void TabletopWorld::on_step(std::function<void()> after_each_step) { impl_->after_step = std::move(after_each_step); }

std::int64_t TabletopWorld::steps() const noexcept { return impl_->steps; }
int TabletopWorld::arm_count() const noexcept { return impl_->arms; }
std::vector<std::string> TabletopWorld::camera_names() const {
  std::vector<std::string> names(std::begin(cameras), std::end(cameras));
  for (int arm = 1; arm < impl_->arms; ++arm) names.push_back(arm_name("wrist", arm));
  return names;
}
double TabletopWorld::gripper_command(int index) const noexcept {
  return impl_->gripper[static_cast<std::size_t>(std::clamp(index, 0, impl_->arms - 1))];
}
const TaskSpec& TabletopWorld::task() const noexcept { return impl_->task; }

ArmState TabletopWorld::arm(int index) const {
  const Impl& w = *impl_;
  const int a = std::clamp(index, 0, w.arms - 1);
  const int hand = w.body(arm_name("hand", a));
  ArmState s;
  Eigen::Matrix3d r;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) r(i, j) = w.data->xmat[9 * hand + 3 * i + j];
  s.ee_pose.linear() = r;
  s.ee_pose.translation() =
      Eigen::Vector3d(w.data->xpos[3 * hand], w.data->xpos[3 * hand + 1], w.data->xpos[3 * hand + 2]) -
      r * Eigen::Vector3d(0, 0, finger_drop_m);
  const double left = w.data->qpos[w.joint(arm_name("left", a))], right = w.data->qpos[w.joint(arm_name("right", a))];
  s.aperture_mm = std::max(0.0, 1000.0 * (2 * finger_gap_m - left - right));
  s.joints = Eigen::VectorXd(6);
  s.joints << w.data->qpos[w.joint(arm_name("x", a))], w.data->qpos[w.joint(arm_name("y", a))],
      w.data->qpos[w.joint(arm_name("z", a))], w.data->qpos[w.joint(arm_name("yaw", a))], left, right;
  const int fingers[2] = {w.geom(arm_name("left_finger", a)), w.geom(arm_name("right_finger", a))};
  for (int i = 0; i < w.data->ncon; ++i) {
    const mjContact& c = w.data->contact[i];
    if (c.geom1 != fingers[0] && c.geom1 != fingers[1] && c.geom2 != fingers[0] && c.geom2 != fingers[1]) continue;
    mjtNum force[6];
    mj_contactForce(w.model, w.data, i, force);
    s.contact_force_n = std::max(s.contact_force_n, std::abs(force[0]));
  }
  return s;
}

result<CameraModel> TabletopWorld::camera_model(std::string_view name) const {
  const Impl& w = *impl_;
  const int id = mj_name2id(w.model, mjOBJ_CAMERA, std::string(name).c_str());
  if (id < 0) return fail(errc::invalid_input, fmt::format("unknown camera \"{}\" (known: left, right, wrist)", name));
  CameraModel c;
  c.width = c.height = w.options.image_px;
  const double f = 0.5 * c.height / std::tan(w.model->cam_fovy[id] * M_PI / 360.0);
  c.intrinsics << f, 0, c.width / 2.0, 0, f, c.height / 2.0, 0, 0, 1;
  Eigen::Matrix3d r;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) r(i, j) = w.data->cam_xmat[9 * id + 3 * i + j];
  c.world_from_camera = Eigen::Isometry3d::Identity();
  c.world_from_camera.linear() = r * Eigen::Vector3d(1, -1, -1).asDiagonal();  // MuJoCo (OpenGL) -> OpenCV axes
  c.world_from_camera.translation() =
      Eigen::Vector3d(w.data->cam_xpos[3 * id], w.data->cam_xpos[3 * id + 1], w.data->cam_xpos[3 * id + 2]);
  c.far_m = 0.99 * w.model->vis.map.zfar * w.model->stat.extent;
  return c;
}

result<RenderedView> TabletopWorld::render(std::string_view name) {
  Impl& w = *impl_;
  if (!w.options.render) return fail(errc::invalid_input, "this world was created without rendering");
  const int id = mj_name2id(w.model, mjOBJ_CAMERA, std::string(name).c_str());
  if (id < 0) return fail(errc::invalid_input, fmt::format("unknown camera \"{}\" (known: left, right, wrist)", name));
  std::lock_guard lock(gl_lock());
  if (auto ok = w.prepare_rendering(); !ok) return unexpected{ok.error()};
  mjvCamera camera;
  mjv_defaultCamera(&camera);
  camera.type = mjCAMERA_FIXED;
  camera.fixedcamid = id;
  const int px = w.options.image_px;
  mjrRect viewport{0, 0, px, px};
  mjv_updateScene(w.model, w.data, &w.visual, nullptr, &camera, mjCAT_ALL, &w.scene);
  mjr_render(viewport, &w.scene, &w.context);
  std::vector<unsigned char> rgb(static_cast<std::size_t>(px * px * 3));
  std::vector<float> depth(static_cast<std::size_t>(px * px));
  mjr_readPixels(rgb.data(), depth.data(), viewport, &w.context);
  // Unbind, so that no thread keeps this context current after the world (or this thread) is gone.
  OSMesaMakeCurrent(nullptr, nullptr, 0, 0, 0);
  auto pixels = std::shared_ptr<std::uint8_t[]>(new std::uint8_t[rgb.size()]);
  auto metres = std::shared_ptr<float[]>(new float[depth.size()]);
  const double extent = w.model->stat.extent;
  const double near = w.model->vis.map.znear * extent, far = w.model->vis.map.zfar * extent;
  const auto row_bytes = static_cast<std::size_t>(px * 3);
  for (int r = 0; r < px; ++r) {  // OpenGL rows come bottom-up
    const auto from = static_cast<std::size_t>(px - 1 - r), to = static_cast<std::size_t>(r);
    std::memcpy(pixels.get() + to * row_bytes, rgb.data() + from * row_bytes, row_bytes);
    for (int c = 0; c < px; ++c) {
      const double d = depth[from * static_cast<std::size_t>(px) + static_cast<std::size_t>(c)];
      metres[to * static_cast<std::size_t>(px) + static_cast<std::size_t>(c)] =
          static_cast<float>(near / (1.0 - d * (1.0 - near / far)));
    }
  }
  return RenderedView{Image{px, px, pixels}, DepthImage{px, px, metres}};
}

Eigen::Vector3d TabletopWorld::object_position(std::string_view name) const {
  const int b = impl_->body(name);
  if (b < 0) return Eigen::Vector3d::Constant(std::nan(""));
  return {impl_->data->xpos[3 * b], impl_->data->xpos[3 * b + 1], impl_->data->xpos[3 * b + 2]};
}
Eigen::Vector3d TabletopWorld::plate_position() const {
  const int g = impl_->geom("plate");
  return {impl_->data->geom_xpos[3 * g], impl_->data->geom_xpos[3 * g + 1], 0.008};
}
Eigen::Vector3d TabletopWorld::handle_position() const {
  const int g = impl_->geom("handle");
  return {impl_->data->geom_xpos[3 * g], impl_->data->geom_xpos[3 * g + 1], impl_->data->geom_xpos[3 * g + 2]};
}
double TabletopWorld::drawer_opening_m() const { return impl_->data->qpos[impl_->joint("drawer")]; }

bool TabletopWorld::object_held(std::string_view name, int arm) const {
  const Impl& w = *impl_;
  if (arm < 0 || arm >= w.arms) return false;
  const int object = w.geom(std::string(name));
  const int left_finger = w.geom(arm_name("left_finger", arm)), right_finger = w.geom(arm_name("right_finger", arm));
  bool left = false, right = false;
  for (int i = 0; i < w.data->ncon; ++i) {
    const mjContact& c = w.data->contact[i];
    const int other = c.geom1 == object ? c.geom2 : c.geom2 == object ? c.geom1 : -1;
    left = left || other == left_finger;
    right = right || other == right_finger;
  }
  return left && right;
}

bool TabletopWorld::task_succeeded() const {
  const TaskSpec& t = impl_->task;
  if (t.kind == TaskKind::open_drawer) return drawer_opening_m() > 0.12;
  if (t.kind == TaskKind::close_drawer) return drawer_opening_m() < 0.02;
  const Eigen::Vector3d p = object_position(t.object);
  const int b = impl_->body(t.object);
  const Eigen::Vector3d v(impl_->data->cvel[6 * b + 3], impl_->data->cvel[6 * b + 4], impl_->data->cvel[6 * b + 5]);
  if (t.arms == 2) {  // resting inside the drawer's tray (in the drawer's frame), let go by the placing arm
    const int drawer = impl_->body("drawer");
    const Eigen::Vector3d in(p.x() - impl_->data->xpos[3 * drawer] - 0.08, p.y() - impl_->data->xpos[3 * drawer + 1],
                             p.z() - impl_->data->xpos[3 * drawer + 2]);
    return std::abs(in.x()) < 0.075 && std::abs(in.y()) < 0.095 && in.z() > -0.025 && in.z() < 0.035 &&
           !object_held(t.object, 1) && impl_->gripper[1] < 0 && v.norm() < 0.05;
  }
  const Eigen::Vector3d plate = plate_position();
  const double horizontal = (p.head<2>() - plate.head<2>()).norm();
  return horizontal < plate_radius_m && p.z() > plate.z() && p.z() < plate.z() + 0.05 && !object_held(t.object) &&
         impl_->gripper[0] < 0 && v.norm() < 0.05;
}

std::vector<double> TabletopWorld::snapshot() const {
  const Impl& w = *impl_;
  std::vector<double> s;
  s.insert(s.end(), w.data->qpos, w.data->qpos + w.model->nq);
  s.insert(s.end(), w.data->qvel, w.data->qvel + w.model->nv);
  s.insert(s.end(), w.data->ctrl, w.data->ctrl + w.model->nu);
  // The solver's warm start too: without it a restored world's contacts come out a rounding error apart, and the
  // episode is not the same one any more.
  s.insert(s.end(), w.data->qacc_warmstart, w.data->qacc_warmstart + w.model->nv);
  for (int a = 0; a < w.arms; ++a) {
    s.insert(s.end(), w.target[static_cast<std::size_t>(a)].begin(), w.target[static_cast<std::size_t>(a)].end());
    s.push_back(w.gripper[static_cast<std::size_t>(a)]);
  }
  s.push_back(static_cast<double>(w.steps));
  s.push_back(w.data->time);
  return s;
}

void TabletopWorld::restore(const std::vector<double>& s) {
  Impl& w = *impl_;
  const std::size_t nq = static_cast<std::size_t>(w.model->nq), nv = static_cast<std::size_t>(w.model->nv),
                    nu = static_cast<std::size_t>(w.model->nu);
  const auto arms = static_cast<std::size_t>(w.arms);
  if (s.size() != nq + 2 * nv + nu + 5 * arms + 2) return;
  std::copy_n(s.begin(), nq, w.data->qpos);
  std::copy_n(s.begin() + static_cast<std::ptrdiff_t>(nq), nv, w.data->qvel);
  std::copy_n(s.begin() + static_cast<std::ptrdiff_t>(nq + nv), nu, w.data->ctrl);
  std::copy_n(s.begin() + static_cast<std::ptrdiff_t>(nq + nv + nu), nv, w.data->qacc_warmstart);
  std::size_t at = nq + 2 * nv + nu;
  for (std::size_t a = 0; a < arms; ++a, at += 5) {
    std::copy_n(s.begin() + static_cast<std::ptrdiff_t>(at), 4, w.target[a].begin());
    w.gripper[a] = s[at + 4];
  }
  w.steps = static_cast<std::int64_t>(s[at]);
  w.data->time = s[at + 1];
  mj_forward(w.model, w.data);
}

}  // namespace spotter::sim
