"""A bimanual robot: two serial arms in one world frame, with batched differentiable FK.

Joint order is the left arm's joints then the right arm's, each root to tip; ``q`` has shape
``[..., n]`` with ``n = dof_left + dof_right``. :meth:`BimanualRobot.forward_kinematics` returns the
world-frame position of every joint (the anchor of each movable joint, i.e. the origin of the link
it drives) and the pose of each arm's tool tip, for any float dtype and device.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pytorch_kinematics as pk
import torch

from kstar.data.rotations import wrap_angle
from kstar.exceptions import RobotDescriptionError, ShapeError
from kstar.robots.arm import ArmSpec, build_chain, joint_limits

ARM_NAMES = ("left", "right")


@dataclass(frozen=True)
class RobotFK:
    """Result of :meth:`BimanualRobot.forward_kinematics` for ``q`` of shape ``[..., n]``."""

    joint_positions: torch.Tensor  # [..., n, 3] world-frame joint anchors
    tool_poses: torch.Tensor  # [..., 2, 4, 4] world-frame tool-tip poses (left, right)
    joint_frames: torch.Tensor  # [..., n, 4, 4] world-frame poses of the links the joints drive


class BimanualRobot:
    """Two kinematic chains + each arm's base pose + the workspace box used for normalisation."""

    def __init__(
        self,
        name: str,
        arms: Sequence[ArmSpec],
        workspace_bounds: np.ndarray,
        start_joints: np.ndarray | None = None,
    ):
        if len(arms) != 2:
            raise RobotDescriptionError(f"robot {name!r}: a bimanual robot has 2 arms, got {len(arms)}")
        self.name = name
        self.arms = tuple(arms)
        chains = [build_chain(a).to(dtype=torch.float64) for a in self.arms]
        self._chains: dict[tuple[torch.dtype, str], list[pk.SerialChain]] = {(torch.float64, "cpu"): chains}
        self._consts: dict[tuple[torch.dtype, str], tuple[torch.Tensor, torch.Tensor]] = {}

        arm_joints = [list(c.get_joint_parameter_names()) for c in chains]
        if set(arm_joints[0]) & set(arm_joints[1]):  # the same file twice: prefix with the arm
            arm_joints = [[f"{a.name}/{j}" for j in js] for a, js in zip(self.arms, arm_joints, strict=True)]
        self.arm_joint_names: tuple[tuple[str, ...], ...] = tuple(tuple(js) for js in arm_joints)
        self.joint_names: tuple[str, ...] = self.arm_joint_names[0] + self.arm_joint_names[1]
        self.dof: tuple[int, int] = (len(arm_joints[0]), len(arm_joints[1]))
        self.n_joints = sum(self.dof)
        self.arm_index = np.repeat([0, 1], self.dof)  # which arm each joint belongs to
        lows, highs, continuous = zip(
            *(joint_limits(c, a) for c, a in zip(chains, self.arms, strict=True)), strict=True
        )
        self.lower = np.concatenate(lows)
        self.upper = np.concatenate(highs)
        self.continuous = np.concatenate(continuous)  # joints without limits: [-pi, pi], angles wrapped
        self.base_poses = np.stack([np.asarray(a.base, dtype=np.float64) for a in self.arms])
        self.tool_offsets = np.stack([np.asarray(a.tool, dtype=np.float64) for a in self.arms])
        self.workspace_bounds = np.asarray(workspace_bounds, dtype=np.float64).reshape(2, 3)
        if start_joints is None:
            start_joints = np.clip(np.zeros(self.n_joints), self.lower, self.upper)
        self.start_joints = np.asarray(start_joints, dtype=np.float64)
        if self.start_joints.shape != (self.n_joints,):
            raise RobotDescriptionError(
                f"robot {name!r}: start joints have {self.start_joints.size} values, the arms {self.n_joints}"
            )
        # frame index (in each chain's FK output) of the link each movable joint drives, and of the end
        self._joint_frames = []
        self._end_frame = []
        for c in chains:
            frames = c._serial_frames  # root -> end, as built by pytorch_kinematics
            self._joint_frames.append([c.frame_to_idx[f.name] for f in frames if f.joint.joint_type != "fixed"])
            self._end_frame.append(c.frame_to_idx[frames[-1].name])

    # ----------------------------------------------------------------------------- graph topology
    @property
    def spatial_edges(self) -> list[tuple[int, int]]:
        """Edges of the spatial graph G_S: consecutive joints of each chain (paper Sec. 3.2)."""
        edges, start = [], 0
        for d in self.dof:
            edges += [(start + i, start + i + 1) for i in range(d - 1)]
            start += d
        return edges

    # ----------------------------------------------------------------------------- kinematics
    def _for(self, dtype: torch.dtype, device: torch.device) -> tuple[list[pk.SerialChain], torch.Tensor, torch.Tensor]:
        key = (dtype, str(device))
        if key not in self._chains:
            base = self._chains[(torch.float64, "cpu")]
            self._chains[key] = [copy.deepcopy(c).to(dtype=dtype, device=device) for c in base]
        if key not in self._consts:
            self._consts[key] = (
                torch.as_tensor(self.base_poses, dtype=dtype, device=device),
                torch.as_tensor(self.tool_offsets, dtype=dtype, device=device),
            )
        return (self._chains[key], *self._consts[key])

    def forward_kinematics(self, q: torch.Tensor) -> RobotFK:
        """World-frame joint anchors ``[..., n, 3]`` and tool-tip poses ``[..., 2, 4, 4]`` of ``q [..., n]``.

        Differentiable in ``q``; runs in ``q``'s dtype and on its device.
        """
        if not torch.is_tensor(q) or q.ndim < 1 or q.shape[-1] != self.n_joints:
            shape = tuple(q.shape) if hasattr(q, "shape") else type(q).__name__
            raise ShapeError(f"{self.name}: q must be a tensor [..., {self.n_joints}], got {shape}")
        if not q.is_floating_point():
            q = q.double()
        lead = q.shape[:-1]
        flat = q.reshape(-1, self.n_joints)
        chains, bases, tools = self._for(flat.dtype, flat.device)
        frames, tips = [], []
        for arm, (chain, lo) in enumerate(zip(chains, (0, self.dof[0]), strict=True)):
            links = chain.forward_kinematics_tensor(flat[:, lo : lo + self.dof[arm]])  # [F, B, 4, 4]
            world = bases[arm] @ links
            frames.append(world[self._joint_frames[arm]].transpose(0, 1))  # [B, d, 4, 4]
            tips.append(world[self._end_frame[arm]] @ tools[arm])  # [B, 4, 4]
        joint_frames = torch.cat(frames, dim=1)
        return RobotFK(
            joint_positions=joint_frames[..., :3, 3].reshape(*lead, self.n_joints, 3),
            tool_poses=torch.stack(tips, dim=1).reshape(*lead, 2, 4, 4),
            joint_frames=joint_frames.reshape(*lead, self.n_joints, 4, 4),
        )

    def clamp(self, q: torch.Tensor) -> torch.Tensor:
        """``q`` clipped to the joint limits; continuous joints wrapped into [-pi, pi) instead."""
        lo = torch.as_tensor(self.lower, dtype=q.dtype, device=q.device)
        hi = torch.as_tensor(self.upper, dtype=q.dtype, device=q.device)
        clipped = torch.minimum(torch.maximum(q, lo), hi)
        if not self.continuous.any():
            return clipped
        return torch.where(torch.as_tensor(self.continuous, device=q.device), wrap_angle(q), clipped)

    def sample_joints(self, n: int, generator: np.random.Generator) -> np.ndarray:
        """``n`` configurations drawn uniformly within the joint limits ``[n, n_joints]``."""
        return generator.uniform(self.lower, self.upper, size=(n, self.n_joints))

    def describe(self) -> dict:
        """Plain-data summary (joints, limits, base poses) for ``kstar robot info``."""
        return {
            "robot": self.name,
            "arms": [
                {
                    "name": a.name,
                    "file": str(a.file),
                    "root": a.root,
                    "end": a.end,
                    "joints": list(js),
                    "base": np.round(a.base, 6).tolist(),
                }
                for a, js in zip(self.arms, self.arm_joint_names, strict=True)
            ],
            "joints": list(self.joint_names),
            "lower": np.round(self.lower, 6).tolist(),
            "upper": np.round(self.upper, 6).tolist(),
            "continuous": self.continuous.tolist(),
            "start_joints": np.round(self.start_joints, 6).tolist(),
            "workspace_bounds": self.workspace_bounds.tolist(),
        }

    def __repr__(self) -> str:
        return f"BimanualRobot({self.name!r}, joints={self.n_joints}, dof={self.dof})"
