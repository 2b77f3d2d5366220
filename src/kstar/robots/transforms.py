"""Small rigid-transform helpers (numpy and torch). Quaternions are ``wxyz``, as in MuJoCo."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch


def quat_to_matrix(quat_wxyz: Sequence[float]) -> np.ndarray:
    """Rotation matrix of a (normalised here) ``wxyz`` quaternion."""
    w, x, y, z = np.asarray(quat_wxyz, dtype=np.float64) / np.linalg.norm(quat_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def pose_matrix(pos: Sequence[float], quat_wxyz: Sequence[float] = (1.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    """4x4 homogeneous transform from a position and a ``wxyz`` quaternion."""
    out = np.eye(4)
    out[:3, :3] = quat_to_matrix(quat_wxyz)
    out[:3, 3] = np.asarray(pos, dtype=np.float64)
    return out


def rotation_angle(r_a: torch.Tensor, r_b: torch.Tensor) -> torch.Tensor:
    """Geodesic angle (rad) between rotation matrices ``[..., 3, 3]``."""
    rel = r_a.transpose(-1, -2) @ r_b
    cos = (rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0) / 2.0
    skew = torch.stack(
        [rel[..., 2, 1] - rel[..., 1, 2], rel[..., 0, 2] - rel[..., 2, 0], rel[..., 1, 0] - rel[..., 0, 1]], -1
    )
    return torch.atan2(skew.norm(dim=-1) / 2.0, cos)  # accurate near 0, unlike arccos
