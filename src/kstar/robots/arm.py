"""One arm of a bimanual robot: a serial kinematic chain, its base pose and its tool tip.

An :class:`ArmSpec` names a URDF or MJCF file, the chain's root and end links, the pose of the root
in the world and the fixed transform from the end link to the tool tip (the point between the
fingers that the simulator's end-effector site marks). :func:`build_chain` turns it into a
``pytorch_kinematics.SerialChain`` and checks it against what the spec expects.
"""

from __future__ import annotations

import contextlib
import io
import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
import pytorch_kinematics as pk

from kstar.exceptions import JointMismatchError, RobotDescriptionError

log = logging.getLogger(__name__)  # parser messages (`kstar --verbose` shows them)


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


#: MJCF elements whose ``file`` attribute names an asset, and the compiler folder it is relative to
_MJCF_ASSET_DIRS = {"mesh": "meshdir", "hfield": "meshdir", "skin": "meshdir", "texture": "texturedir"}


def _read_xml(path: Path, expected_root: str, arm: str) -> ET.Element:
    """The parsed XML of a description file whose root element must be ``expected_root``."""
    kind = "URDF" if expected_root == "robot" else "MJCF"
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise RobotDescriptionError(f"arm {arm!r}: {path} is not valid XML ({exc}); fix the file") from None
    if root.tag != expected_root:
        raise RobotDescriptionError(
            f"arm {arm!r}: {path} is not a {kind} robot description (its root element is <{root.tag}>, a {kind} "
            f"file starts with <{expected_root}>); point 'file' at the robot's {kind}"
        )
    return root


def _mjcf_assets(
    path: Path, arm: str, root: ET.Element | None = None, base: Path | None = None, compiler: dict | None = None
) -> dict[str, bytes]:
    """Every file an MJCF file references (includes, meshes, textures, also below its folder),
    keyed as MuJoCo looks them up: the name in the XML and the name under ``meshdir``/``texturedir``.
    As in MuJoCo, names in included files are relative to the main file's folder (``base``), under the
    main file's compiler settings (an include may add its own)."""
    root = _read_xml(path, "mujoco", arm) if root is None else root
    base = path.parent if base is None else base
    compiler = {**(compiler or {}), **{k: v for c in root.iter("compiler") for k, v in c.attrib.items()}}
    assets: dict[str, bytes] = {}
    for el in root.iter():
        name = el.get("file")
        if not name or el.tag not in (*_MJCF_ASSET_DIRS, "include", "model"):
            continue
        folder = compiler.get(_MJCF_ASSET_DIRS.get(el.tag, ""), compiler.get("assetdir", ""))
        keys = [name] if el.tag in ("include", "model") else [name, str(Path(folder) / name) if folder else name]
        found = next((base / k for k in reversed(keys) if (base / k).is_file()), None)
        if found is None:
            raise RobotDescriptionError(
                f"arm {arm!r}: {path.name} references {el.tag} file {keys[-1]!r}, which is not in {base}; "
                "add the file or fix the path"
            )
        data = found.read_bytes()
        assets.update({k: data for k in keys})
        if el.tag == "include":
            assets.update(_mjcf_assets(found, arm, _read_xml(found, "mujocoinclude", arm), base, compiler))
    return assets


def continuous_joints(spec: ArmSpec) -> set[str]:
    """Names of the joints ``spec``'s file declares continuous (URDF ``type="continuous"``: a revolute joint
    without limits, common in Kinova, UR and mobile-base descriptions)."""
    if spec.format != "urdf":
        return set()
    xml = _read_xml(spec.file, "robot", spec.name)
    return {j.get("name") for j in xml.iter("joint") if j.get("type") == "continuous"}


def joint_limits(chain: pk.SerialChain, spec: ArmSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(lower, upper, continuous)`` of the chain's movable joints. A continuous joint gets the range
    [-pi, pi] and ``continuous`` True: kstar wraps its angle into that range wherever it normalises or
    clamps (:meth:`kstar.robots.BimanualRobot.clamp`, :meth:`kstar.data.normalize.Normalizer.joints`)."""
    low, high = (np.array(x, dtype=np.float64) for x in chain.get_joint_limits())
    declared = continuous_joints(spec)
    continuous = np.array([j.name in declared for j in chain.get_joints()], dtype=bool)
    low[continuous], high[continuous] = -np.pi, np.pi
    return low, high, continuous


def _check_joints(chain: pk.SerialChain, spec: ArmSpec) -> None:
    """Refuse joints FK or sampling cannot use: a zero or non-finite axis, missing, zero-width or inverted
    limits (continuous joints have [-pi, pi], :func:`joint_limits`)."""
    joints = chain.get_joints()
    low, high, _ = joint_limits(chain, spec)
    for j, lo, hi in zip(joints, low, high, strict=True):
        axis = j.axis.detach().cpu().numpy() if hasattr(j.axis, "detach") else np.asarray(j.axis)
        if not np.all(np.isfinite(axis)) or np.linalg.norm(axis) < 1e-9:
            raise RobotDescriptionError(
                f"arm {spec.name!r}: joint {j.name!r} in {spec.file.name} has axis {np.round(axis, 6).tolist()}; "
                "give it a non-zero, finite axis"
            )
        if not (np.isfinite(lo) and np.isfinite(hi)):
            raise RobotDescriptionError(
                f"arm {spec.name!r}: joint {j.name!r} in {spec.file.name} has limits [{lo}, {hi}]; give it finite "
                "limits (kstar samples and normalises joints within them)"
            )
        if lo > hi:
            raise RobotDescriptionError(
                f"arm {spec.name!r}: joint {j.name!r} in {spec.file.name} has its lower limit {lo} above its upper "
                f"limit {hi}; swap them"
            )
        if lo == hi:
            raise RobotDescriptionError(
                f"arm {spec.name!r}: joint {j.name!r} in {spec.file.name} has the zero-width range [{lo}, {hi}]; "
                'give it limits, make it a fixed joint, or declare it continuous (type="continuous")'
            )


def _frame_names(chain: pk.Chain) -> list[str]:
    return list(chain.get_frame_names(exclude_fixed=False))


def build_chain(spec: ArmSpec) -> pk.SerialChain:
    """Serial chain root -> end for ``spec``; raises :class:`RobotDescriptionError` on a bad spec."""
    if not spec.file.is_file():
        raise RobotDescriptionError(f"arm {spec.name!r}: file {spec.file} does not exist; fix its path")
    text = spec.file.read_text()
    xml = _read_xml(spec.file, "robot" if spec.format == "urdf" else "mujoco", spec.name)
    noise = io.StringIO()  # the URDF parser's "Unknown tag" lines: logged, not printed
    try:
        with contextlib.redirect_stderr(noise), contextlib.redirect_stdout(noise):
            if spec.format == "urdf":
                if not any(el.tag == "link" for el in xml):
                    raise RobotDescriptionError(f"arm {spec.name!r}: {spec.file} has no <link>; it is not a robot")
                full = pk.build_chain_from_urdf(spec.file.read_bytes())
            else:
                assets = _mjcf_assets(spec.file, spec.name, xml)
                model = mujoco.MjModel.from_xml_string(text, assets=assets)
                _check_mjcf_joint_anchors(model, spec.name)
                if spec.root and mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, spec.root) < 0:
                    raise RobotDescriptionError(
                        f"arm {spec.name!r}: root body {spec.root!r} is not in {spec.file.name}; fix 'root'"
                    )
                root_body = spec.root or (model.body(1).name if model.nbody > 1 else None)
                full = pk.build_chain_from_mjcf(text, body=root_body, assets=assets)
    except RobotDescriptionError:
        raise
    except Exception as exc:  # parser errors from pytorch_kinematics / mujoco
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise RobotDescriptionError(f"arm {spec.name!r}: cannot parse {spec.file}: {first}") from exc
    finally:
        for line in noise.getvalue().splitlines():
            log.debug("%s: %s", spec.file.name, line)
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
    _check_joints(chain, spec)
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
