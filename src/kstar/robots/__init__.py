"""Bimanual robots: kinematic chains from URDF/MJCF, base poses, batched differentiable FK.

``load_robot(name)`` accepts a built-in name (:data:`ROBOT_NAMES`) or the path of a JSON/TOML
description file (see :mod:`kstar.robots.description`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kstar import scene
from kstar.exceptions import UnknownRobotError
from kstar.robots.arm import ArmSpec, build_chain
from kstar.robots.bimanual import BimanualRobot, RobotFK
from kstar.robots.builtin import ALOHA_START_ARM, aloha_arms, panda_pair_arms
from kstar.robots.description import DESCRIPTION_SUFFIXES, read_description

ROBOT_NAMES = ("panda_pair", "aloha")

__all__ = ["ROBOT_NAMES", "ArmSpec", "BimanualRobot", "RobotFK", "build_chain", "load_robot"]


def load_robot(name: str | Path) -> BimanualRobot:
    """The bimanual robot called ``name``, or described by the file ``name``."""
    if str(name) == "panda_pair":
        return BimanualRobot(
            "panda_pair",
            panda_pair_arms(),
            scene.PANDA_PAIR_BOUNDS,
            start_joints=np.tile(scene.PANDA_START_JOINTS, 2),
        )
    if str(name) == "aloha":
        return BimanualRobot("aloha", aloha_arms(), scene.ALOHA_BOUNDS, start_joints=np.tile(ALOHA_START_ARM, 2))
    path = Path(name)
    if path.suffix.lower() in DESCRIPTION_SUFFIXES:
        return BimanualRobot(**read_description(path))
    raise UnknownRobotError(str(name), list(ROBOT_NAMES))
