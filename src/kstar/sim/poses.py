"""Tool-frame conventions and helpers for writing targets.

The tool frame (robosuite's ``grip_site``): z is the approach direction (out of the fingertips), x is
the direction the fingers close along, y = z x x. Quaternions are ``wxyz``.
"""

from __future__ import annotations

import mujoco
import numpy as np


def tool_quat(approach, closing) -> np.ndarray:
    """``wxyz`` quaternion of a tool frame with the given approach (z) and finger-closing (x) axes."""
    z = np.asarray(approach, float)
    z /= np.linalg.norm(z)
    x = np.asarray(closing, float)
    x = x - z * (x @ z)
    x /= np.linalg.norm(x)
    mat = np.stack([x, np.cross(z, x), z], axis=1)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.reshape(9))
    return quat


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


class TaskFrame:
    """The frame a task's variation puts its objects in: a yaw about the table centre + a shift."""

    def __init__(self, yaw: float, shift=(0.0, 0.0), z: float = 0.0):
        self.yaw = float(yaw)
        self.rot = rot_z(self.yaw)
        self.shift = np.array([shift[0], shift[1], z], float)

    def point(self, p) -> np.ndarray:
        return self.rot @ np.asarray(p, float) + self.shift

    def vector(self, v) -> np.ndarray:
        return self.rot @ np.asarray(v, float)
