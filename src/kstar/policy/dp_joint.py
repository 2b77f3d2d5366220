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

import time

import numpy as np
import torch
from torch import nn

from kstar.data.dense import DenseJointDataset
from kstar.data.normalize import Normalizer
from kstar.data.observation import ObservationProcessor, batched, proprio_dim, raw_observation, step_state
from kstar.exceptions import KStarError
from kstar.policy.augment import random_shift
from kstar.policy.backbone import LowdimBackbone, VisionBackbone
from kstar.policy.config import PolicyConfig
from kstar.policy.diffusion import Denoiser, make_head
from kstar.policy.registry import PolicySpec, register_policy
from kstar.policy.rollout import finish_episode, observation
from kstar.protocol import MAX_DECISIONS, EpisodeEval
from kstar.robots import BimanualRobot
from kstar.robots.limits import min_joint_limit_margin
from kstar.sim.mujoco_task import MujocoTask, SimulationUnstable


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

    def condition(self, batch: dict, text: torch.Tensor) -> torch.Tensor:
        batch = self.processor(batch, noise=self.config.state_noise if self.training else 0.0)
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

    @torch.inference_mode()  # evaluation only: no autograd bookkeeping (about 0.5 ms a decision)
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


def dense_observation(policy, env: MujocoTask, states: list[np.ndarray], render: bool = True) -> dict:
    """DP-J's raw input batch (B = 1): the last ``obs_horizon`` control-step states (start-padded).

    ``render=False`` only records the state (between decisions, where no camera frame is used).
    """
    cfg = policy.config
    s = env.lowdim_state()
    states.append(step_state(s, object_state=cfg.object_state))
    hist = states[-cfg.obs_horizon :]
    hist = [hist[0]] * (cfg.obs_horizon - len(hist)) + hist
    batch = batched(raw_observation(state_history=np.stack(hist)))
    if cfg.obs_mode == "rgbd" and render:
        batch.update({k: v for k, v in observation(policy, env, []).items() if k in ("rgb", "points")})
    return batch


def dense_budget(policy) -> int:
    """DP-J's decisions per episode: 1.5x the longest training demonstration, in executed chunks."""
    steps = int(policy.info.get("max_demo_steps") or MAX_DECISIONS * policy.config.action_horizon)
    return int(np.ceil(1.5 * steps / policy.config.action_horizon))


def run_joint_trajectory_episode(policy, env: MujocoTask, seed: int, recorder=None, **_) -> EpisodeEval:
    """One receding-horizon episode: decide ``pred_horizon`` joint targets, execute ``action_horizon``.

    Its budget is :func:`dense_budget` control-step chunks (not the 25 keyframe decisions) and it has no
    IK, so the keyframe rollout's ``max_decisions`` and ``ik_seed`` do not apply.
    """
    start = time.perf_counter()
    env.reset(seed)
    text = policy.text.encode([env.instruction])
    gen = torch.Generator().manual_seed(seed)
    lo, hi = np.asarray(policy.robot.lower), np.asarray(policy.robot.upper)
    states: list[np.ndarray] = []
    ev = EpisodeEval(seed, False, 0, 0, 0, 0, 0, 0, float("inf"), 0.0, 0.0)
    policy_seconds = 0.0
    try:
        for _ in range(dense_budget(policy)):
            t0 = time.perf_counter()
            pred = policy.model.predict_action(dense_observation(policy, env, states), text, generator=gen)
            policy_seconds += time.perf_counter() - t0
            ev.decisions += 1
            joints = pred["joints"][0].double().numpy()
            grip = pred["gripper_open"][0].numpy()
            if not np.all(np.isfinite(joints)):
                ev.invalid_decisions += 1
                env.step_joints(env.q_target, env.gripper_cmd_open)
                continue
            contact = 0
            for k in range(policy.config.action_horizon):
                info = env.step_joints(joints[k], grip[k])
                if recorder is not None:
                    recorder.capture(info)
                contact += int(info.arm_contact)
                q = env.joint_positions()
                ev.min_joint_margin = min(ev.min_joint_margin, min_joint_limit_margin(q, lo, hi))
                if k < policy.config.action_horizon - 1:
                    dense_observation(policy, env, states, render=False)  # the control-rate state history
                if env.succeeded:
                    break
            ev.arm_contact_decisions += int(contact > 0)
            ev.arm_contact_steps += contact
            if env.succeeded:
                break
    except SimulationUnstable as exc:
        ev.reason = str(exc)
    return finish_episode(ev, env, policy_seconds, start)


register_policy(
    PolicySpec(
        name="dp-j",
        model=JointTrajectoryPolicy,
        dataset=DenseJointDataset,
        rollout=run_joint_trajectory_episode,
        # the 2-step default was measured for next-best-pose policies; a dense joint trajectory keeps the
        # 10 DDIM steps Diffusion Policy samples with (Chi et al. 2023)
        switches={
            "use_graph": False,
            "use_regularizer": False,
            "action_space": "joint_trajectory",
            "inference_steps": 10,
            # the auxiliary labels of the image presets supervise KStar's H_B (kstar.policy.kstar); this model
            # has no such heads, so its config says they are off rather than carrying weights it ignores
            "aux_object_state": 0.0,
            "aux_keypoints": 0.0,
            "aux_target_keypoints": 0.0,
        },
        description="Diffusion Policy over dense joint positions (the paper's DP-J baseline)",
    )
)
