"""Rotation representations: quaternions (``wxyz``) and the continuous 6-D representation
(Zhou et al., CVPR 2019: the first two columns of the rotation matrix), in torch and numpy."""

from __future__ import annotations

import mujoco
import numpy as np
import torch


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """``[..., 4]`` wxyz quaternions (normalised here) -> ``[..., 3, 3]``."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)


def matrix_to_rot6d(m: torch.Tensor) -> torch.Tensor:
    """``[..., 3, 3]`` -> ``[..., 6]`` (columns 0 and 1)."""
    return torch.cat([m[..., :, 0], m[..., :, 1]], dim=-1)


def rot6d_to_matrix(r: torch.Tensor) -> torch.Tensor:
    """``[..., 6]`` -> ``[..., 3, 3]`` by Gram-Schmidt (any 6-D input gives a rotation)."""
    a, b = r[..., :3], r[..., 3:]
    x = a / a.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    b = b - (x * b).sum(-1, keepdim=True) * x
    y = b / b.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    z = torch.cross(x, y, dim=-1)
    return torch.stack([x, y, z], dim=-1)


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """``[..., 3, 3]`` numpy rotation matrices -> ``[..., 4]`` wxyz (w >= 0)."""

    flat = np.asarray(m, dtype=np.float64).reshape(-1, 3, 3)
    out = np.zeros((len(flat), 4))
    for i, r in enumerate(flat):
        mujoco.mju_mat2Quat(out[i], r.reshape(9))
    out *= np.where(out[:, :1] < 0, -1.0, 1.0)
    return out.reshape(*np.shape(m)[:-2], 4)


def wrap_angle(q: torch.Tensor) -> torch.Tensor:
    """Angles wrapped into [-pi, pi) (a continuous joint's posture is periodic in 2 pi)."""
    return torch.remainder(q + torch.pi, 2 * torch.pi) - torch.pi
