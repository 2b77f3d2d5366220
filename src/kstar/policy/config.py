"""Policy configuration: KStar Diffuser, its ablations and the baselines, in five parts.

A :class:`PolicyConfig` is its policy's name and text encoder plus five frozen parts of at most 25 fields:
:class:`GraphConfig` (graph and regularizer), :class:`VisionConfig` (the observation encoder),
:class:`HeadConfig` (``config.action_head``: the action and the generative head), :class:`TrainConfig`
(optimisation and auxiliary losses) and :class:`DataConfig` (robot, tasks, keyframe recipe).
Every field has one flat name (``config.vit_layers``, ``--set vit_layers=4``, a key of ``config.json``);
the two renamed since (:data:`RENAMED`: ``inference_steps`` is ``denoising_steps``, ``steps`` is
``train_steps``) are read under their old names from old configs and ``--set``.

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
from dataclasses import MISSING, asdict, dataclass, fields
from pathlib import Path

from kstar.data.spec import RECIPE_KEYFRAMES, DataSpec
from kstar.exceptions import KStarError
from kstar.policy.registry import policy_spec
from kstar.scene import CAMERA_NAMES, IMAGE_SIZE

#: config keys of earlier versions that no longer change anything (``workers``: image batches now come
#: from the in-process frame cache, not DataLoader workers); dropped when an old config.json is read
RETIRED_KEYS = ("workers",)


@dataclass(frozen=True)
class GraphConfig:
    """The spatial-temporal robot graph and the kinematics regularizer (paper Sec. 3.2-3.3, appendix B.2)."""

    use_graph: bool = True  # the graph + GCN (off: ST-only's complement, DP-EE)
    use_regularizer: bool = True  # the kinematics regularizer (off: ST-only, DP-EE)
    lam: float = 0.9  # L = lam * L_EE + (1 - lam) * L_joint (paper Eq. 9)
    history: int = 2  # n previous decision points in the graph (T = n + 1)
    gcn_hidden: int = 128
    gcn_layers: int = 4
    temporal: str = "all_pairs"


@dataclass(frozen=True)
class VisionConfig:
    """The observation encoder: a ViT from scratch over RGB + XYZ with FiLM by the instruction (Sec. 3.3,
    appendix B.1), its keypoint readout, or the low-dim MLP."""

    obs_mode: str = "lowdim"  # "lowdim" or "rgbd"
    cameras: tuple[str, ...] = CAMERA_NAMES
    image_size: int = IMAGE_SIZE
    image_history: int = 0  # rgbd: images also at this many previous keyframes ("we attach the n historical
    # observation images", Sec. 3.2); each one adds a full set of ViT tokens
    point_clip: float = 0.0  # rgbd: clamp the normalised point maps to [-point_clip, point_clip] (0 = off; the
    # image presets use 2: gym-aloha's background is at its 83 m far plane)
    proprioception: bool = True  # rgbd: the backbone also reads joints, grippers and tool poses (never objects)
    patch: int = 16
    vit_hidden: int = 64
    vit_layers: int = 6
    vit_heads: int = 8
    vit_mlp: int = 64
    vit_dropout: float = 0.1  # appendix B.1, Table 7: on the hidden states (residual branches, MLP)
    vit_attention_dropout: float = 0.0  # on the attention weights (ViT's attention_probs_dropout_prob)
    vit_activation: str = "leaky_relu"  # appendix B.1 ("lrelu"); or "relu", "gelu"
    vit_keypoints: int = 0  # > 0: also read each view out as this many spatial-softmax keypoints in world XYZ
    # and image coordinates (kstar.policy.backbone; not in the paper, which does not say how it pools)
    vit_keypoint_pixels: bool = False  # with vit_keypoints: the keypoints' attention also sees the pixels
    vit_keypoint_stride: int = 0  # with vit_keypoint_pixels: keypoint maps at 1/stride of the image (1 = every
    # pixel, XYZ read per pixel); 0 = at the FiLM map's resolution
    vit_keypoint_foreground: int = 0  # with vit_keypoints: the last this many keypoints of every view attend
    # only to the foreground, pixels neither robot (by FK) nor table nor outside the workspace
    # (kstar.policy.foreground): a label-free object readout
    vit_keypoint_temperature: float = 1.0  # the spatial softmax's initial temperature (learned from there)
    vit_keypoint_norm: bool = False  # standardise the keypoint features by batch normalisation before H_B's
    # output layer (a small object moves a diffuse keypoint's mean XYZ too little for the head to read)
    film_layers: int = 3
    backbone_dim: int = 256  # H_B width
    lowdim_hidden: int = 256


@dataclass(frozen=True)
class HeadConfig:
    """The action and the generative head over it (Sec. 3.4): next-best poses or DP-J's joint trajectory."""

    action_space: str = "keyframe_pose"  # "keyframe_pose" (KStar, ablations, DP-EE) or "joint_trajectory" (DP-J)
    chunk: int = 2  # m next keyframes predicted
    obs_horizon: int = 2  # DP-J: observed control steps To
    pred_horizon: int = 16  # DP-J: predicted control steps Tp
    action_horizon: int = 8  # DP-J: executed control steps Ta per decision
    head: str = "ddpm"  # "ddpm" (DDPM training, DDIM sampling) or "flow" (rectified flow, Euler)
    train_timesteps: int = 100
    denoising_steps: int = 2  # sampling steps per decision (DDIM or Euler); with the keyframe recipe 2 are
    # within 2 points of 10 on the four tasks of docs/results/sampling.md
    head_hidden: int = 512
    head_layers: int = 3
    # distillation (kstar.policy.distill): train this config's denoising_steps-step sampler to reproduce the
    # run at distill_teacher sampled with distill_teacher_steps steps; "" = ordinary training
    distill_teacher: str = ""
    distill_teacher_steps: int = 10


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation (appendix B.3), augmentation and the auxiliary losses."""

    lr: float = 2e-4
    weight_decay: float = 1e-6
    warmup_steps: int = 5000
    lr_schedule: str = "cosine"  # "cosine" (paper) or "constant" after the warm-up
    train_steps: int = 150_000
    batch_size: int = 64
    ema_decay: float = 0.999
    checkpoint_every: int = 5000
    augment_shift: int = 4  # rgbd: random shift of each image by up to this many pixels (0 = off)
    state_noise: float = 0.0  # Gaussian noise on the standardised state and joint history (in stds)
    aux_object_state: float = 0.0  # rgbd: weight of an auxiliary loss regressing the (standardised) object
    # state from H_B; a label, never an input (privileged supervision; not in the paper)
    aux_keypoints: float = 0.0  # rgbd with vit_keypoints: weight of a loss pulling keypoint j of every view
    # onto object j's position (normalised as the point maps are); a label only, like aux_object_state
    aux_target_keypoints: float = 0.0  # rgbd with vit_keypoints: weight of a loss pulling keypoints 0 .. 2m-1
    # of every view onto the chunk's target tool positions, read from the recorded actions (a robot's label)
    head_refit_steps: int = 0  # > 0: every checkpoint's denoiser is retrained from scratch for this many steps
    # on the frozen encoder's conditioning of the training samples (kstar.policy.refit; not in the paper)
    head_refit_batch: int = 64  # samples per head-refit step
    head_refit_augment: int = 0  # the refit also sees this many augmented copies of every sample's conditioning


@dataclass(frozen=True)
class DataConfig:
    """What the policy trains on: the robot, the tasks, the keyframe recipe, whether object state is read."""

    robot: str = "panda_pair"
    tasks: tuple[str, ...] = ()
    keyframe_merge: float = RECIPE_KEYFRAMES["keyframe_merge"]
    keyframe_samples: bool = RECIPE_KEYFRAMES["keyframe_samples"]
    keyframe_merge_start: bool = RECIPE_KEYFRAMES["keyframe_merge_start"]
    object_state: bool = False  # the state vector carries the simulator's object state: an input under lowdim,
    # a training label under rgbd (aux_*); a robot records none, so paper and cpu leave it off


#: the parts of a :class:`PolicyConfig`, each field reachable as ``config.FIELD`` too
GROUPS: dict[str, type] = {
    "graph": GraphConfig,
    "vision": VisionConfig,
    "action_head": HeadConfig,
    "train": TrainConfig,
    "data": DataConfig,
}
#: config keys renamed since (one name per concept): read from old config.json files and ``--set``
RENAMED = {"inference_steps": "denoising_steps", "steps": "train_steps"}
_OWN = ("policy", "text_encoder", "text_dim", "extra")
_DEFAULTS: dict[str, object] = {"policy": "kstar", "text_encoder": "auto", "text_dim": 384, "extra": {}}
_GROUP_OF = {f.name: g for g, cls in GROUPS.items() for f in fields(cls)}
assert not set(_GROUP_OF) & set(GROUPS), "a part's name must not be a field's"


class PolicyConfig:
    """A policy's configuration: its name, its text encoder, and five parts (:data:`GROUPS`). Built and
    replaced with flat field names (``PolicyConfig(obs_mode="rgbd", vit_layers=4)``,
    ``config.replace(lr=1e-3)``), read as ``config.vit_layers`` or ``config.vision.vit_layers``, saved as one
    flat JSON object (``config.json``). ``text_encoder``: "clip" when local weights exist, else "minilm"
    (``auto``); ``extra``: free-form notes kept with the config."""

    def __init__(self, policy: str = "kstar", text_encoder: str = "auto", text_dim: int = 384, extra=None, **kw):
        unknown = sorted(set(kw) - set(_GROUP_OF))
        if unknown:
            raise KStarError(f"unknown policy config keys: {', '.join(unknown)}")
        own = {"policy": policy, "text_encoder": text_encoder, "text_dim": text_dim, "extra": dict(extra or {})}
        for name, value in own.items():
            object.__setattr__(self, name, value)
        for group, cls in GROUPS.items():
            part = {f.name: kw[f.name] for f in fields(cls) if f.name in kw}
            object.__setattr__(self, group, cls(**part))

    def __getattr__(self, name: str):
        group = _GROUP_OF.get(name)
        part = self.__dict__.get(group) if group else None
        if part is None:
            raise AttributeError(f"PolicyConfig has no field {name!r}")
        return getattr(part, name)

    def __setattr__(self, name, value):
        raise AttributeError("PolicyConfig is immutable: use config.replace(FIELD=VALUE)")

    def __eq__(self, other) -> bool:
        return isinstance(other, PolicyConfig) and self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash(json.dumps(self.to_dict(), sort_keys=True, default=str))

    def __repr__(self) -> str:
        if "action_head" not in self.__dict__:  # a failed __init__ (shown in its traceback)
            return "PolicyConfig(<not built>)"
        defaults = field_defaults()
        changed = {k: v for k, v in self.to_dict().items() if v != defaults[k]}
        return f"PolicyConfig({', '.join(f'{k}={v!r}' for k, v in changed.items())})"

    def __reduce__(self):
        return (PolicyConfig.from_dict, (self.to_dict(),))

    def replace(self, **changes) -> PolicyConfig:
        """A copy with the given (flat) fields changed."""
        return PolicyConfig(**{**self.to_dict(), **changes})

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
        """Every field by its flat name (the format of ``config.json``)."""
        out = {name: getattr(self, name) for name in _OWN}
        out["extra"] = dict(out["extra"])
        for group in GROUPS:
            out.update(asdict(getattr(self, group)))
        return out

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1))

    @classmethod
    def from_dict(cls, raw: dict) -> PolicyConfig:
        """A config from ``config.json``'s flat object; keys of earlier versions are read (renamed ones under
        their new name, retired ones dropped)."""
        raw = {RENAMED.get(k, k): v for k, v in raw.items() if k not in RETIRED_KEYS}
        unknown = set(raw) - set(_DEFAULTS) - set(_GROUP_OF)
        if unknown:
            raise KStarError(f"unknown policy config keys: {', '.join(sorted(unknown))}")
        raw = {k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()}
        # configs written before the field existed: every state vector then held the object state
        raw.setdefault("object_state", True)
        return cls(**raw)

    @classmethod
    def load(cls, path: str | Path) -> PolicyConfig:
        return cls.from_dict(json.loads(Path(path).read_text()))


def field_defaults() -> dict[str, object]:
    """Every config field by its flat name, with its default."""
    out = dict(_DEFAULTS)
    for cls in GROUPS.values():
        out.update({f.name: f.default if f.default_factory is MISSING else f.default_factory() for f in fields(cls)})
    return out


def _with_policy(cfg: PolicyConfig, policy: str) -> PolicyConfig:
    """The config with the switches the policy registered (:mod:`kstar.policy.registry`)."""
    return cfg.replace(policy=policy, **policy_spec(policy).switches)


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
        denoising_steps=10,
        lr=5e-4,
        train_steps=2000,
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
        train_steps=4000,
        warmup_steps=500,
        batch_size=64,
        checkpoint_every=1000,
        lr=1e-3,
        head_hidden=512,
        ema_decay=0.995,
    ),
}
PRESETS["cpu-privileged"] = PRESETS["cpu"].replace(object_state=True, aux_keypoints=1.0, aux_object_state=0.5)


def preset(name: str, policy: str = "kstar", **overrides) -> PolicyConfig:
    """A named configuration with the policy's switches applied (and any field overridden)."""
    if name not in PRESETS:
        raise KStarError(f"unknown config {name!r}; configs: {', '.join(PRESETS)}")
    return _with_policy(PRESETS[name], policy).replace(**{RENAMED.get(k, k): v for k, v in overrides.items()})


def parse_overrides(items: list[str] | None) -> dict:
    """``["augment_shift=0", "cameras=front,wrist_left"]`` -> typed :class:`PolicyConfig` fields (a renamed
    field, :data:`RENAMED`, also by its old name)."""
    types = {k: v for k, v in field_defaults().items() if k not in ("extra", "tasks", "robot", "policy")}
    out: dict = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        key = key.strip().replace("-", "_")
        key = RENAMED.get(key, key)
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
