"""The policy registry: a policy is a name, the config switches it sets, and its three parts.

A policy module registers a :class:`PolicySpec` at import: the :class:`~kstar.policy.config.PolicyConfig`
fields it sets (the paper's switches: graph, regularizer, action space), the model class, the dataset
class that serves its training samples, and its agent: what answers ``select_action`` for a loaded
checkpoint in the one episode loop (:func:`kstar.rollout.rollout`; the loop, not the policy, executes
the action with its action space's executor). ``kstar train``, ``kstar eval`` and ``kstar benchmark``
look policies up here by name; the first lookup imports every module of :mod:`kstar.policy`, so a new
policy is one new module there (see `docs/extending.md`). The built-in ones:
``kstar``, ``st-only`` and ``dp-ee`` (:mod:`kstar.policy.kstar`) and ``dp-j`` (:mod:`kstar.policy.dp_joint`).
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from kstar.exceptions import KStarError

#: the order in which help texts and reports list the built-in policies
BUILTIN_ORDER = ("kstar", "dp-ee", "st-only", "dp-j")


@dataclass(frozen=True)
class PolicySpec:
    name: str
    model: Callable  # (config, robot, normalizer, state_dim, text_dim) -> nn.Module with loss / predict_action
    dataset: Callable  # (stores, data_spec, robot, episodes=, normalizer=) -> a dataset serving its samples
    agent: Callable  # (loaded_policy) -> an agent of kstar.rollout: action_space, reset, select_action
    switches: Mapping[str, object] = field(default_factory=dict)  # PolicyConfig fields this policy sets
    description: str = ""


_POLICIES: dict[str, PolicySpec] = {}


def register_policy(spec: PolicySpec) -> PolicySpec:
    """Make ``spec`` known by its name (called by each policy module at import)."""
    old = _POLICIES.get(spec.name, spec)
    if _origin(old) != _origin(spec):  # the same parts again (a module reloaded) replace themselves
        raise KStarError(f"policy {spec.name!r} is registered twice, with other parts")
    _POLICIES[spec.name] = spec
    return spec


def _origin(spec: PolicySpec) -> tuple:
    parts = (spec.model, spec.dataset, spec.agent)
    return tuple(f"{getattr(p, '__module__', '')}.{getattr(p, '__qualname__', p)}" for p in parts), dict(spec.switches)


_LOADED: list[bool] = []


def _load_policy_modules() -> None:
    """Import every module of :mod:`kstar.policy` once (each registers its policies at import)."""
    if _LOADED:
        return
    _LOADED.append(True)
    try:
        package = importlib.import_module("kstar.policy")
        for module in pkgutil.iter_modules(package.__path__):
            importlib.import_module(f"kstar.policy.{module.name}")
    except BaseException:
        _LOADED.clear()  # a failed import is retried (and reported) at the next lookup
        raise


def policy_names() -> tuple[str, ...]:
    """Every registered policy: the built-in ones in their usual order, then any others."""
    _load_policy_modules()
    return tuple(n for n in BUILTIN_ORDER if n in _POLICIES) + tuple(sorted(set(_POLICIES) - set(BUILTIN_ORDER)))


def policy_spec(name: str) -> PolicySpec:
    _load_policy_modules()
    if name not in _POLICIES:
        raise KStarError(f"unknown policy {name!r}; policies: {', '.join(policy_names())}")
    return _POLICIES[name]


def spec_for(config) -> PolicySpec:
    """The registered parts of ``config.policy``, refusing a config whose action space is not the policy's."""
    spec = policy_spec(config.policy)
    want = spec.switches.get("action_space", config.action_space)
    if config.action_space != want:
        raise KStarError(
            f"policy {config.policy!r} acts in {want!r}, the config says action_space={config.action_space!r}; "
            "pick the policy with --policy instead of setting action_space"
        )
    return spec
