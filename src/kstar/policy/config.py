"""Policy configuration: one dataclass for KStar Diffuser, its ablations and the DP-EE baseline.

The switches (paper Sec. 4.3): ``use_graph`` (the spatial-temporal graph + GCN) and
``use_regularizer`` (the kinematics regularizer). Both on: KStar Diffuser; graph only: the paper's
ST-only ablation; both off: DP-EE (a diffusion policy over next-best end-effector poses). ``dp-j`` is
the DP-J baseline (:mod:`kstar.policy.dp_joint`): ``action_space="joint_trajectory"``, a diffusion
policy over dense joint positions with observation horizon ``obs_horizon`` (2), prediction horizon
``pred_horizon`` (16) and ``action_horizon`` (8) executed steps, as in Chi et al.
The config also declares what the data must serve (:meth:`PolicyConfig.data_spec`): history ``n``,
chunk ``m``, observation mode, cameras and image size.

Presets: ``paper`` (the paper's sizes, for a GPU), ``cpu`` (images, small enough for this machine),
``lowdim`` (object state + proprioception instead of images; graph, regularizer and head unchanged).
``paper`` and ``cpu`` learn only from what a robot records (RGB-D with calibration, its own joints,
grippers and FK tool poses, its description, the instruction and the actions): ``object_state`` is off,
so neither the input nor any loss holds the simulator's object poses, and a store without them (a real
robot's, an import) trains as well. ``cpu-privileged`` is the tables-v1 image recipe, which trains with
the simulator's object poses as labels (``aux_keypoints``, ``aux_object_state``); its rows say so.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

from kstar.data.spec import DataSpec
from kstar.exceptions import KStarError
from kstar.policy.registry import policy_spec
from kstar.scene import CAMERA_NAMES, IMAGE_SIZE

#: config keys of earlier versions that no longer change anything (``workers``: image batches now come
#: from the in-process frame cache, not DataLoader workers); dropped when an old config.json is read
RETIRED_KEYS = ("workers",)


@dataclass(frozen=True)
class PolicyConfig:
    policy: str = "kstar"
    use_graph: bool = True
    use_regularizer: bool = True
    lam: float = 0.9  # L = lam * L_EE + (1 - lam) * L_joint (paper Eq. 9)
    history: int = 2  # n previous decision points in the graph (T = n + 1)
    chunk: int = 2  # m next keyframes predicted
    # keyframe recipe (defaults since session 8, docs/results/sampling.md; 0 / False / False = the paper's
    # PerAct2 keyframes with every step between them a sample)
    keyframe_merge: float = 0.01  # > 0: merge keyframes whose tool tips moved less than this (m) into the next
    keyframe_samples: bool = True  # train only on the observations at step 0 and at the keyframes, where the
    # closed loop asks (False also samples every step between keyframes, whose targets lie just ahead)
    keyframe_merge_start: bool = True  # with keyframe_merge > 0: also drop the leading keyframes whose tool tips
    # are within keyframe_merge of step 0's (the arms settling after reset: every Panda demo stops at step 2)
    action_space: str = "keyframe_pose"  # "keyframe_pose" (KStar, ablations, DP-EE) or "joint_trajectory" (DP-J)
    obs_horizon: int = 2  # DP-J: observed control steps To
    pred_horizon: int = 16  # DP-J: predicted control steps Tp
    action_horizon: int = 8  # DP-J: executed control steps Ta per decision
    obs_mode: str = "lowdim"  # "lowdim" or "rgbd"
    cameras: tuple[str, ...] = CAMERA_NAMES
    image_size: int = IMAGE_SIZE
    image_history: int = 0  # rgbd: images also at this many previous keyframes ("we attach the n historical
    # observation images", Sec. 3.2); each one adds a full set of ViT tokens
    point_clip: float = 0.0  # rgbd: clamp the normalised point maps to [-point_clip, point_clip] (0 = off, as every
    # run before session 9; the image presets use 2: gym-aloha's background is at its 83 m far plane)
    proprioception: bool = True  # rgbd: the backbone also reads joints, grippers and tool poses (never objects)
    augment_shift: int = 4  # rgbd training: random shift of each image by up to this many pixels (0 = off)
    state_noise: float = 0.0  # training: Gaussian noise on the standardised state and joint history (in stds)
    object_state: bool = False  # the state vector carries the simulator's object state: an input under lowdim,
    # a training label under rgbd (aux_*); a robot records none, so paper and cpu leave it off
    aux_object_state: float = 0.0  # rgbd training: weight of an auxiliary loss regressing the (standardised)
    # object state from H_B; the state is a label, never an input (privileged supervision; not in the paper)
    aux_keypoints: float = 0.0  # rgbd training with vit_keypoints: weight of a loss pulling keypoint j of every
    # view onto object j's position (normalised as the point maps are); a label only, like aux_object_state
    aux_target_keypoints: float = 0.0  # rgbd training with vit_keypoints: weight of a loss pulling keypoints
    # 0 .. 2m-1 of every view onto the chunk's target tool positions (m keyframes x 2 arms), read from the
    # recorded actions: a robot-recorded label that draws the readout to where the grippers will act
    # vision (ViT from scratch over RGB + XYZ, paper appendix B.1)
    patch: int = 16
    vit_hidden: int = 64
    vit_layers: int = 6
    vit_heads: int = 8
    vit_mlp: int = 64
    vit_dropout: float = 0.1  # appendix B.1, Table 7: on the hidden states (residual branches, MLP)
    vit_attention_dropout: float = 0.0  # on the attention weights (ViT's attention_probs_dropout_prob); 0.1 costs
    # a quarter of the cpu config's training step (0.49 -> 0.62 s at batch 32 on two cores)
    vit_activation: str = "leaky_relu"  # appendix B.1 ("lrelu"); or "relu", "gelu"
    vit_keypoints: int = 0  # > 0: also read each view out as this many spatial-softmax keypoints in world XYZ
    # and image coordinates (kstar.policy.backbone; not in the paper, which does not say how it pools)
    vit_keypoint_pixels: bool = False  # with vit_keypoints: the keypoints' attention also sees the pixels
    vit_keypoint_stride: int = 0  # with vit_keypoint_pixels: keypoint maps at 1/stride of the image (1 = every
    # pixel, XYZ read per pixel); 0 = at the FiLM map's resolution (session 8's cells)
    vit_keypoint_foreground: int = 0  # with vit_keypoints: the last this many keypoints of every view attend
    # only to the foreground, pixels neither robot (by FK) nor table nor outside the workspace
    # (kstar.policy.foreground): a label-free object readout
    vit_keypoint_temperature: float = 1.0  # the spatial softmax's initial temperature (learned from there)
    vit_keypoint_norm: bool = False  # standardise the keypoint features by batch normalisation (running
    # statistics at inference) before H_B's output layer: a small object moves a diffuse keypoint's mean XYZ by
    # ~1e-3 of the point maps' scale, too little for the head to read (docs/results/benchmark_rgbd, session 10)
    film_layers: int = 3
    backbone_dim: int = 256  # H_B width
    lowdim_hidden: int = 256
    # graph (appendix B.2)
    gcn_hidden: int = 128
    gcn_layers: int = 4
    temporal: str = "all_pairs"
    # generative head (Sec. 3.4): "ddpm" (DDPM training, DDIM sampling) or "flow" (rectified flow, Euler)
    head: str = "ddpm"
    train_timesteps: int = 100
    inference_steps: int = 2  # DDIM; with the keyframe recipe 2 steps are within 2 points of 10 on the four
    # tasks of docs/results/sampling.md (1 step loses 5-10 points on ALOHA; without the recipe it lost half)
    head_hidden: int = 512
    head_layers: int = 3
    # distillation (kstar.policy.distill): train this config's inference_steps-step sampler to reproduce
    # the run at distill_teacher sampled with distill_teacher_steps steps; "" = ordinary training
    distill_teacher: str = ""
    distill_teacher_steps: int = 10
    # text
    text_encoder: str = "auto"  # "clip" when local weights exist, else "minilm"
    text_dim: int = 384
    # optimisation (appendix B.3)
    lr: float = 2e-4
    weight_decay: float = 1e-6
    warmup_steps: int = 5000
    lr_schedule: str = "cosine"  # "cosine" (paper) or "constant" after the warm-up
    steps: int = 150_000
    batch_size: int = 64
    ema_decay: float = 0.999
    checkpoint_every: int = 5000
    # data
    robot: str = "panda_pair"
    tasks: tuple[str, ...] = ()
    extra: dict = field(default_factory=dict)

    def data_spec(self) -> DataSpec:
        return DataSpec(
            history=self.history,
            chunk=self.chunk,
            obs_mode=self.obs_mode,
            cameras=tuple(self.cameras) if self.obs_mode == "rgbd" else (),
            image_size=self.image_size,
            action_space=self.action_space,
            obs_horizon=self.obs_horizon,
            pred_horizon=self.pred_horizon,
            image_history=self.image_history if self.action_space == "keyframe_pose" else 0,
            keyframe_merge=self.keyframe_merge,
            keyframe_samples=self.keyframe_samples,
            keyframe_merge_start=self.keyframe_merge_start,
            object_state=self.object_state,
        )

    def to_dict(self) -> dict:
        return asdict(self)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1))

    @classmethod
    def from_dict(cls, raw: dict) -> PolicyConfig:
        known = {f.name for f in fields(cls)}
        raw = {k: v for k, v in raw.items() if k not in RETIRED_KEYS}
        unknown = set(raw) - known
        if unknown:
            raise KStarError(f"unknown policy config keys: {', '.join(sorted(unknown))}")
        raw = {k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()}
        # configs written before the field existed: every state vector then held the object state
        raw.setdefault("object_state", True)
        return cls(**raw)

    @classmethod
    def load(cls, path: str | Path) -> PolicyConfig:
        return cls.from_dict(json.loads(Path(path).read_text()))


def _with_policy(cfg: PolicyConfig, policy: str) -> PolicyConfig:
    """The config with the switches the policy registered (:mod:`kstar.policy.registry`)."""
    return replace(cfg, policy=policy, **policy_spec(policy).switches)


PRESETS = {
    "paper": PolicyConfig(obs_mode="rgbd", image_size=256, image_history=2, point_clip=2.0),
    # three 96 px views, a 4-layer ViT, 32 spatial-softmax keypoints per view that also see the pixels,
    # batch-normalised, 10 DDIM steps; only what a robot records (docs/results/search)
    "cpu": PolicyConfig(
        obs_mode="rgbd",
        cameras=("front", "wrist_left", "wrist_right"),
        image_size=96,
        point_clip=2.0,
        vit_layers=4,
        vit_attention_dropout=0.1,
        vit_keypoints=32,
        vit_keypoint_pixels=True,
        vit_keypoint_norm=True,
        vit_keypoint_temperature=0.1,
        backbone_dim=128,
        head_hidden=256,
        inference_steps=10,
        lr=5e-4,
        steps=2000,
        warmup_steps=200,
        batch_size=32,
        checkpoint_every=500,
    ),
    # tables v1's image recipe (docs/results/benchmark_rgbd, "S10 long"): the cpu network with keypoint 0
    # of every view supervised by the simulator's object positions and the object-state head (privileged labels)
    "cpu-privileged": None,
    "lowdim": PolicyConfig(
        obs_mode="lowdim",
        object_state=True,
        steps=4000,
        warmup_steps=500,
        batch_size=64,
        checkpoint_every=1000,
        lr=1e-3,
        head_hidden=512,
        ema_decay=0.995,
    ),
}
PRESETS["cpu-privileged"] = replace(PRESETS["cpu"], object_state=True, aux_keypoints=1.0, aux_object_state=0.5)


def preset(name: str, policy: str = "kstar", **overrides) -> PolicyConfig:
    """A named configuration with the policy's switches applied (and any field overridden)."""
    if name not in PRESETS:
        raise KStarError(f"unknown config {name!r}; configs: {', '.join(PRESETS)}")
    return replace(_with_policy(PRESETS[name], policy), **overrides)


def parse_overrides(items: list[str] | None) -> dict:
    """``["augment_shift=0", "cameras=front,wrist_left"]`` -> typed :class:`PolicyConfig` fields."""
    types = {f.name: f.default for f in fields(PolicyConfig) if f.name not in ("extra", "tasks", "robot", "policy")}
    out: dict = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or key not in types:
            raise KStarError(f"--set {item!r}: give FIELD=VALUE with a config field ({', '.join(sorted(types))})")
        default = types[key]
        try:
            if isinstance(default, bool):
                if value.lower() not in ("1", "0", "true", "false", "yes", "no", "on", "off"):
                    raise ValueError(value)
                out[key] = value.lower() in ("1", "true", "yes", "on")
            elif isinstance(default, tuple):
                out[key] = tuple(v for v in value.split(",") if v)
            else:
                out[key] = type(default)(value)
        except ValueError:
            raise KStarError(f"--set {item!r}: {value!r} is not a valid {type(default).__name__}") from None
    return out
