"""The observation processor: one path from a robot-and-scene snapshot to the network's input.

Training and closed loop build the same *raw* observation with :func:`raw_observation` (the stored demo
step in :class:`~kstar.data.dataset.KeyframeDataset` and :class:`~kstar.data.dense.DenseJointDataset`;
the closed loop in each policy's ``select_action`` from a :class:`RobotObservation`, which the validator's
rollouts use too), and every policy normalises it *inside* its forward pass with
its own :class:`ObservationProcessor` and the checkpoint's statistics: the state standardised (its std
floored, :data:`~kstar.data.episodes.STATE_STD_FLOOR`), RGB to [0, 1], point maps from the workspace box
to [-1, 1]. Outputs are un-normalised inside the policy too, so a checkpoint holds everything between a
raw observation and an executed action (diffusion_policy's in-model normaliser, lerobot's processor),
and a dataset or a rollout cannot normalise with the wrong statistics. Training targets stay
normalised by the dataset (they never reach a rollout). Keys and shapes: ``docs/interfaces.md``.

In training the processor can add :func:`state_noise` (``PolicyConfig.state_noise``, 0 = off): noise
of that many standard deviations to every entry of the standardised state and to the joint history
(scaled by each joint's std), the usual remedy for a behaviour-cloned low-dim policy that memorises
its demonstrations (with keyframe samples only, 100 sweep demos are 900 states, fitted to a loss of
2e-6) and meets states slightly off them in closed loop. The targets stay clean.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from kstar.data.frames import image_input
from kstar.data.normalize import Normalizer
from kstar.data.rotations import matrix_to_rot6d, quat_to_matrix


@dataclass
class RobotObservation:
    """What the robot reports when a policy is asked for its next action (the one argument of every
    policy's ``select_action``, built by :func:`kstar.rollout.rollout` from the simulator, by a client of
    :mod:`kstar.serve` from a real robot).

    ``state``: ``joint_positions [J]``, ``gripper_open [2]`` (1 open), ``tool_poses [2, 7]`` (m, wxyz) and,
    from the simulator only, ``object_state [K]`` (read only by a config with ``object_state=True``).
    ``trajectory``: the states the executor recorded since the previous decision, the last one ``state``
    (one entry at the first decision): every control step of a joint chunk, the end of a pose decision. A
    policy with a control-rate history (DP-J) reads it, the others ignore it.
    ``render(cameras, size)``: this moment's ``{camera: CameraFrame}`` (RGB, depth, intrinsics, extrinsics),
    asked only by a policy that reads images (rendering costs more than a decision of the low-dim policies).
    """

    state: dict
    instruction: str
    render: Callable[[Sequence[str], int], dict] | None = None
    trajectory: list[dict] = field(default_factory=list)

    def frames(self, cameras: Sequence[str], size: int) -> dict:
        if self.render is None:
            raise ValueError("this observation carries no camera frames (the robot reports its state only)")
        return self.render(cameras, size)


def state_vector(joints, gripper_open, tool_poses, object_state=None) -> np.ndarray:
    """The low-dim observation ``[J + 2 + 18 (+ K)]``: joints, grippers, tool poses (pos + 6-D), and the
    simulator's object state when given (``None``: only what a robot records)."""
    tool = torch.as_tensor(np.asarray(tool_poses, dtype=np.float64))
    rot6d = matrix_to_rot6d(quat_to_matrix(tool[..., 3:])).numpy()
    parts = [
        np.asarray(joints, dtype=np.float64).reshape(-1),
        np.asarray(gripper_open, dtype=np.float64).reshape(-1),
        np.concatenate([np.asarray(tool_poses)[..., :3], rot6d], axis=-1).reshape(-1),
    ]
    if object_state is not None:
        parts.append(np.asarray(object_state, dtype=np.float64).reshape(-1))
    return np.concatenate(parts).astype(np.float32)


def step_state(steps: dict, i: int | None = None, object_state: bool = True) -> np.ndarray:
    """:func:`state_vector` of a snapshot ``steps`` (the simulator's ``lowdim_state()``, or step ``i`` of a
    stored episode's arrays); ``object_state=False`` leaves the object state out (and never reads it)."""
    pick = (lambda v: v) if i is None else (lambda v: v[i])
    objects = pick(steps["object_state"]) if object_state else None
    return state_vector(pick(steps["joint_positions"]), pick(steps["gripper_open"]), pick(steps["tool_poses"]), objects)


def proprio_dim(n_joints: int) -> int:
    """Entries of :func:`state_vector` that are the robot's own state (joints, grippers, tool poses)."""
    return n_joints + 2 + 2 * 9


def raw_observation(
    state: np.ndarray | torch.Tensor | None = None,
    joint_history: np.ndarray | None = None,
    state_history: np.ndarray | torch.Tensor | None = None,
    rgb: np.ndarray | torch.Tensor | None = None,
    points: np.ndarray | torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """One unbatched raw observation: ``state [S]`` (:func:`state_vector`),
    ``joint_history [n+1, J]`` rad, ``state_history [To, S]`` (DP-J), ``rgb [V, 3, H, W]`` uint8 and
    ``points [V, 3, H, W]`` float16 world metres; absent parts are left out."""
    out: dict[str, torch.Tensor] = {}
    for key, value, dtype in (
        ("state", state, torch.float32),
        ("state_history", state_history, torch.float32),
        ("joint_history", joint_history, torch.float32),
        ("rgb", rgb, torch.uint8),
        ("points", points, torch.float16),
    ):
        if value is not None:
            out[key] = torch.as_tensor(value, dtype=dtype)
    return out


def batched(observation: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A batch of one (B = 1) from :func:`raw_observation`."""
    return {k: v.unsqueeze(0) for k, v in observation.items()}


def state_noise(batch: dict, std: float, joint_std: torch.Tensor) -> dict:
    """``batch`` (standardised by the :class:`ObservationProcessor`, which calls this in training) with
    Gaussian noise: ``std`` on the standardised ``state`` / ``state_history``, ``std *
    joint_std`` rad on ``joint_history``."""
    out = dict(batch)
    for key in ("state", "state_history"):
        if key in batch:
            out[key] = batch[key] + std * torch.randn_like(batch[key])
    if "joint_history" in batch:
        h = batch["joint_history"]
        out["joint_history"] = h + std * joint_std.to(h) * torch.randn_like(h)
    return out


class ObservationProcessor:
    """Raw batch -> network input with one checkpoint's :class:`~kstar.data.normalize.Normalizer`."""

    def __init__(self, normalizer: Normalizer, point_clip: float = 0.0):
        self.normalizer = normalizer
        self.point_clip = point_clip  # > 0: normalised point maps clamped to [-clip, clip] (image_input)

    def __call__(self, batch: dict, noise: float = 0.0) -> dict:
        """``batch`` with ``state`` / ``state_history`` standardised and ``rgb`` / ``points`` scaled; other
        keys (targets, instruction, joint history) as they are. ``noise`` > 0 (training with
        ``PolicyConfig.state_noise``): :func:`state_noise` on the result, the
        joint history's scale being the joints' state std (the first entries of :func:`state_vector`)."""
        out = dict(batch)
        for key in ("state", "state_history"):
            if key in batch:
                out[key] = self.normalizer.state(batch[key].float())
        if "rgb" in batch:
            out["rgb"], out["points"] = image_input(batch["rgb"], batch["points"], self.normalizer, self.point_clip)
        if noise > 0:
            n_joints = batch["joint_history"].shape[-1] if "joint_history" in batch else 0
            joint_std = torch.as_tensor(self.normalizer.state_std[:n_joints], dtype=torch.float32)
            out = state_noise(out, noise, joint_std)
        return out
