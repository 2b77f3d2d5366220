"""The DP-J baseline: a diffusion policy over dense joint-position trajectories (Chi et al. 2023).

The paper's Table 1 compares KStar with "DP-J", Diffusion Policy predicting joint positions at the
control rate. Here it shares everything it can with :class:`~kstar.policy.kstar.KStarPolicy` (the same
backbone, text features, denoiser and DDPM/DDIM schedulers, the same training loop) so the comparison
is of the action space, not of the code:

``batch`` (from :class:`~kstar.data.dense.DenseJointDataset`): state_history [B, To, S] standardised;
instruction; rgb, points [B, C, 3, H, W] at the current step (``rgbd`` only); targets (training):
target_joints [B, Tp, J] normalised to the limits, target_gripper [B, Tp, 2] (1 = open).

:meth:`JointTrajectoryPolicy.predict_action` returns ``{"joints" [B, Tp, J] radians within the limits,
"gripper_open" [B, Tp, 2] bool}``; the evaluation executes the first ``action_horizon`` (8) steps with
the joint-position controller and then decides again (receding horizon).

Deviation from Chi et al.: the denoiser is our FiLM-conditioned MLP over the flattened ``Tp x (J + 2)``
trajectory, not their 1-D temporal U-Net; observation features are the ``To`` states concatenated.
"""

from __future__ import annotations

import torch
from torch import nn

from kstar.data.dataset import proprio_dim
from kstar.data.normalize import Normalizer
from kstar.policy.augment import random_shift
from kstar.policy.backbone import LowdimBackbone, VisionBackbone
from kstar.policy.config import PolicyConfig
from kstar.policy.diffusion import Denoiser, make_head
from kstar.robots import BimanualRobot


class JointTrajectoryPolicy(nn.Module):
    def __init__(
        self, config: PolicyConfig, robot: BimanualRobot, normalizer: Normalizer, state_dim: int, text_dim: int
    ):
        super().__init__()
        c = config
        self.config, self.robot, self.normalizer = config, robot, normalizer
        self.state_dim, self.text_dim = state_dim, text_dim
        # with cameras the state part is proprioception only (Chi et al. give images + robot state)
        self.obs_dim = proprio_dim(robot.n_joints) if c.obs_mode == "rgbd" else state_dim
        self.lowdim = LowdimBackbone(
            self.obs_dim * c.obs_horizon, c.lowdim_hidden, c.film_layers, text_dim, c.backbone_dim
        )
        cond_dim = c.backbone_dim
        if c.obs_mode == "rgbd":
            self.vision = VisionBackbone.from_config(c, text_dim, views=len(c.cameras))
            cond_dim += c.backbone_dim
        self.per_step = robot.n_joints + 2
        self.action_dim = c.pred_horizon * self.per_step
        self.denoiser = Denoiser(self.action_dim, cond_dim, c.head_hidden, c.head_layers)
        self.head = make_head(c)

    def condition(self, batch: dict, text: torch.Tensor) -> torch.Tensor:
        parts = [self.lowdim(batch["state_history"][..., : self.obs_dim].flatten(1), text)]
        if self.config.obs_mode == "rgbd":
            rgb, points = batch["rgb"], batch["points"]
            if self.training and self.config.augment_shift:
                rgb, points = random_shift(rgb, points, self.config.augment_shift)
            parts.append(self.vision(rgb, points, text))
        return torch.cat(parts, dim=-1)

    def _target_action(self, batch: dict) -> torch.Tensor:
        grip = batch["target_gripper"] * 2 - 1
        return torch.cat([batch["target_joints"], grip], dim=-1).flatten(1)  # [B, Tp * (J + 2)]

    def forward(self, batch: dict, text: torch.Tensor) -> dict[str, torch.Tensor]:
        return self.loss(batch, text)

    def loss(self, batch: dict, text: torch.Tensor) -> dict[str, torch.Tensor]:
        """The denoising loss on the dense joint + gripper trajectory (``a_0`` prediction)."""
        cond = self.condition(batch, text)
        a0 = self._target_action(batch)
        noisy, t, target = self.head.training_pair(a0)
        loss = nn.functional.mse_loss(self.denoiser(noisy, t, cond), target)
        return {"loss": loss, "loss_action": loss}

    @torch.no_grad()
    def predict_action(
        self, batch: dict, text: torch.Tensor, steps: int | None = None, generator: torch.Generator | None = None
    ) -> dict:
        steps = steps or self.config.inference_steps
        cond = self.condition(batch, text)
        b = cond.shape[0]
        x = self.head.sample(self.denoiser, cond, self.action_dim, steps, generator)
        a = x.clamp(-1, 1).reshape(b, self.config.pred_horizon, self.per_step)
        j = self.robot.n_joints
        return {"joints": self.normalizer.unjoints(a[..., :j]), "gripper_open": a[..., j:] > 0}
