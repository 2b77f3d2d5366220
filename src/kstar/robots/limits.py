"""Joint-limit margins: how far a configuration is from its joint limits.

The margin of a joint is its distance to the nearer limit, ``min(q - lower, upper - q)`` in rad (or m
for a prismatic joint); it is negative when the joint is past a limit, which MuJoCo's soft joint limits
allow under load. The evaluation reports each episode's smallest margin (``min_joint_margin``), the
executor's path, DP-J's joint commands and the demonstrations' steps all measured with this one
function.
"""

from __future__ import annotations

import numpy as np


def joint_limit_margins(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Each joint's distance to its nearer limit, ``[..., n]`` for ``q`` of shape ``[..., n]``."""
    q = np.asarray(q, dtype=np.float64)
    return np.minimum(q - np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64) - q)


def min_joint_limit_margin(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """The smallest margin over all joints (and over all configurations of a batch ``q``)."""
    return float(np.min(joint_limit_margins(q, lower, upper)))
