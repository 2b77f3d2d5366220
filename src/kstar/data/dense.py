"""Dense joint-trajectory samples for the DP-J baseline (Chi et al. 2023, "Diffusion Policy").

Where :class:`~kstar.data.dataset.KeyframeDataset` serves the next keyframes, this serves the
demonstration at the full control rate (20 Hz): a sample at step i holds

- ``state_history [To, S]``: the raw low-dim state at steps i-To+1 .. i (start-padded with step 0;
  the policy standardises it, :mod:`kstar.data.observation`), and for ``rgbd`` the cameras at step i
  (frames exist only at keyframes and every k-th step, so ``rgbd`` samples are those steps);
- ``target_joints [Tp, J]``: the commanded joint positions for steps i+1 .. i+Tp (the absolute
  joint-position controller's targets, i.e. the actions the expert issued from state i on; padded with
  the last one), normalised to the joint limits;
- ``target_gripper [Tp, 2]``: the gripper commands over the same steps (1 = open).

``To``, ``Tp`` come from the policy config (:class:`~kstar.data.dataset.DataSpec`); Chi et al. use
2 and 16 and execute the first 8.
"""

from __future__ import annotations

import numpy as np
import torch

from kstar.data.episodes import EpisodeSamples
from kstar.data.observation import raw_observation


def dense_indices(step: int, length: int, obs_horizon: int, pred_horizon: int) -> tuple[list[int], list[int]]:
    """Observed steps (oldest first, clamped at 0) and predicted action steps (clamped at the end)."""
    obs = [max(0, step - k) for k in range(obs_horizon - 1, -1, -1)]
    act = [min(length - 1, step + k) for k in range(1, pred_horizon + 1)]
    return obs, act


class DenseJointDataset(EpisodeSamples):
    """Every control step of the demonstrations (``lowdim``) or every step with camera frames (``rgbd``)."""

    def sample_index(self) -> list[tuple[int, int]]:
        """Every step but the last of each episode (``lowdim``), or every such step with frames."""
        index = []
        for e_idx, ep in enumerate(self.episodes):
            steps = ep.frame_steps if self.spec.obs_mode == "rgbd" else np.arange(ep.length)
            index += [(e_idx, int(i)) for i in steps if i < ep.length - 1]
        return index

    def image_steps(self, e_idx: int, step: int) -> list[int]:
        return [step]  # DP-J sees the cameras at the current step only

    def item(self, idx: int) -> dict:
        e_idx, step = self.index[idx]
        ep, spec, norm = self.episodes[e_idx], self.spec, self.normalizer
        s = ep.steps
        obs, act = dense_indices(step, ep.length, spec.obs_horizon, spec.pred_horizon)
        states = self._states[e_idx][obs]
        sample = {
            **raw_observation(state=states[-1], state_history=states),
            "target_joints": norm.joints(torch.as_tensor(s["commanded_joints"][act], dtype=torch.float32)),
            "target_gripper": torch.as_tensor(s["gripper_command"][act], dtype=torch.float32),
            "instruction": ep.instruction,
            "task": ep.task,
            "episode": e_idx,
            "step": step,
        }
        return sample
