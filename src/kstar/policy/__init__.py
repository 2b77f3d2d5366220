"""KStar Diffuser: configuration, model parts, the policies (registered by name), checkpoints.

Importing this package is cheap (configs and the registry; no torch): the models, the loader and the
other heavy parts load on first use (``kstar.policy.KStarPolicy``, :func:`load_policy`, ...), and the
registry imports every module of the package at its first lookup, so each registers its policies
(:mod:`kstar.policy.registry`): a new policy is a new module here. The CLI answers ``--help`` and its
errors without loading torch.
"""

from __future__ import annotations

import importlib

from kstar.policy.config import PRESETS, PolicyConfig, preset
from kstar.policy.registry import PolicySpec, policy_names, policy_spec, register_policy, spec_for

__all__ = [
    "PRESETS",
    "JointTrajectoryPolicy",
    "KStarPolicy",
    "LoadedPolicy",
    "PolicyConfig",
    "PolicySpec",
    "build_model",
    "load_policy",
    "make_dataset",
    "policy_names",
    "policy_spec",
    "preset",
    "register_policy",
    "spec_for",
]

#: the heavy names, loaded from their modules on first use
_LAZY = {
    "KStarPolicy": "kstar.policy.kstar",
    "JointTrajectoryPolicy": "kstar.policy.dp_joint",
    "TextEncoder": "kstar.policy.text",
    "LoadedPolicy": "kstar.policy.loading",
    "build_model": "kstar.policy.loading",
    "load_policy": "kstar.policy.loading",
    "make_dataset": "kstar.policy.loading",
}


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
