"""The DP-J baseline: a diffusion policy over dense joint-position trajectories (Chi et al. 2023).

The paper's Table 1 compares KStar with "DP-J", Diffusion Policy predicting joint positions at the
control rate. Here it shares everything it can with :class:`~kstar.policy.kstar.KStarPolicy` (the same
backbone, text features, denoiser and DDPM/DDIM schedulers, the same training loop) so the comparison
is of the action space, not of the code:

``batch`` (from :class:`~kstar.data.dense.DenseJointDataset`, raw; the policy normalises it with its
:class:`~kstar.data.observation.ObservationProcessor`): state_history [B, To, S];
instruction; rgb, points [B, C, 3, H, W] at the current step (``rgbd`` only); targets (training):
target_joints [B, Tp, J] normalised to the limits, target_gripper [B, Tp, 2] (1 = open).

:meth:`JointTrajectoryPolicy.predict_action` returns ``{"joints" [B, Tp, J] radians within the limits,
"gripper_open" [B, Tp, 2] bool}``; the evaluation executes the first ``action_horizon`` (8) steps with
the joint-position controller and then decides again (receding horizon).

Deviation from Chi et al.: the denoiser is our FiLM-conditioned MLP over the flattened ``Tp x (J + 2)``
trajectory, not their 1-D temporal U-Net; observation features are the ``To`` states concatenated.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from kstar.data.dense import DenseJointDataset
from kstar.data.normalize import Normalizer
from kstar.data.observation import (
    ObservationProcessor,
    RobotObservation,
    batched,
    proprio_dim,
    raw_observation,
    step_state,
)
from kstar.exceptions import KStarError
from kstar.policy.agent import robot_observation
from kstar.policy.augment import random_shift
from kstar.policy.backbone import LowdimBackbone, VisionBackbone
from kstar.policy.config import PolicyConfig
from kstar.policy.diffusion import Denoiser, make_head
from kstar.policy.registry import PolicySpec, register_policy
from kstar.protocol import MAX_DECISIONS
from kstar.robots import BimanualRobot


class JointTrajectoryPolicy(nn.Module):
    def __init__(
        self, config: PolicyConfig, robot: BimanualRobot, normalizer: Normalizer, state_dim: int, text_dim: int
    ):
        super().__init__()
        c = config
        if c.aux_object_state or c.aux_keypoints or c.aux_target_keypoints or c.vit_keypoint_foreground:
            raise KStarError(
                "dp-j has no auxiliary object-state or keypoint heads and no foreground keypoints; drop --set"
                " aux_object_state / aux_keypoints / aux_target_keypoints / vit_keypoint_foreground"
            )
        self.config, self.robot, self.normalizer = config, robot, normalizer
        self.processor = ObservationProcessor(normalizer, config.point_clip)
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

    def condition(self, batch: dict, text: torch.Tensor, augment: bool | None = None) -> torch.Tensor:
        """C from a raw batch; ``augment`` (default: in training mode) applies the image shift and state noise."""
        augment = self.training if augment is None else augment
        batch = self.processor(batch, noise=self.config.state_noise if augment else 0.0)
        parts = [self.lowdim(batch["state_history"][..., : self.obs_dim].flatten(1), text)]
        if self.config.obs_mode == "rgbd":
            rgb, points = batch["rgb"], batch["points"]
            if augment and self.config.augment_shift:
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

    @torch.inference_mode()  # evaluation only: no autograd bookkeeping (about 0.5 ms a decision)
    def predict_action(
        self, batch: dict, text: torch.Tensor, steps: int | None = None, generator: torch.Generator | None = None
    ) -> dict:
        steps = steps or self.config.denoising_steps
        cond = self.condition(batch, text)
        b = cond.shape[0]
        x = self.head.sample(self.denoiser, cond, self.action_dim, steps, generator)
        a = x.clamp(-1, 1).reshape(b, self.config.pred_horizon, self.per_step)
        j = self.robot.n_joints
        return {"joints": self.normalizer.unjoints(a[..., :j]), "gripper_open": a[..., j:] > 0}


def dense_observation(policy, obs: RobotObservation, states: list[np.ndarray]) -> dict:
    """DP-J's raw input batch (B = 1): ``obs.trajectory`` appended to ``states`` (the episode's control-step
    states so far), the last ``obs_horizon`` of them (start-padded), and the current cameras (``rgbd``)."""
    cfg = policy.config
    states.extend(step_state(s, object_state=cfg.object_state) for s in (obs.trajectory or [obs.state]))
    hist = states[-cfg.obs_horizon :]
    hist = [hist[0]] * (cfg.obs_horizon - len(hist)) + hist
    batch = batched(raw_observation(state_history=np.stack(hist)))
    if cfg.obs_mode == "rgbd":
        batch.update({k: v for k, v in robot_observation(cfg, obs, []).items() if k in ("rgb", "points")})
    return batch


def dense_budget(policy) -> int:
    """DP-J's decisions per episode: 1.5x the longest training demonstration, in executed chunks."""
    steps = int(policy.info.get("max_demo_steps") or MAX_DECISIONS * policy.config.action_horizon)
    return int(np.ceil(1.5 * steps / policy.config.action_horizon))


class JointChunkAgent:
    """DP-J in the closed loop, receding horizon: each decision predicts ``pred_horizon`` joint targets and
    answers the first ``action_horizon`` of them, ``{"joints" [H, J] rad, "gripper_open" [H, 2] bool}``, for
    :class:`~kstar.sim.joint_executor.JointChunkExecutor`. Its budget is :func:`dense_budget` chunks (not the
    25 keyframe decisions) and it has no IK, so the loop's ``max_decisions`` and ``ik_seed`` do not apply."""

    action_space = "joint_trajectory"

    def __init__(self, policy):
        self.policy = policy
        self.text, self.gen = None, None  # set by reset() at the start of each episode
        self.states: list[np.ndarray] = []

    def reset(self, instruction: str, seed: int) -> None:
        self.text = self.policy.text.encode([instruction])
        self.gen = torch.Generator().manual_seed(int(seed))
        self.states = []

    def decision_budget(self, max_decisions: int) -> int:
        return dense_budget(self.policy)

    def select_action(self, obs: RobotObservation) -> dict:
        batch = dense_observation(self.policy, obs, self.states)
        pred = self.policy.model.predict_action(batch, self.text, generator=self.gen)
        h = self.policy.config.action_horizon
        return {"joints": pred["joints"][0, :h].double().numpy(), "gripper_open": pred["gripper_open"][0, :h].numpy()}


register_policy(
    PolicySpec(
        name="dp-j",
        model=JointTrajectoryPolicy,
        dataset=DenseJointDataset,
        agent=JointChunkAgent,
        # the 2-step default was measured for next-best-pose policies; a dense joint trajectory keeps the
        # 10 DDIM steps Diffusion Policy samples with (Chi et al. 2023)
        switches={
            "use_graph": False,
            "use_regularizer": False,
            "action_space": "joint_trajectory",
            "denoising_steps": 10,
            # the auxiliary labels of the image presets supervise KStar's H_B (kstar.policy.kstar); this model
            # has no such heads, so its config says they are off rather than carrying weights it ignores
            "aux_object_state": 0.0,
            "aux_keypoints": 0.0,
            "aux_target_keypoints": 0.0,
        },
        description="Diffusion Policy over dense joint positions (the paper's DP-J baseline)",
    )
)
