"""Bimanual robots: kinematic chains from URDF/MJCF, base poses, batched differentiable FK.

``load_robot(name)`` accepts a registered name (the built-in :data:`ROBOT_NAMES`, or one added with
:func:`register_robot`) or the path of a JSON/TOML description file (:mod:`kstar.robots.description`):
a new robot is one description file.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from kstar import scene
from kstar.exceptions import UnknownRobotError
from kstar.robots.arm import ArmSpec, build_chain
from kstar.robots.bimanual import BimanualRobot, RobotFK
from kstar.robots.builtin import ALOHA_START_ARM, aloha_arms, panda_pair_arms
from kstar.robots.description import DESCRIPTION_SUFFIXES, read_description


def _panda_pair() -> BimanualRobot:
    arms = panda_pair_arms()
    return BimanualRobot("panda_pair", arms, scene.PANDA_PAIR_BOUNDS, start_joints=np.tile(scene.PANDA_START_JOINTS, 2))


def _aloha() -> BimanualRobot:
    return BimanualRobot("aloha", aloha_arms(), scene.ALOHA_BOUNDS, start_joints=np.tile(ALOHA_START_ARM, 2))


#: the robot registry: name -> a function building it (:func:`register_robot` adds one)
_ROBOTS: dict[str, Callable[[], BimanualRobot]] = {"panda_pair": _panda_pair, "aloha": _aloha}
ROBOT_NAMES = tuple(_ROBOTS)

__all__ = ["ROBOT_NAMES", "ArmSpec", "BimanualRobot", "RobotFK", "build_chain", "load_robot", "register_robot"]


def register_robot(name: str, build: Callable[[], BimanualRobot]) -> None:
    """Make ``load_robot(name)`` build a robot with ``build()`` (e.g. ``lambda: load_robot("my_arms.toml")``)."""
    _ROBOTS[name] = build


def load_robot(name: str | Path) -> BimanualRobot:
    """The bimanual robot called ``name`` (registered), or described by the file ``name``."""
    if str(name) in _ROBOTS:
        return _ROBOTS[str(name)]()
    path = Path(name)
    if path.suffix.lower() in DESCRIPTION_SUFFIXES:
        return BimanualRobot(**read_description(path))
    raise UnknownRobotError(str(name), list(_ROBOTS))
