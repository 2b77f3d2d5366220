"""The kinematics regularizer (paper Sec. 3.3, Eq. 6-7).

``Proj([H_B, H_G])`` predicts the joint angles of the next ``m`` keyframes (normalised to the joint
limits through a tanh, so every prediction lies within the limits); differentiable forward kinematics
(:meth:`kstar.robots.BimanualRobot.forward_kinematics`) maps them to reference tool-tip poses H_R
(position normalised to the workspace box + 6-D rotation, per arm), which condition the diffusion head.
``L_joint`` is the MSE between predicted and demonstrated (normalised) joints.
"""

from __future__ import annotations

import torch
from torch import nn

from kstar.data.normalize import Normalizer
from kstar.data.rotations import matrix_to_rot6d
from kstar.robots import BimanualRobot


class KinematicsRegularizer(nn.Module):
    def __init__(self, robot: BimanualRobot, in_dim: int, chunk: int, hidden: int = 256):
        super().__init__()
        self.robot = robot
        self.chunk = chunk
        self.proj = nn.Sequential(nn.Linear(in_dim, hidden), nn.Mish(), nn.Linear(hidden, chunk * robot.n_joints))

    @property
    def reference_dim(self) -> int:
        return self.chunk * 2 * 9

    def forward(self, features: torch.Tensor, norm: Normalizer) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Normalised joints ``[B, m, J]``, joints in radians ``[B, m, J]`` and H_R ``[B, m * 2 * 9]``."""
        b = features.shape[0]
        joints_norm = torch.tanh(self.proj(features)).reshape(b, self.chunk, self.robot.n_joints)
        joints = norm.unjoints(joints_norm)
        tool = self.robot.forward_kinematics(joints).tool_poses  # [B, m, 2, 4, 4], differentiable
        ref = torch.cat([norm.positions(tool[..., :3, 3]), matrix_to_rot6d(tool[..., :3, :3])], dim=-1)
        return joints_norm, joints, ref.reshape(b, -1).to(features.dtype)
