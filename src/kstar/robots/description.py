"""A user's own bimanual robot, described in a small JSON or TOML file.

```json
{
  "name": "my_pandas",
  "workspace_bounds": [[-0.6, -0.6, 0.75], [0.6, 0.6, 1.75]],
  "arms": [
    {"name": "left", "file": "panda.urdf", "root": "panda_link0", "end": "panda_link7",
     "base": {"pos": [-0.65, 0, 0.912], "quat": [1, 0, 0, 0]},
     "tool": {"pos": [0, 0, 0.2035], "quat": [1, 0, 0, 0]}, "dof": 7},
    {"name": "right", "file": "panda.urdf", "root": "panda_link0", "end": "panda_link7",
     "base": {"pos": [0.65, 0, 0.912], "quat": [0, 0, 0, 1]}, "dof": 7}
  ]
}
```

``file`` is a URDF or MJCF path relative to the description; ``root``/``end`` are link (URDF) or
body (MJCF) names; quaternions are ``wxyz``; ``tool`` (default identity), ``dof`` or ``joints`` (a
list of names the chain must have) and ``start_joints`` are optional.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from kstar import scene
from kstar.exceptions import RobotDescriptionError
from kstar.robots.arm import ArmSpec
from kstar.robots.transforms import pose_matrix

DESCRIPTION_SUFFIXES = (".json", ".toml")


def _pose(raw: Any, where: str) -> np.ndarray:
    if raw is None:
        return np.eye(4)
    try:
        pos = [float(v) for v in raw.get("pos", (0, 0, 0))]
        quat = [float(v) for v in raw.get("quat", (1, 0, 0, 0))]
    except (AttributeError, TypeError, ValueError) as exc:
        raise RobotDescriptionError(f"{where}: expected {{'pos': [x, y, z], 'quat': [w, x, y, z]}}") from exc
    if len(pos) != 3 or len(quat) != 4 or not np.all(np.isfinite(pos + quat)) or np.linalg.norm(quat) < 1e-9:
        raise RobotDescriptionError(f"{where}: pos needs 3 finite numbers and quat 4 (wxyz, non-zero)")
    return pose_matrix(pos, quat)


def read_description(path: Path) -> dict[str, Any]:
    """Parse a description file into keyword arguments of :class:`BimanualRobot`."""
    path = Path(path)
    try:
        text = path.read_text()
        raw = tomllib.loads(text) if path.suffix.lower() == ".toml" else json.loads(text)
    except FileNotFoundError as exc:
        raise RobotDescriptionError(f"robot description {path} does not exist") from exc
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise RobotDescriptionError(f"robot description {path} is not valid {path.suffix[1:]}: {exc}") from exc
    if not isinstance(raw, dict) or not isinstance(raw.get("arms"), list) or len(raw["arms"]) != 2:
        raise RobotDescriptionError(f"robot description {path}: needs 'arms', a list of exactly 2 arms")
    arms = []
    for i, arm in enumerate(raw["arms"]):
        where = f"{path.name}: arm {i}"
        if not isinstance(arm, dict):
            raise RobotDescriptionError(f"{where}: expected a table/object")
        for key in ("file", "end"):
            if not arm.get(key):
                raise RobotDescriptionError(f"{where}: missing {key!r} (the URDF/MJCF file and its end link)")
        joints, dof = arm.get("joints"), arm.get("dof")
        if joints is not None and (not isinstance(joints, list) or not all(isinstance(j, str) for j in joints)):
            raise RobotDescriptionError(f"{where}: 'joints' must be a list of joint names")
        if dof is not None and (not isinstance(dof, int) or dof < 1):
            raise RobotDescriptionError(f"{where}: 'dof' must be a positive whole number, got {dof!r}")
        arms.append(
            ArmSpec(
                name=str(arm.get("name", ("left", "right")[i])),
                file=(path.parent / arm["file"]).resolve(),
                root=str(arm.get("root", "")),
                end=str(arm["end"]),
                base=_pose(arm.get("base"), f"{where} base"),
                tool=_pose(arm.get("tool"), f"{where} tool"),
                expected_joints=tuple(joints) if joints is not None else None,
                expected_dof=dof,
            )
        )
    bounds = np.asarray(raw.get("workspace_bounds", scene.PANDA_PAIR_BOUNDS), dtype=np.float64)
    if bounds.shape != (2, 3) or not np.all(bounds[1] > bounds[0]):
        raise RobotDescriptionError(f"{path.name}: workspace_bounds must be [[xmin,ymin,zmin],[xmax,ymax,zmax]]")
    start = raw.get("start_joints")
    return {
        "name": str(raw.get("name", path.stem)),
        "arms": arms,
        "workspace_bounds": bounds,
        "start_joints": None if start is None else np.asarray(start, dtype=np.float64),
    }
