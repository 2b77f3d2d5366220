"""One arm of a bimanual robot: a serial kinematic chain, its base pose and its tool tip.

An :class:`ArmSpec` names a URDF or MJCF file, the chain's root and end links, the pose of the root
in the world and the fixed transform from the end link to the tool tip (the point between the
fingers that the simulator's end-effector site marks). :func:`build_chain` turns it into a
``pytorch_kinematics.SerialChain`` and checks it against what the spec expects.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytorch_kinematics as pk

from kstar.exceptions import JointMismatchError, RobotDescriptionError


@dataclass(frozen=True)
class ArmSpec:
    """Where one arm's kinematics come from.

    ``file`` is a URDF (``.urdf``) or MJCF (``.xml``) file. For URDF, ``root`` and ``end`` are link
    names; for MJCF they are body names (``root`` defaults to the first body under the world).
    ``base`` is the world pose of ``root`` and ``tool`` the pose of the tool tip in the ``end``
    frame, both 4x4. ``expected_joints`` (names) or ``expected_dof`` (a count), when given, must
    match the chain's movable joints.
    """

    name: str
    file: Path
    end: str
    root: str = ""
    base: np.ndarray = field(default_factory=lambda: np.eye(4))
    tool: np.ndarray = field(default_factory=lambda: np.eye(4))
    expected_joints: tuple[str, ...] | None = None
    expected_dof: int | None = None

    @property
    def format(self) -> str:
        return "urdf" if self.file.suffix.lower() == ".urdf" else "mjcf"


def _mjcf_assets(path: Path) -> dict[str, bytes]:
    """Every file beside an MJCF file (includes, meshes), as MuJoCo's asset dict wants them."""
    return {p.name: p.read_bytes() for p in path.parent.iterdir() if p.is_file() and p != path}


def _frame_names(chain: pk.Chain) -> list[str]:
    return list(chain.get_frame_names(exclude_fixed=False))


def build_chain(spec: ArmSpec) -> pk.SerialChain:
    """Serial chain root -> end for ``spec``; raises :class:`RobotDescriptionError` on a bad spec."""
    if not spec.file.is_file():
        raise RobotDescriptionError(f"arm {spec.name!r}: file {spec.file} does not exist; fix its path")
    text = spec.file.read_text()
    try:
        if spec.format == "urdf":
            full = pk.build_chain_from_urdf(spec.file.read_bytes())
        else:
            import mujoco

            model = mujoco.MjModel.from_xml_path(str(spec.file))
            _check_mjcf_joint_anchors(model, spec.name)
            if spec.root and mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, spec.root) < 0:
                raise RobotDescriptionError(
                    f"arm {spec.name!r}: root body {spec.root!r} is not in {spec.file.name}; fix 'root'"
                )
            root_body = spec.root or (model.body(1).name if model.nbody > 1 else None)
            full = pk.build_chain_from_mjcf(text, body=root_body, assets=_mjcf_assets(spec.file))
    except RobotDescriptionError:
        raise
    except Exception as exc:  # parser errors from pytorch_kinematics / mujoco
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise RobotDescriptionError(f"arm {spec.name!r}: cannot parse {spec.file}: {first}") from exc
    names = _frame_names(full)
    for role, link in (("end", spec.end), ("root", spec.root)):
        if link and link not in names:
            raise RobotDescriptionError(
                f"arm {spec.name!r}: {role} link {link!r} is not in {spec.file.name}; links there: {', '.join(names)}"
            )
    root = spec.root if spec.format == "urdf" else ""
    chain = pk.SerialChain(full, spec.end, root)
    joints = tuple(chain.get_joint_parameter_names())
    if not joints:
        raise RobotDescriptionError(f"arm {spec.name!r}: no movable joint between root and {spec.end!r}")
    if spec.expected_joints is not None and tuple(spec.expected_joints) != joints:
        raise JointMismatchError(
            f"arm {spec.name!r}: joints {list(joints)} do not match the expected {list(spec.expected_joints)}"
        )
    if spec.expected_dof is not None and spec.expected_dof != len(joints):
        raise JointMismatchError(
            f"arm {spec.name!r}: the chain to {spec.end!r} has {len(joints)} joints, expected "
            f"{spec.expected_dof}; check the end link or the description"
        )
    return chain


def _check_mjcf_joint_anchors(model, arm: str) -> None:
    """pytorch_kinematics treats an MJCF joint ``pos`` as a body offset, which is only right at 0."""
    for j in range(model.njnt):
        if model.jnt_type[j] in (0, 1):  # free and ball joints are not part of an arm chain
            continue
        if np.abs(model.jnt_pos[j]).max() > 1e-9:
            raise RobotDescriptionError(
                f"arm {arm!r}: joint {model.joint(j).name!r} has a non-zero pos; move the body "
                "origin to the joint anchor (pytorch_kinematics cannot express an offset anchor)"
            )
