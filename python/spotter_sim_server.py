#!/usr/bin/env python3
"""A simulator service for spotter: a robosuite / RoboCasa environment behind the simulator-service protocol,
version 1 (docs/simulator-protocol.md). Standard library and numpy only (robosuite itself when --env robosuite).

    python3 python/spotter_sim_server.py --env robosuite --robosuite-env PickPlaceCan --port 8100 --oracle-port 8101

then, in the evaluation config:

    [world]
    kind = "remote"
    url = "http://127.0.0.1:8100"
    oracle_url = "http://127.0.0.1:8101"

Bodies are NPZ archives (numpy's np.savez / np.load(allow_pickle=False)); "__metadata__" is a uint8 array of UTF-8
JSON with {"protocol": "spotter-sim", "version": 1}. Errors are JSON {"error": {"method", "code", "message"}}.
The success predicate is served on its own port (--oracle-port): only the evaluation harness is given that URL.

--env fake runs FakeEnv, a TEST DOUBLE (a point gripper in a box, synthetic images): it exists so that the protocol
layer is tested on machines without robosuite. It is not a simulator of anything.
"""
import argparse
import io
import json
import math
import os
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np

PROTOCOL = "spotter-sim"
VERSION = 1
NPZ_TYPE = "application/vnd.spotter.sim+npz"
MAX_BODY = 64 << 20


class Refusal(Exception):
    """A request the server refuses: HTTP status, error code, message."""

    def __init__(self, status, code, message):
        super().__init__(message)
        self.status, self.code, self.message = status, code, message


# ---- environments ---------------------------------------------------------------------------------------------

class SimEnv:
    """What the server needs of a simulator. Poses are 4x4 float64 in the world frame [m]; images uint8 [H, W, 3]
    with row 0 at the top; depth float32 [H, W] linear metres; camera extrinsics are the camera's pose in the world
    in OpenCV axes (x right, y down, z forward)."""

    cameras = []  # [(name, width, height)]
    arms = 1
    control_rate_hz = 20.0
    translation_scale_m = 0.05  # OSC_POSE: delta xyz x 0.05 m per unit action
    rotation_scale_rad = 0.5    # OSC_POSE: delta axis-angle x 0.5 rad per unit action
    gripper_settle_steps = 8
    workspace = [[-1.0, -1.0, 0.0], [1.0, 1.0, 1.0]]
    tasks = []  # [(id, instruction, official_steps, object)]: object, what the task grasps ("" for nothing)

    def reset(self, task, seed, episode): raise NotImplementedError
    def step(self, action): raise NotImplementedError  # one control step of a 7-D action per arm
    def steps(self): raise NotImplementedError
    def arm(self, i): raise NotImplementedError  # dict: ee_pose, aperture_mm, force_n, joints, gripper_command
    def render(self, camera): raise NotImplementedError  # (rgb, depth)
    def camera_model(self, camera): raise NotImplementedError  # (K 3x3, world_from_camera 4x4, far_m)
    def snapshot(self): raise NotImplementedError
    def restore(self, state): raise NotImplementedError
    def success(self): raise NotImplementedError
    # The task's object for the experiments' oracle: (name, position[3] in m, held by arm 0); a task without one
    # raises Refusal(409, "no_object", ...). An environment that does not override it serves no grasp.
    def grasp(self): raise NotImplementedError

    def serves_grasp(self):
        return type(self).grasp is not SimEnv.grasp

    def servo_action(self, commands):
        """One Cartesian control step per arm as the controller's action: {arm: (dpos[3], drot[3], gripper)}."""
        action = np.zeros(7 * self.arms)
        for i, (dpos, drot, gripper) in commands.items():
            action[7 * i:7 * i + 3] = np.asarray(dpos) / self.translation_scale_m
            action[7 * i + 3:7 * i + 6] = np.asarray(drot) / self.rotation_scale_rad
            action[7 * i + 6] = gripper
        return action


class FakeEnv(SimEnv):
    """TEST DOUBLE: a point gripper moving in a box with a first-order gripper, and a 'cube' it holds when it
    closes within 2 cm of it. Images are synthetic (a gradient, the gripper a white square). Options for tests:
    fail_after (a step raises after so many steps: HTTP 500) and exit_after (the process exits mid-step)."""

    cameras = [("front", 64, 48), ("wrist", 32, 32)]
    tasks = [("FakeLift", "lift the cube", 120, "cube"), ("FakeReach", "reach the corner", 80, "")]
    workspace = [[-0.5, -0.5, 0.0], [0.5, 0.5, 0.6]]

    def __init__(self, fail_after=None, exit_after=None):
        self.fail_after, self.exit_after = fail_after, exit_after
        self.reset("FakeLift", 0, 0)

    def reset(self, task, seed, episode):
        if task not in [t[0] for t in self.tasks]:
            raise Refusal(400, "unknown_task", f"no task '{task}' (known: FakeLift, FakeReach)")
        rng = np.random.default_rng(256 * (seed + episode))
        self.task = task
        self.ee = np.array([0.0, 0.0, 0.3])
        self.cube = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), 0.02])
        self.aperture = 80.0
        self.command = -1.0
        self.count = 0

    def step(self, action):
        if self.exit_after is not None and self.count >= self.exit_after:
            os._exit(3)  # the service dies mid-episode (tests)
        if self.fail_after is not None and self.count >= self.fail_after:
            raise RuntimeError(f"the fake simulator fails after {self.fail_after} steps (test)")
        a = np.clip(np.asarray(action, dtype=float), -1, 1)
        self.ee = np.clip(self.ee + a[:3] * self.translation_scale_m, self.workspace[0], self.workspace[1])
        self.command = 1.0 if a[6] > 0 else -1.0
        target = (0.0 if not self.held_near() else 50.0) if self.command > 0 else 80.0
        self.aperture += (target - self.aperture) * 0.5
        if self.command > 0 and np.linalg.norm(self.ee - self.cube) < 0.02:
            self.cube = self.ee.copy()
        self.count += 1

    def held_near(self):
        return np.linalg.norm(self.ee - self.cube) < 0.02

    def steps(self):
        return self.count

    def arm(self, i):
        pose = np.eye(4)
        pose[:3, 3] = self.ee
        return {"ee_pose": pose, "aperture_mm": self.aperture, "force_n": 5.0 if self.command > 0 else 0.0,
                "joints": self.ee.copy(), "gripper_command": self.command}

    def render(self, camera):
        w, h = {name: (cw, ch) for name, cw, ch in self.cameras}[camera]
        rgb = np.zeros((h, w, 3), np.uint8)
        rgb[:, :, 0] = np.arange(h, dtype=np.uint8)[:, None]  # row index: shows the image is not flipped
        rgb[:, :, 1] = np.arange(w, dtype=np.uint8)[None, :]
        col = int((self.ee[0] + 0.5) * (w - 1))
        row = int((0.5 - self.ee[1]) * (h - 1))
        rgb[max(row - 1, 0):row + 2, max(col - 1, 0):col + 2] = 255
        depth = np.full((h, w), 1.0 + self.ee[2], np.float32)
        return rgb, depth

    def camera_model(self, camera):
        w, h = {name: (cw, ch) for name, cw, ch in self.cameras}[camera]
        f = 0.5 * h / math.tan(45 * math.pi / 360)
        k = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]])
        pose = np.diag([1.0, -1.0, -1.0, 1.0])  # looking straight down from 1 m
        pose[2, 3] = 1.0
        if camera == "wrist":
            pose[:3, 3] = self.ee + np.array([0, 0, 0.1])
        return k, pose, 10.0

    def snapshot(self):
        return (self.ee.copy(), self.cube.copy(), self.aperture, self.command, self.count)

    def restore(self, state):
        self.ee, self.cube, self.aperture, self.command, self.count = (
            state[0].copy(), state[1].copy(), state[2], state[3], state[4])

    def success(self):
        return bool(self.cube[2] > 0.1) if self.task == "FakeLift" else bool(self.ee[0] > 0.4 and self.ee[1] > 0.4)

    def grasp(self):
        if self.task != "FakeLift":
            raise Refusal(409, "no_object", f"task {self.task} has no object to grasp")
        return "cube", self.cube.copy(), bool(self.command > 0 and self.held_near())


class RobosuiteEnv(SimEnv):
    """A robosuite (or RoboCasa) environment with a Panda and the OSC_POSE controller, per robosuite's conventions:
    images rendered offscreen and flipped (OpenGL puts row 0 at the bottom), depth made linear with
    camera_utils.get_real_depth_map, intrinsics and the camera pose (OpenCV axes) from camera_utils, the Panda's
    aperture 1000 * (q0 - q1) mm. Not run on spotter's CI (no robosuite there)."""

    def __init__(self, env_name, cameras, image_px, steps, robots="Panda"):
        import robosuite  # noqa: imported here so that --env fake needs no robosuite
        from robosuite.utils import camera_utils
        self.suite, self.camera_utils = robosuite, camera_utils
        try:
            from robosuite.controllers import load_controller_config
            controller = load_controller_config(default_controller="OSC_POSE")
        except ImportError:  # robosuite >= 1.5
            from robosuite.controllers import load_composite_controller_config
            controller = load_composite_controller_config(controller="BASIC")
        self.env_name, self.robots, self.controller = env_name, robots, controller
        self.cameras = [(c, image_px, image_px) for c in cameras]
        self.tasks = [(env_name, env_name, steps, "")]  # the object is named once a scene exists (see info())
        self.env = None
        self.count = 0
        self.command = -1.0

    def reset(self, task, seed, episode):
        if task != self.env_name:
            raise Refusal(400, "unknown_task", f"this server runs {self.env_name}, not {task}")
        if self.env is not None:
            self.env.close()
        env_seed = 256 * (seed + episode)
        np.random.seed(env_seed % (2 ** 32))  # robosuite's placement samplers draw from numpy's global generator
        kwargs = dict(robots=self.robots, controller_configs=self.controller, has_renderer=False,
                      has_offscreen_renderer=True, use_camera_obs=False, control_freq=int(self.control_rate_hz),
                      ignore_done=True)
        try:
            self.env = self.suite.make(self.env_name, seed=env_seed, **kwargs)  # RoboCasa and robosuite >= 1.5
        except TypeError:
            self.env = self.suite.make(self.env_name, **kwargs)
        self.obs = self.env.reset()
        self.count, self.command = 0, -1.0

    def step(self, action):
        self.obs, _, _, _ = self.env.step(np.asarray(action, dtype=float))
        self.command = 1.0 if action[6] > 0 else -1.0
        self.count += 1

    def steps(self):
        return self.count

    def arm(self, i):
        p = f"robot{i}_"
        pos, quat = self.obs[p + "eef_pos"], self.obs[p + "eef_quat"]  # quaternion x, y, z, w
        x, y, z, w = quat
        rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = rot, pos
        q = self.obs[p + "gripper_qpos"]
        robot = self.env.robots[i]
        force = float(np.linalg.norm(robot.ee_force)) if hasattr(robot, "ee_force") else 0.0
        return {"ee_pose": pose, "aperture_mm": 1000.0 * float(q[0] - q[1]), "force_n": force,
                "joints": np.asarray(self.obs[p + "joint_pos"], float), "gripper_command": self.command}

    def render(self, camera):
        _, w, h = next(c for c in self.cameras if c[0] == camera)
        rgb, depth = self.env.sim.render(camera_name=camera, width=w, height=h, depth=True)
        depth = self.camera_utils.get_real_depth_map(self.env.sim, depth)
        return np.ascontiguousarray(rgb[::-1]), np.ascontiguousarray(depth[::-1].astype(np.float32))

    def camera_model(self, camera):
        _, w, h = next(c for c in self.cameras if c[0] == camera)
        k = self.camera_utils.get_camera_intrinsic_matrix(self.env.sim, camera, h, w)
        pose = self.camera_utils.get_camera_extrinsic_matrix(self.env.sim, camera)  # OpenCV axes already
        far = float(self.env.sim.model.vis.map.zfar * self.env.sim.model.stat.extent)
        return k, pose, far

    def snapshot(self):
        return (np.array(self.env.sim.get_state().flatten()), self.count, self.command)

    def restore(self, state):
        self.env.sim.set_state_from_flattened(state[0])
        self.env.sim.forward()
        self.obs = self.env._get_observations(force_update=True)
        self.count, self.command = state[1], state[2]

    def success(self):
        return bool(self.env._check_success())

    def grasp_target(self):
        """The object the task grasps: robosuite's Lift (cube) and single-object PickPlace, RoboCasa's "obj"."""
        e = self.env
        if hasattr(e, "cube"):
            return e.cube
        objects = getattr(e, "objects", None)
        if isinstance(objects, dict) and "obj" in objects:
            return objects["obj"]
        if isinstance(objects, list) and getattr(e, "single_object_mode", 0) == 2:
            return objects[e.object_id]
        return None

    def grasp(self):
        target = self.grasp_target()
        if target is None:
            raise Refusal(409, "no_object", f"{self.env_name}: no single object to grasp is known for this task")
        position = self.env.sim.data.body_xpos[self.env.sim.model.body_name2id(target.root_body)]
        gripper = self.env.robots[0].gripper
        if isinstance(gripper, dict):  # robosuite >= 1.5: one gripper per arm
            gripper = next(iter(gripper.values()))
        held = bool(self.env._check_grasp(gripper=gripper, object_geoms=target))
        return target.name, np.array(position, float), held

    def task_object(self):
        if self.env is None:
            self.reset(self.env_name, 0, 0)
        target = self.grasp_target()
        return "" if target is None else target.name


# ---- messages -------------------------------------------------------------------------------------------------

def decode(method, body):
    try:
        with np.load(io.BytesIO(body), allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files}
    except Exception as e:  # not a zip, a pickled object array, a truncated entry
        raise Refusal(400, "invalid_input", f"{method}: the body is not a valid NPZ archive ({e})")
    if "__metadata__" not in arrays:
        raise Refusal(400, "invalid_input", f"{method}: the body has no __metadata__")
    try:
        meta = json.loads(arrays.pop("__metadata__").tobytes().decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as e:
        raise Refusal(400, "invalid_input", f"{method}: __metadata__ is not JSON ({e})")
    if not isinstance(meta, dict) or meta.get("protocol") != PROTOCOL:
        raise Refusal(400, "invalid_input", f"{method}: __metadata__ does not name the protocol {PROTOCOL}")
    if meta.get("version") != VERSION:
        raise Refusal(409, "version_mismatch",
                      f"{method}: the message speaks version {meta.get('version')}, this server speaks {VERSION}")
    return meta, arrays


def encode(meta, arrays):
    meta = dict(meta, protocol=PROTOCOL, version=VERSION)
    out = io.BytesIO()
    entries = {"__metadata__": np.frombuffer(json.dumps(meta).encode("utf-8"), np.uint8)}
    entries.update(arrays)
    np.savez(out, **entries)  # stored, not deflated: loopback bytes are cheap
    return out.getvalue()


def put_state(env, out):
    for i in range(env.arms):
        a = env.arm(i)
        out[f"arm/{i}/ee_pose"] = np.asarray(a["ee_pose"], np.float64)
        out[f"arm/{i}/aperture_mm"] = np.float64(a["aperture_mm"])
        out[f"arm/{i}/force_n"] = np.float64(a["force_n"])
        out[f"arm/{i}/gripper_command"] = np.float64(a["gripper_command"])
        out[f"arm/{i}/joints"] = np.asarray(a["joints"], np.float64)
    for name, w, h in env.cameras:
        k, pose, far = env.camera_model(name)
        out[f"camera/{name}/intrinsics"] = np.asarray(k, np.float64)
        out[f"camera/{name}/extrinsics"] = np.asarray(pose, np.float64)
        out[f"camera/{name}/far_m"] = np.float64(far)
        out[f"camera/{name}/size"] = np.array([h, w], np.int64)


def floats(arrays, name, shape):
    a = arrays.get(name)
    if a is None or a.dtype != np.float64 or a.shape != shape or not np.all(np.isfinite(a)):
        raise Refusal(400, "invalid_input", f"'{name}' is not a finite float64 array of shape {list(shape)}")
    return a


class Session:
    def __init__(self, env, render):
        self.env, self.render, self.lock = env, render, threading.Lock()
        self.last_used, self.snapshots = time.monotonic(), {}


class Service:
    """The protocol over one environment factory; sessions up to max_sessions."""

    def __init__(self, make_env, max_sessions, idle_timeout_s=600.0):
        self.make_env, self.max_sessions, self.idle_timeout_s = make_env, max_sessions, idle_timeout_s
        self.sessions, self.lock, self.next_id = {}, threading.Lock(), 1
        self.info_env = make_env()
        self.task_object, self.info_lock = None, threading.Lock()

    def info(self):
        e = self.info_env
        return {"protocol": PROTOCOL, "version": VERSION, "simulator": type(e).__name__,
                "cameras": [{"name": n, "width": w, "height": h} for n, w, h in e.cameras], "arms": e.arms,
                "action_dims": 7 * e.arms, "control_rate_hz": e.control_rate_hz,
                "translation_scale_m": e.translation_scale_m, "rotation_scale_rad": e.rotation_scale_rad,
                "gripper_settle_steps": e.gripper_settle_steps, "workspace": e.workspace,
                "max_sessions": self.max_sessions, "truth": False, "grasp": e.serves_grasp(),
                "tasks": [{"id": t, "instruction": i, "official_steps": s, "object": self.object_of(e, o)}
                          for t, i, s, o in e.tasks]}

    def object_of(self, env, declared):
        if declared or not env.serves_grasp() or not hasattr(env, "task_object"):
            return declared
        with self.info_lock:  # a robosuite scene names its object once it exists: asked once
            if self.task_object is None:
                self.task_object = env.task_object()
            return self.task_object

    def observation(self, s, meta):
        out = {}
        put_state(s.env, out)
        depth = meta.get("depth", [])
        if s.render:
            for name, _, _ in s.env.cameras:
                if meta.get("images", True) or name in depth:
                    rgb, d = s.env.render(name)
                    if meta.get("images", True):
                        out[f"image/{name}"] = rgb
                    if name in depth:
                        out[f"depth/{name}"] = d
        return out

    def open(self, meta):
        task, seed, episode = meta.get("task"), meta.get("seed"), meta.get("episode")
        if not isinstance(task, str) or not isinstance(seed, int) or not isinstance(episode, int) or seed < 0 \
                or episode < 0:
            raise Refusal(400, "invalid_input", "reset needs a string 'task' and integers 'seed', 'episode' >= 0")
        with self.lock:
            now = time.monotonic()
            for sid in [k for k, v in self.sessions.items() if now - v.last_used > self.idle_timeout_s]:
                del self.sessions[sid]
            if len(self.sessions) >= self.max_sessions:
                raise Refusal(503, "too_many_sessions", f"{len(self.sessions)} sessions are open (--max-sessions)")
            sid = f"s{self.next_id}"
            self.next_id += 1
        env = self.info_env if self.max_sessions == 1 else self.make_env()
        env.reset(task, seed, episode)
        s = Session(env, bool(meta.get("render", True)))
        with self.lock:
            self.sessions[sid] = s
        return {"session": sid, "step": env.steps()}, self.observation(s, meta)

    def session(self, sid):
        with self.lock:
            s = self.sessions.get(sid)
        if s is None:
            raise Refusal(404, "unknown_session", f"no session '{sid}' (closed, idle too long, or the server restarted)")
        s.last_used = time.monotonic()
        return s

    def close(self, sid):
        with self.lock:
            if self.sessions.pop(sid, None) is None:
                raise Refusal(404, "unknown_session", f"no session '{sid}'")

    def call(self, s, method, meta, arrays):
        env = s.env
        if method == "observe":
            return {"step": env.steps()}, self.observation(s, meta)
        if method == "step":
            actions = arrays.get("actions")
            if actions is None or actions.dtype != np.float64 or actions.ndim != 2 or actions.shape[1] != 7 * env.arms \
                    or actions.shape[0] > 4096:
                raise Refusal(400, "invalid_input", f"'actions' is not float64 [n <= 4096, {7 * env.arms}]")
            if not np.all(np.isfinite(actions)):
                raise Refusal(400, "invalid_input", "'actions' holds NaN or inf")
            n = actions.shape[0]
            frames_after = meta.get("frames_after", [])
            if not isinstance(frames_after, list) or len(frames_after) > 16 or \
                    any(not isinstance(k, int) or k < 0 or k > n for k in frames_after):
                raise Refusal(400, "invalid_input", f"'frames_after' is not a list of <= 16 steps in 0..{n}")
            rows = {"ee_pose": [], "aperture_mm": [], "force_n": [], "gripper_command": [], "step": []}
            out, frames = {}, []

            def record(after):
                a = env.arm(0)
                for key in ("ee_pose", "aperture_mm", "force_n", "gripper_command"):
                    rows[key].append(a[key])
                rows["step"].append(env.steps())
                if after in frames_after and s.render:
                    k = len(frames)
                    frames.append({"after": after, "step": env.steps()})
                    for name, _, _ in env.cameras:
                        out[f"frame/{k}/image/{name}"] = env.render(name)[0]

            record(0)
            for i in range(n):
                env.step(actions[i])
                record(i + 1)
            out["ee_pose"] = np.asarray(rows["ee_pose"], np.float64).reshape(n + 1, 4, 4)
            for key in ("aperture_mm", "force_n", "gripper_command"):
                out[key] = np.asarray(rows[key], np.float64)
            out["step"] = np.asarray(rows["step"], np.int64)
            put_state(env, out)
            return {"step": env.steps(), "frames": frames}, out
        if method == "servo":
            commands = {}
            for name in arrays:
                parts = name.split("/")
                if len(parts) != 3 or parts[0] != "arm" or not parts[1].isdigit() or int(parts[1]) >= env.arms:
                    raise Refusal(400, "invalid_input", f"'{name}': this robot has arms 0..{env.arms - 1}")
                i = int(parts[1])
                commands.setdefault(i, (floats(arrays, f"arm/{i}/delta_position_m", (3,)),
                                        floats(arrays, f"arm/{i}/delta_rotation_rad", (3,)),
                                        float(floats(arrays, f"arm/{i}/gripper", ()))))
            if not commands:
                raise Refusal(400, "invalid_input", "servo needs arm/<i>/delta_position_m, delta_rotation_rad, gripper")
            env.step(env.servo_action(commands))
            out = {}
            put_state(env, out)
            return {"step": env.steps()}, out
        if method == "depth":
            camera = meta.get("camera")
            if camera not in [c[0] for c in env.cameras]:
                raise Refusal(400, "unknown_camera", f"no camera {camera!r}")
            if not s.render:
                raise Refusal(409, "not_rendering", "the session was opened with render = false")
            out = {f"depth/{camera}": env.render(camera)[1]}
            put_state(env, out)
            return {"step": env.steps()}, out
        if method == "snapshot":
            if len(s.snapshots) >= 64:
                raise Refusal(409, "too_many_snapshots", "a session keeps at most 64 snapshots")
            sid = f"snap{len(s.snapshots)}"
            s.snapshots[sid] = env.snapshot()
            return {"snapshot": sid}, {}
        if method == "restore":
            state = s.snapshots.get(meta.get("snapshot"))
            if state is None:
                raise Refusal(404, "unknown_snapshot", f"no snapshot {meta.get('snapshot')!r} in this session")
            env.restore(state)
            out = {}
            put_state(env, out)
            return {"step": env.steps()}, out
        raise Refusal(404, "unknown_method", f"no method '{method}'")


def handler(service, oracle):
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"  # keep-alive: one connection per client session
        disable_nagle_algorithm = True  # headers and body are two writes: Nagle would hold the body ~40 ms

        def log_message(self, *args):
            pass

        def reply(self, status, body, content_type):
            self.send_response(status)
            self.send_header("Content-Type", content_type)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def refuse(self, method, r):
            self.reply(r.status, json.dumps({"error": {"method": method, "code": r.code, "message": r.message}})
                       .encode(), "application/json")

        def body(self):
            length = int(self.headers.get("Content-Length") or 0)
            if length > MAX_BODY:
                self.close_connection = True
                raise Refusal(413, "too_large", f"the body is {length} bytes; the limit is {MAX_BODY}")
            return self.rfile.read(length)

        def route(self, verb):
            parts = self.path.strip("/").split("/")
            method = parts[-1] if parts else ""
            try:
                if oracle:
                    if verb == "GET" and len(parts) == 4 and parts[:2] == ["v1", "sessions"] and parts[3] == "success":
                        s = service.session(parts[2])
                        with s.lock:
                            ok = s.env.success()
                        return self.reply(200, json.dumps({"protocol": PROTOCOL, "version": VERSION,
                                                           "success": ok}).encode(), "application/json")
                    if (verb == "GET" and len(parts) == 4 and parts[:2] == ["v1", "sessions"] and parts[3] == "grasp"
                            and service.info_env.serves_grasp()):
                        s = service.session(parts[2])
                        with s.lock:
                            name, position, held = s.env.grasp()
                            out = {}
                            put_state(s.env, out)
                            step = s.env.steps()
                        out["grasp/position"] = np.asarray(position, np.float64).reshape(3)
                        out["grasp/held"] = np.float64(1.0 if held else 0.0)
                        return self.reply(200, encode({"step": step, "object": name}, out), NPZ_TYPE)
                    raise Refusal(404, "unknown_method",
                                  f"{verb} {self.path}: the oracle port serves success and, where declared, grasp")
                if verb == "GET" and parts == ["v1", "info"]:
                    return self.reply(200, json.dumps(service.info()).encode(), "application/json")
                if verb == "POST" and parts == ["v1", "sessions"]:
                    meta, _ = decode("reset", self.body())
                    meta, arrays = service.open(meta)
                    return self.reply(200, encode(meta, arrays), NPZ_TYPE)
                if verb == "DELETE" and len(parts) == 3 and parts[:2] == ["v1", "sessions"]:
                    service.close(parts[2])
                    return self.reply(200, b'{"closed":true}', "application/json")
                if verb == "POST" and len(parts) == 4 and parts[:2] == ["v1", "sessions"]:
                    meta, arrays = decode(method, self.body())
                    s = service.session(parts[2])
                    with s.lock:
                        meta, arrays = service.call(s, method, meta, arrays)
                    return self.reply(200, encode(meta, arrays), NPZ_TYPE)
                raise Refusal(404, "unknown_method", f"{verb} {self.path}")
            except Refusal as r:
                self.refuse(method, r)
            except Exception as e:  # the simulator failed: a structured 500, the server goes on
                self.refuse(method, Refusal(500, "simulator_error", f"{type(e).__name__}: {e}"))

        def do_GET(self):
            self.route("GET")

        def do_POST(self):
            self.route("POST")

        def do_DELETE(self):
            self.route("DELETE")

    return Handler


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", choices=["robosuite", "fake"], required=True)
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=0, help="the protocol's port (0: any free port)")
    p.add_argument("--oracle-port", type=int, default=0, help="the success predicate's port (the harness only)")
    p.add_argument("--max-sessions", type=int, default=1, help="environments open at once")
    p.add_argument("--robosuite-env", default="PickPlaceCan", help="robosuite / RoboCasa environment name")
    p.add_argument("--cameras", default="robot0_agentview_left,robot0_agentview_right,robot0_eye_in_hand")
    p.add_argument("--image-px", type=int, default=256)
    p.add_argument("--steps", type=int, default=500, help="the task's step limit at 1.0x")
    p.add_argument("--fake-fail-after", type=int, help="FakeEnv: a step fails after N steps (tests)")
    p.add_argument("--fake-exit-after", type=int, help="FakeEnv: the process exits mid-step after N steps (tests)")
    args = p.parse_args(argv)
    if args.env == "fake":
        def make_env():
            return FakeEnv(args.fake_fail_after, args.fake_exit_after)
    else:
        def make_env():
            return RobosuiteEnv(args.robosuite_env, args.cameras.split(","), args.image_px, args.steps)
    service = Service(make_env, args.max_sessions)
    main_server = ThreadingHTTPServer((args.host, args.port), handler(service, oracle=False))
    oracle_server = ThreadingHTTPServer((args.host, args.oracle_port), handler(service, oracle=True))
    main_server.daemon_threads = oracle_server.daemon_threads = True
    threading.Thread(target=oracle_server.serve_forever, daemon=True).start()
    # The ports on one line, for whoever started us (tests read it).
    print(f"serving {args.env} (protocol {PROTOCOL} {VERSION}) on http://{args.host}:{main_server.server_port}, "
          f"oracle port http://{args.host}:{oracle_server.server_port}", flush=True)
    try:
        main_server.serve_forever()
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
