"""Loading a trained policy: the network a config describes, its dataset, an exported run."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from kstar.exceptions import CheckpointError
from kstar.policy.checkpoint import load_export
from kstar.policy.config import PolicyConfig
from kstar.policy.registry import spec_for
from kstar.policy.text import TextEncoder
from kstar.robots import load_robot

if TYPE_CHECKING:
    from kstar.policy.dp_joint import JointTrajectoryPolicy
    from kstar.policy.kstar import KStarPolicy


def build_model(config: PolicyConfig, robot, normalizer, state_dim: int, text_dim: int):
    """The policy network a config describes (the model its policy registered)."""
    return spec_for(config).model(config, robot, normalizer, state_dim, text_dim)


def make_dataset(config: PolicyConfig, stores, robot, episodes=None, normalizer=None):
    """The dataset serving what the config's policy trains on (its :meth:`PolicyConfig.data_spec`)."""
    spec = spec_for(config)
    return spec.dataset(stores, config.data_spec(), robot, episodes=episodes, normalizer=normalizer)


class LoadedPolicy:
    """A trained policy with what it needs at inference: robot, text features, normaliser."""

    def __init__(self, model: KStarPolicy | JointTrajectoryPolicy, info: dict, text):
        self.model = model.eval()
        self.info = info
        self.text = text
        self.config = model.config
        self.normalizer = model.normalizer
        self.robot = model.robot

    @property
    def tasks(self) -> list[str]:
        return list(self.info.get("tasks", []))


def load_policy(run: str | Path, denoising_steps: int | None = None) -> LoadedPolicy:
    """The exported policy of a run; ``denoising_steps`` overrides the config's ``denoising_steps``."""

    weights, config, normalizer, info = load_export(run)
    if denoising_steps is not None:
        if not 1 <= denoising_steps <= config.train_timesteps:
            raise CheckpointError(f"denoising steps must be within 1..{config.train_timesteps}, got {denoising_steps}")
        config = config.replace(denoising_steps=int(denoising_steps))
    robot = load_robot(config.robot)
    text = TextEncoder(config.text_encoder)
    if text.dim != info.get("text_dim"):
        raise CheckpointError(
            f"{run} was trained with {info.get('text_dim')}-d text features, this machine gives {text.dim}"
        )
    model = build_model(config, robot, normalizer, int(info["state_dim"]), text.dim)
    missing, unexpected = model.load_state_dict(weights, strict=False)
    if missing or unexpected:
        raise CheckpointError(
            f"{run}: weights do not match the config (missing {missing[:3]}, unexpected {unexpected[:3]})"
        )
    return LoadedPolicy(model, info, text)
