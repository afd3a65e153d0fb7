"""TEST DOUBLE of the parts of robosuite that python/spotter_sim_server.py calls (robosuite.make, the env's sim,
observations, robots, success), so that its RobosuiteEnv adapter runs in spotter's tests without robosuite. It
renders like MuJoCo's offscreen renderer: OpenGL row order (row 0 at the BOTTOM) and non-linear depth in [0, 1]."""
import numpy as np

made = []  # the kwargs of every make(), for the tests' eyes


class _Map:
    znear, zfar = 0.01, 50.0


class _Model:
    class vis:
        map = _Map()

    class stat:
        extent = 2.0


class _State:
    def __init__(self, values):
        self.values = np.array(values, dtype=float)

    def flatten(self):
        return self.values.copy()


class _Sim:
    def __init__(self, env):
        self.env, self.model = env, _Model()

    def render(self, camera_name, width, height, depth):
        rgb = np.zeros((height, width, 3), np.uint8)
        rgb[-1, :, 0] = 255  # OpenGL order: the last row is the TOP of the picture
        d = np.full((height, width), 0.5, np.float32)
        d[-1, :] = 0.25
        return rgb, d

    def get_state(self):
        return _State(np.concatenate([self.env.pos, [self.env.qpos]]))

    def set_state_from_flattened(self, values):
        self.env.pos, self.env.qpos = np.array(values[:3]), float(values[3])

    def forward(self):
        pass


class _Robot:
    ee_force = np.array([0.0, 3.0, 4.0])


class _Env:
    def __init__(self):
        self.sim, self.robots = _Sim(self), [_Robot()]
        self.pos, self.qpos = np.array([0.1, 0.0, 1.0]), 0.02

    def _get_observations(self, force_update=False):
        half = np.sqrt(0.5)  # a quarter turn about z: (x, y, z, w)
        return {"robot0_eef_pos": self.pos.copy(), "robot0_eef_quat": np.array([0.0, 0.0, half, half]),
                "robot0_gripper_qpos": np.array([self.qpos, -self.qpos]), "robot0_joint_pos": np.zeros(7)}

    def reset(self):
        return self._get_observations()

    def step(self, action):
        self.pos = self.pos + np.asarray(action[:3]) * 0.05  # OSC_POSE: delta xyz x 0.05 m
        self.qpos = 0.0 if action[6] > 0 else 0.04
        return self._get_observations(), 0.0, False, {}

    def _check_success(self):
        return bool(self.pos[2] > 1.1)

    def close(self):
        pass


def make(env_name, **kwargs):
    made.append((env_name, kwargs))
    return _Env()
