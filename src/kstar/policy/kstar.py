"""KStar Diffuser (and, with its switches off, the ST-only ablation and the DP-EE baseline).

Interfaces (one place; ``docs/interfaces.md`` repeats them with units):

``batch`` (from :class:`~kstar.data.dataset.KeyframeDataset`, B samples):
    raw, normalised inside :meth:`KStarPolicy.condition` by its
    :class:`~kstar.data.observation.ObservationProcessor`: state [B, S] low-dim observation;
    joint_history [B, n+1, J] radians (oldest first); instruction: list[str]; rgb [B, V, 3, H, W] uint8,
    points [B, V, 3, H, W] world metres (``rgbd`` only; V = cameras x (image_history + 1), oldest frame
    first; an ``rgbd`` policy reads only the proprioceptive part of ``state``);
    targets (training): target_pos [B, m, 2, 3] normalised, target_rot6d [B, m, 2, 6],
    target_gripper [B, m, 2] (1 = open), target_joints [B, m, J] normalised.

:meth:`KStarPolicy.loss` returns ``{"loss", "loss_ee", "loss_joint"}``.
:meth:`KStarPolicy.predict_action` returns ``{"pos" [B, m, 2, 3] world metres, "quat" [B, m, 2, 4]
wxyz, "gripper_open" [B, m, 2] bool, "joints" [B, m, J] radians or None}``; element 0 of the chunk is
the next decision, executed by the pose executor (its joints seed the IK when the regularizer is on).
"""

from __future__ import annotations

import torch
from torch import nn

from kstar.data.dataset import KeyframeDataset
from kstar.data.normalize import Normalizer
from kstar.data.observation import ObservationProcessor, proprio_dim
from kstar.data.rotations import matrix_to_quat, matrix_to_rot6d, rot6d_to_matrix
from kstar.exceptions import KStarError
from kstar.graph import RobotGraphEncoder, SpatialTemporalGraph
from kstar.policy.agent import KeyframeAgent
from kstar.policy.augment import random_shift
from kstar.policy.backbone import LowdimBackbone, VisionBackbone
from kstar.policy.config import PolicyConfig
from kstar.policy.diffusion import Denoiser, make_head
from kstar.policy.foreground import foreground_mask
from kstar.policy.kinematics import KinematicsRegularizer
from kstar.policy.registry import PolicySpec, register_policy
from kstar.robots import BimanualRobot

ACTION_PER_ARM = 10  # position 3 + rotation 6 + gripper 1


class KStarPolicy(nn.Module):
    def __init__(
        self, config: PolicyConfig, robot: BimanualRobot, normalizer: Normalizer, state_dim: int, text_dim: int
    ):
        super().__init__()
        self.config = config
        self.robot = robot
        self.normalizer = normalizer
        self.processor = ObservationProcessor(normalizer, config.point_clip)
        self.state_dim = state_dim
        self.text_dim = text_dim
        c = config
        if c.obs_mode == "rgbd":
            self.backbone = VisionBackbone.from_config(c, text_dim, proprio_dim(robot.n_joints))
        else:
            self.backbone = LowdimBackbone(state_dim, c.lowdim_hidden, c.film_layers, text_dim, c.backbone_dim)
        cond_dim = c.backbone_dim
        if c.use_graph:
            graph = SpatialTemporalGraph(robot, history=c.history + 1, temporal=c.temporal)
            self.graph = RobotGraphEncoder(graph, hidden=c.gcn_hidden, layers=c.gcn_layers)
            self.graph_proj = nn.Sequential(nn.Linear(graph.num_nodes * c.gcn_hidden, c.backbone_dim), nn.Mish())
            cond_dim += c.backbone_dim
        if c.use_regularizer:
            self.regularizer = KinematicsRegularizer(robot, cond_dim, c.chunk, hidden=c.backbone_dim)
            cond_dim += self.regularizer.reference_dim
        self.action_dim = c.chunk * 2 * ACTION_PER_ARM
        self.denoiser = Denoiser(self.action_dim, cond_dim, c.head_hidden, c.head_layers)
        self.head = make_head(c)
        # auxiliary object-state regression from H_B (images only; the object state is a training label,
        # never an input): object dims = the state vector's entries after the proprioception
        self.object_dim = state_dim - proprio_dim(robot.n_joints) if c.obs_mode == "rgbd" else 0
        if (c.aux_keypoints > 0 or c.aux_object_state > 0) and c.obs_mode == "rgbd" and not c.object_state:
            raise KStarError(
                "aux_keypoints / aux_object_state train with the simulator's object state, which this config "
                "does not read: use --config cpu-privileged (or --set object_state=true)"
            )
        if c.vit_keypoint_foreground and c.image_history > c.history:
            raise KStarError("vit_keypoint_foreground reads each frame's joints: set image_history <= history")
        if c.aux_target_keypoints > 0 and c.vit_keypoints < 2 * c.chunk:
            raise KStarError(f"aux_target_keypoints ties {2 * c.chunk} keypoints: add --set vit_keypoints=32")
        self.aux_keypoints = 0  # objects whose position supervises a keypoint (aux_keypoints > 0)
        if c.aux_keypoints > 0 and self.object_dim > 0:
            if not c.vit_keypoints:
                raise KStarError("aux_keypoints supervises the keypoint readout: add --set vit_keypoints=32")
            if self.object_dim % 7:
                raise KStarError(f"aux_keypoints needs an object state of 7-D poses, this store has {self.object_dim}")
            self.aux_keypoints = min(c.vit_keypoints, self.object_dim // 7)
        self.aux_head = None
        if c.aux_object_state > 0 and self.object_dim > 0:
            self.aux_head = nn.Sequential(
                nn.Linear(c.backbone_dim, c.backbone_dim), nn.Mish(), nn.Linear(c.backbone_dim, self.object_dim)
            )

    # ------------------------------------------------------------------ conditioning C = [H_B, H_G, H_R]
    def condition(
        self, batch: dict, text: torch.Tensor, augment: bool | None = None
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """C from a raw batch (normalised here) and the regularizer's joints (normalised, radians);
        ``augment`` (default: in training mode) applies the image shift and the state noise."""
        augment = self.training if augment is None else augment
        batch = self.processor(batch, noise=self.config.state_noise if augment else 0.0)
        if self.config.obs_mode == "rgbd":
            rgb, points = batch["rgb"], batch["points"]
            if augment and self.config.augment_shift:
                rgb, points = random_shift(rgb, points, self.config.augment_shift)
            foreground = (
                self._foreground(points, batch["joint_history"]) if self.config.vit_keypoint_foreground else None
            )
            h_b = self.backbone(rgb, points, text, batch["state"], foreground)
        else:
            h_b = self.backbone(batch["state"], text)
        parts = [h_b]
        if self.config.use_graph:
            h_g = self.graph(batch["joint_history"])  # [B, T*J, gcn_hidden]
            parts.append(self.graph_proj(h_g.flatten(1)))
        joints_norm = joints = None
        if self.config.use_regularizer:
            joints_norm, joints, h_r = self.regularizer(torch.cat(parts, dim=-1), self.normalizer)
            parts.append(h_r)
        return torch.cat(parts, dim=-1), joints_norm, joints

    @torch.no_grad()
    def _foreground(self, points: torch.Tensor, joint_history: torch.Tensor) -> torch.Tensor:
        """``[B, V, h, w]`` foreground at the keypoint maps' size from the normalised ``points [B, V, 3, H, W]``
        (back to world metres) and the joints at each view's frame (``joint_history [B, n+1, J]`` radians:
        the views of image-history frame f use the joints of the same decision point)."""
        size = self.backbone.keypoint_map_size
        stride = max(1, points.shape[-1] // size)
        world = self.normalizer.unpositions(points[..., ::stride, ::stride].movedim(2, -1)).movedim(-1, 2)
        b, v = points.shape[:2]
        frames = self.config.image_history + 1
        per_view = joint_history[:, -frames:].repeat_interleave(v // frames, dim=1)  # [B, V, J]
        masks = foreground_mask(world.flatten(0, 1).unsqueeze(1), per_view.flatten(0, 1), self.robot)
        return masks.reshape(b, v, *masks.shape[-2:])

    def _target_action(self, batch: dict) -> torch.Tensor:
        grip = batch["target_gripper"].unsqueeze(-1) * 2 - 1
        a0 = torch.cat([batch["target_pos"], batch["target_rot6d"], grip], dim=-1)  # [B, m, 2, 10]
        return a0.flatten(1)

    def forward(self, batch: dict, text: torch.Tensor, distill: tuple | None = None) -> dict[str, torch.Tensor]:
        """The training losses (so that DDP wrappers see a forward call); see :meth:`loss`."""
        return self.loss(batch, text, distill)

    def loss(self, batch: dict, text: torch.Tensor, distill: tuple | None = None) -> dict[str, torch.Tensor]:
        """``lam * L_EE + (1 - lam) * L_joint`` (paper Eq. 9); L_EE alone without the regularizer.

        ``distill = (noise, target)`` (from :class:`~kstar.policy.distill.Distiller`) replaces the
        denoising loss by the distillation loss: the student's ``denoising_steps``-step sample from
        ``noise`` (unrolled, with gradients) regressed onto the teacher's sample from the same noise.
        """
        cond, joints_norm, _ = self.condition(batch, text)
        a0 = self._target_action(batch)
        if distill is None:
            noisy, t, target = self.head.training_pair(a0)
            loss_ee = nn.functional.mse_loss(self.denoiser(noisy, t, cond), target)
        else:
            noise, target = distill
            sampled = self.head.unrolled(self.denoiser, cond, noise, self.config.denoising_steps)
            loss_ee = nn.functional.mse_loss(sampled, target)
        out = {"loss_ee": loss_ee}
        if joints_norm is not None:
            loss_joint = nn.functional.mse_loss(joints_norm, batch["target_joints"])
            out["loss_joint"] = loss_joint
            out["loss"] = self.config.lam * loss_ee + (1 - self.config.lam) * loss_joint
        else:
            out["loss_joint"] = torch.zeros((), device=a0.device)
            out["loss"] = loss_ee
        if self.aux_head is not None:
            objects = self.normalizer.state(batch["state"].float())[:, -self.object_dim :]  # standardised
            h_b = cond[:, : self.config.backbone_dim]
            out["loss_aux"] = nn.functional.mse_loss(self.aux_head(h_b), objects)
            out["loss"] = out["loss"] + self.config.aux_object_state * out["loss_aux"]
        if self.aux_keypoints:
            out["loss_keypoints"] = self._keypoint_loss(batch["state"].float())
            out["loss"] = out["loss"] + self.config.aux_keypoints * out["loss_keypoints"]
        if self.config.aux_target_keypoints > 0 and self.config.obs_mode == "rgbd":
            out["loss_target_keypoints"] = self._target_keypoint_loss(batch["target_pos"])
            out["loss"] = out["loss"] + self.config.aux_target_keypoints * out["loss_target_keypoints"]
        return out

    def _target_keypoint_loss(self, target_pos: torch.Tensor) -> torch.Tensor:
        """``aux_target_keypoints``: keypoints ``0 .. 2m-1`` of every view regressed onto the chunk's target
        tool positions (``target_pos [B, m, 2, 3]``, normalised as the point maps are). The targets are the
        recorded actions, so the label is one a robot has: the readout is drawn to where the grippers act."""
        targets = target_pos.flatten(1, 2)  # [B, 2m, 3]
        kp = self.backbone.last_keypoints[:, :, : targets.shape[1], :3]  # [B, V, 2m, 3]
        return nn.functional.mse_loss(kp, targets.unsqueeze(1).expand_as(kp))

    def _keypoint_loss(self, state: torch.Tensor) -> torch.Tensor:
        """``aux_keypoints``: keypoint j of every view regressed onto object j's position, both normalised
        as the point maps are (so the keypoint's attention is drawn toward the pixels whose XYZ is the
        object's). Object j is the state's j-th 7-D pose after the proprioception; a label, never an input."""
        kp = self.backbone.last_keypoints[:, :, : self.aux_keypoints, :3]  # [B, V, J, 3]
        objects = state[:, -self.object_dim :].reshape(len(state), -1, 7)[:, : self.aux_keypoints, :3]
        return nn.functional.mse_loss(kp, self.normalizer.positions(objects).unsqueeze(1).expand_as(kp))

    @torch.no_grad()
    def sample_action(
        self, batch: dict, text: torch.Tensor, steps: int | None = None, generator=None, noise=None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The raw action vector ``[B, action_dim]`` (unclamped) and the regularizer's joints (or None)."""
        cond, _, joints = self.condition(batch, text)
        steps = steps or self.config.denoising_steps
        x = self.head.sample(self.denoiser, cond, self.action_dim, steps, generator, noise)
        return x, joints

    @torch.inference_mode()  # evaluation only: no autograd bookkeeping (about 0.5 ms a decision)
    def predict_action(
        self, batch: dict, text: torch.Tensor, steps: int | None = None, generator: torch.Generator | None = None
    ) -> dict:
        x, joints = self.sample_action(batch, text, steps, generator)
        b = x.shape[0]
        a = x.clamp(-1, 1).reshape(b, self.config.chunk, 2, ACTION_PER_ARM)
        rot = rot6d_to_matrix(a[..., 3:9])
        return {
            "pos": self.normalizer.unpositions(a[..., :3]),
            "quat": torch.as_tensor(matrix_to_quat(rot.double().cpu().numpy()), dtype=torch.float32),
            "rot6d": matrix_to_rot6d(rot),
            "gripper_open": a[..., 9] > 0,
            "joints": joints,
        }


# KStar Diffuser and the paper's two ablations (Sec. 4.3) are one model with its two switches
for _name, _graph, _regularizer, _what in (
    ("kstar", True, True, "KStar Diffuser: spatial-temporal graph + kinematics regularizer"),
    ("st-only", True, False, "the ST-only ablation: the graph without the regularizer"),
    ("dp-ee", False, False, "DP-EE: a diffusion policy over next-best end-effector poses"),
):
    register_policy(
        PolicySpec(
            name=_name,
            model=KStarPolicy,
            dataset=KeyframeDataset,
            agent=KeyframeAgent,
            switches={"use_graph": _graph, "use_regularizer": _regularizer, "action_space": "keyframe_pose"},
            description=_what,
        )
    )
