"""The training dataset: keyframe-conditioned samples served exactly as the policy config asks.

A sample at step i of a demonstration (see ``docs/interfaces.md`` for every key and shape):

- observation at i, *raw* (the policy normalises it, :mod:`kstar.data.observation`): the low-dim state
  vector (joints, grippers, tool-tip poses, object state; an ``rgbd`` policy reads only its first
  :func:`proprio_dim` entries, the robot's own state) and, for ``obs_mode="rgbd"``, each camera's RGB
  (uint8) and world XYZ point map (float16) at i and at the ``image_history`` keyframes before it
  (:mod:`kstar.data.frames`: decoded once into a frame cache);
- ``joint_history [n+1, J]``: joints at the ``n`` previous keyframes before i and at i (the
  spatial-temporal graph's input), padded at the start with the first step's joints;
- targets: the next ``m`` keyframes after i (padded with the last keyframe): the commanded tool-tip
  positions (normalised to the workspace box), rotations (6-D), binary gripper states (1 = open)
  and commanded joints (normalised to their limits). Commanded, not measured: where an arm presses
  against an object the measured pose stops at the contact, and a policy copying it would not press.

Samples: every step before the last keyframe (``lowdim``), or every step with camera frames before the
last keyframe (``rgbd``: keyframes and every k-th step, the PerAct-style samples).
"""

from __future__ import annotations

import numpy as np
import torch

from kstar.data.episodes import STATE_STD_FLOOR, EpisodeSamples, compute_normalizer, episode_states
from kstar.data.observation import proprio_dim, raw_observation, state_vector
from kstar.data.rotations import matrix_to_rot6d, quat_to_matrix
from kstar.data.spec import DataSpec

__all__ = [  # the state helpers live beside the episodes and the observation; kept importable from here
    "STATE_STD_FLOOR",
    "DataSpec",
    "KeyframeDataset",
    "compute_normalizer",
    "episode_states",
    "history_indices",
    "next_keyframes",
    "proprio_dim",
    "state_vector",
]


def history_indices(keyframes: np.ndarray, step: int, n: int) -> list[int]:
    """Steps of the ``n`` keyframes before ``step`` (oldest first) and ``step`` itself; 0-padded at the start."""
    before = [int(k) for k in keyframes if k < step][-n:] if n > 0 else []
    return [0] * (n - len(before)) + before + [step]


def next_keyframes(keyframes: np.ndarray, step: int, m: int) -> list[int]:
    after = [int(k) for k in keyframes if k > step][:m]
    if not after:
        raise ValueError(f"no keyframe after step {step}")
    return after + [after[-1]] * (m - len(after))


class KeyframeDataset(EpisodeSamples):
    """Samples of one or more episode stores (several stores = multi-task training)."""

    def sample_index(self) -> list[tuple[int, int]]:
        """Every step before the episode's last keyframe (``lowdim``), or every such step with frames;
        with ``keyframe_samples`` only step 0 and the keyframes before the last (the closed loop decides
        at those states: at a step just short of a keyframe the target is that keyframe, a few
        millimetres ahead, and a policy queried on the keyframe itself then creeps)."""
        index = []
        for e_idx, ep in enumerate(self.episodes):
            if len(ep.keyframes) == 0:
                continue
            last = int(ep.keyframes[-1])
            steps = ep.frame_steps if self.spec.obs_mode == "rgbd" else np.arange(ep.length)
            if self.spec.keyframe_samples:
                steps = np.asarray([0, *ep.keyframes[:-1]])
            index += [(e_idx, int(i)) for i in steps if i < last]
        return index

    def image_steps(self, e_idx: int, step: int) -> list[int]:
        """Steps whose frames a sample at ``step`` holds: ``image_history`` keyframes before it, then it."""
        return history_indices(self.episodes[e_idx].keyframes, step, self.spec.image_history)

    # ------------------------------------------------------------------ samples
    def item(self, idx: int) -> dict:
        """Sample ``idx`` without its images (:meth:`images` serves those, batched)."""
        e_idx, step = self.index[idx]
        ep, spec, norm = self.episodes[e_idx], self.spec, self.normalizer
        s = ep.steps
        hist = history_indices(ep.keyframes, step, spec.history)
        nxt = next_keyframes(ep.keyframes, step, spec.chunk)
        # targets are what the expert commanded at those keyframes: where an arm presses against an
        # object (the squeezed ball) the measured pose stops short of the commanded one
        tool = torch.as_tensor(s["commanded_tool_poses"][nxt], dtype=torch.float32)  # [m, 2, 7]
        return {
            **raw_observation(state=self._states[e_idx][step], joint_history=s["joint_positions"][hist]),
            "target_pos": norm.positions(tool[..., :3]),
            "target_rot6d": matrix_to_rot6d(quat_to_matrix(tool[..., 3:])),
            "target_gripper": torch.as_tensor(s["gripper_open"][nxt], dtype=torch.float32),
            "target_joints": norm.joints(torch.as_tensor(s["commanded_joints"][nxt], dtype=torch.float32)),
            "instruction": ep.instruction,
            "task": ep.task,
            "episode": e_idx,
            "step": step,
        }
