"""The built-in robots: ``panda_pair`` (the simulated benchmark) and ``aloha`` (the paper's real robot).

- ``panda_pair``: two Franka Pandas from the URDF robosuite ships
  (``bullet_data/panda_description/urdf/panda_arm_hand.urdf``), chain ``panda_link0`` ->
  ``panda_link7``, with the fixed transform from ``link7`` to robosuite's ``grip_site`` appended as
  the tool tip (the URDF's own ``panda_hand`` differs from robosuite's gripper by 0.5 mm). Bases as
  in :mod:`kstar.scene`.
- ``aloha``: the two 6-DoF ViperX 300s arms of gym-aloha's MJCF (``bimanual_viperx_transfer_cube.xml``),
  chains ``vx300s_<side>`` -> ``vx300s_<side>/gripper_link``, bases where that scene puts them, in
  gym-aloha's world frame. gym-aloha marks no end-effector site; kstar's tool tip is the centre of
  the two finger pads' bounding boxes in the ``gripper_link`` frame, read from the same MJCF, with
  kstar's tool axes (:mod:`kstar.sim.poses`: z = approach = ``gripper_link`` x, x = finger closing =
  ``gripper_link`` y).
"""

from __future__ import annotations

import importlib.util
from functools import cache
from pathlib import Path

import mujoco
import numpy as np

from kstar import scene
from kstar.exceptions import RobotDescriptionError
from kstar.robots.arm import ArmSpec
from kstar.robots.transforms import pose_matrix

#: link7 -> robosuite PandaGripper ``grip_site`` (measured from robosuite 1.5.2's MJCF; a test
#: re-measures it): 0.2035 m along link7's z, rotated about z by about -135 degrees.
PANDA_TOOL = pose_matrix((0.0, 0.0, 0.2035), (-0.382455858, 0.0, 0.0, 0.9239737641))

#: Rotation from a ViperX ``gripper_link`` to kstar's tool frame: columns are the tool's x (the
#: fingers' slide axis, link y), y (link z) and z (the approach axis, link x).
ALOHA_TOOL_ROT = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

#: ACT / gym-aloha's start pose of one ViperX arm.
ALOHA_START_ARM = np.array([0.0, -0.96, 1.16, 0.0, -0.3, 0.0])


def package_dir(package: str) -> Path:
    """Installed location of ``package`` without importing it (robosuite's import is slow and noisy)."""
    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        raise RobotDescriptionError(f"package {package!r} is not installed; run `make setup`")
    return Path(next(iter(spec.submodule_search_locations)))


def panda_urdf() -> Path:
    return package_dir("robosuite") / "models/assets/bullet_data/panda_description/urdf/panda_arm_hand.urdf"


def aloha_mjcf() -> Path:
    return package_dir("gym_aloha") / "assets/bimanual_viperx_transfer_cube.xml"


def panda_pair_arms() -> list[ArmSpec]:
    return [
        ArmSpec(
            name=side,
            file=panda_urdf(),
            root="panda_link0",
            end="panda_link7",
            base=pose_matrix(pos, quat),
            tool=PANDA_TOOL,
            expected_dof=7,
        )
        for side, (pos, quat) in zip(("left", "right"), scene.PANDA_PAIR_BASES, strict=True)
    ]


@cache
def aloha_frames() -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """(base pose, tool offset) per ViperX arm, read from gym-aloha's scene."""

    model = mujoco.MjModel.from_xml_path(str(aloha_mjcf()))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)

    def pose(body: str) -> np.ndarray:
        b = model.body(body).id
        out = np.eye(4)
        out[:3, :3] = data.xmat[b].reshape(3, 3)
        out[:3, 3] = data.xpos[b]
        return out

    frames = []
    for side in ("left", "right"):
        grip = pose(f"vx300s_{side}/gripper_link")
        centres = []
        for finger in ("left", "right"):
            g = model.geom(f"vx300s_{side}/10_{finger}_gripper_finger").id
            centre = data.geom_xpos[g] + data.geom_xmat[g].reshape(3, 3) @ model.geom_aabb[g][:3]
            centres.append(np.linalg.inv(grip) @ np.append(centre, 1.0))
        tool = np.eye(4)
        tool[:3, :3] = ALOHA_TOOL_ROT
        tool[:3, 3] = np.mean(centres, axis=0)[:3]
        frames.append((pose(f"vx300s_{side}"), tool))
    return tuple(frames)


def aloha_arms() -> list[ArmSpec]:
    return [
        ArmSpec(
            name=side,
            file=aloha_mjcf(),
            root=f"vx300s_{side}",
            end=f"vx300s_{side}/gripper_link",
            base=base,
            tool=tool,
            expected_dof=6,
        )
        for side, (base, tool) in zip(("left", "right"), aloha_frames(), strict=True)
    ]
