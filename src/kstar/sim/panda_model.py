"""The two robosuite Pandas (arm + PandaGripper MJCF) placed as kstar's scene places them.

This is the simulator's own description of the ``panda_pair`` robot: robosuite's Panda MJCF (not
the URDF that :mod:`kstar.robots` reads), with the arms' ``link0`` at :data:`kstar.scene.PANDA_PAIR_BASES`.
Robot ``i`` has MuJoCo names prefixed ``robot{i}_`` (arm) and ``gripper{i}_`` (gripper); ``0`` is left.
"""

from __future__ import annotations

import numpy as np

from kstar import scene
from kstar.robots.transforms import quat_to_matrix
from kstar.sim.robosuite_import import import_robosuite

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
GRIP_SITE = "grip_site"


def euler_xyz(quat_wxyz) -> np.ndarray:
    """Static-axes xyz Euler angles of a quaternion, as robosuite's ``set_base_ori`` takes them."""
    r = quat_to_matrix(quat_wxyz)
    return np.array([np.arctan2(r[2, 1], r[2, 2]), -np.arcsin(np.clip(r[2, 0], -1, 1)), np.arctan2(r[1, 0], r[0, 0])])


def panda_robot_models() -> list:
    """robosuite ``Panda`` models with grippers, bases at the scene's poses (left, right)."""
    import_robosuite()
    # robosuite, for the Panda tasks only (slow to import)
    from robosuite.models.grippers import gripper_factory
    from robosuite.models.robots import Panda

    robots = []
    for i, (pos, quat) in enumerate(scene.PANDA_PAIR_BASES):
        robot = Panda(idn=i)
        robot.add_gripper(gripper_factory("PandaGripper", idn=str(i)))
        robot.set_base_xpos(list(pos))
        robot.set_base_ori(euler_xyz(quat))
        robots.append(robot)
    return robots


def panda_pair_mujoco_model():
    """A bare MuJoCo model (no table, no objects) of the two Pandas, for kinematics checks."""
    import_robosuite()
    from robosuite.models import MujocoWorldBase  # robosuite, for the Panda tasks only (slow to import)

    world = MujocoWorldBase()
    for robot in panda_robot_models():
        world.merge(robot)
    return world.get_model(mode="mujoco")
