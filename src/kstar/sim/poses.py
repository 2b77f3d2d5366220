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

    @classmethod
    def sample(cls, rng: np.random.Generator, max_yaw: float, shift=None) -> TaskFrame:
        """A task frame as RLBench2 places a task: yaw uniform in ``+/-max_yaw``, shift uniform in ``+/-shift``.

        ``shift`` defaults to :data:`kstar.scene.TASK_SHIFT`. Draws the yaw first, then x, then y.
        """
        from kstar import scene

        sx, sy = scene.TASK_SHIFT if shift is None else shift
        yaw = rng.uniform(-max_yaw, max_yaw)
        return cls(yaw, (rng.uniform(-sx, sx), rng.uniform(-sy, sy)))


def yaw_of(quat) -> float:
    """The rotation about z of a ``wxyz`` quaternion (its heading), radians."""
    w, x, y, z = np.asarray(quat, float)
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def rects_overlap(c1, half1, yaw1: float, c2, half2, yaw2: float) -> bool:
    """Whether two rectangles on the table (centre ``[2]``, half sizes ``[2]``, yaw) share any area.

    The separating-axis test over the four edge normals; exact for rectangles. RLBench2's proximity
    sensors fire when any part of an object enters their volume; this is that test for boxes on a plane.
    """
    c1, c2 = np.asarray(c1, float)[:2], np.asarray(c2, float)[:2]
    axes1, axes2 = rot_z(yaw1)[:2, :2], rot_z(yaw2)[:2, :2]
    d = c2 - c1
    for axis in (*axes1.T, *axes2.T):
        r1 = np.abs(axes1.T @ axis) @ np.asarray(half1, float)
        r2 = np.abs(axes2.T @ axis) @ np.asarray(half2, float)
        if abs(d @ axis) > r1 + r2:
            return False
    return True
