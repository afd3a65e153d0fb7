"""TEST DOUBLE of robosuite.utils.camera_utils: the same formulas as robosuite's (PROTOCOLS.md)."""
import math

import numpy as np


def get_camera_intrinsic_matrix(sim, camera_name, camera_height, camera_width):
    f = 0.5 * camera_height / math.tan(45.0 * math.pi / 360)
    return np.array([[f, 0, camera_width / 2], [0, f, camera_height / 2], [0, 0, 1.0]])


def get_camera_extrinsic_matrix(sim, camera_name):
    pose = np.eye(4)
    pose[:3, 3] = [1.0, 0.0, 1.5]
    return pose @ np.diag([1.0, -1.0, -1.0, 1.0])  # robosuite's camera_axis_correction


def get_real_depth_map(sim, depth_map):
    extent = sim.model.stat.extent
    near, far = sim.model.vis.map.znear * extent, sim.model.vis.map.zfar * extent
    return near / (1.0 - depth_map * (1.0 - near / far))
