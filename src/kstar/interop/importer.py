"""``kstar import``: a LeRobotDataset or ACT HDF5 into an episode store for a robot.

What a store needs and a recording may lack is made from what it has, the same way for every source
(``docs/interop.md``):

- joints and grippers from ``observation.state`` ``[T, n + 2]`` (per arm its joints, then its
  gripper, normalised to [0, 1] with 1 = open, LeRobot's ALOHA order); joint targets and gripper
  commands (> 0.5 = open) from ``action``; a robot whose joints do not match is refused by name;
- finger openings as the normalised value times the robot's gripper range, the binary gripper
  state as PerAct2's (opening above 95% of the range), joint velocities as recorded or, if not, the
  central difference of the joints at the source's rate;
- tool poses by the robot's forward kinematics of the joints and of the joint targets;
- keyframes by PerAct2's discovery (:func:`kstar.data.keyframes.keyframe_discovery`) and camera frames
  at the keyframes and every ``frame_stride``-th step, as ``kstar collect`` keeps them.

A kstar export carries every store array as a feature, so its import restores them exactly (a round
trip is bit-exact but for the frames, which go through the video codec). Cameras need depth and
calibration (``observation.depth.CAM``, ``observation.extrinsics.CAM``, ``observation.intrinsics.CAM``):
the RGB-D policies read point maps; ``--cameras none`` imports the joints alone. The store is written
aside (``OUT.partial``) and renamed when every episode is in, so a failed import leaves no ``OUT``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from kstar.data.keyframes import keyframe_discovery
from kstar.data.store import Episode, EpisodeStore
from kstar.exceptions import DatasetError
from kstar.interop import features as F
from kstar.interop.sources import SourceEpisode, open_source
from kstar.paths import staged_dir

DEFAULT_FRAME_STRIDE = 10


@dataclass
class ImportReport:
    out: str
    source: str
    format: str
    robot: str
    task: str
    episodes: int
    frames: int
    cameras: list[str]
    fps: int

    def to_dict(self) -> dict:
        return asdict(self)


def parse_cameras(spec: str | None, available: list[str]) -> dict[str, str]:
    """``--cameras``: None = every camera under its own name, ``none`` = no camera, or
    ``SRC[=NAME],...`` (keep camera SRC, stored as NAME)."""
    if spec is None:
        return {c: c for c in available}
    if spec.strip().lower() == "none":
        return {}
    out = {}
    for item in (s.strip() for s in spec.split(",") if s.strip()):
        src, _, name = item.partition("=")
        if src not in available:
            raise DatasetError(f"the dataset has no camera {src!r}; it has {', '.join(available) or 'none'}")
        out[src] = name or src
    return out


def tool_poses(robot, joints: np.ndarray) -> np.ndarray:
    """Tool-tip poses ``[T, 2, 7]`` (position, wxyz) of joint vectors ``[T, n]`` by forward kinematics."""
    import torch

    from kstar.data.rotations import matrix_to_quat

    with torch.no_grad():
        m = robot.forward_kinematics(torch.as_tensor(np.asarray(joints, dtype=np.float64))).tool_poses.numpy()
    return np.concatenate([m[..., :3, 3], matrix_to_quat(m[..., :3, :3])], axis=-1).astype(np.float32)


def _check_finite(src: SourceEpisode, name: str, values: np.ndarray) -> None:
    if not np.isfinite(np.asarray(values, dtype=np.float64)).all():
        row = int(np.flatnonzero(~np.isfinite(np.asarray(values, dtype=np.float64)).reshape(len(values), -1).all(1))[0])
        raise DatasetError(f"{src.where}: {name} is not finite at frame {row}; fix or drop the episode")


def build_episode(
    src: SourceEpisode,
    robot,
    robot_name: str,
    task: str,
    cameras: dict[str, str],
    fps: int,
    gripper_range: float,
    frame_stride: int,
) -> Episode:
    """The store episode of ``src`` for ``robot`` (see the module docstring for what is derived)."""
    n, T = robot.n_joints, src.length
    for name, values in (("observation.state", src.state), ("action", src.action)):
        if values.ndim != 2 or values.shape[1] != n + 2:
            got = values.shape[1] if values.ndim == 2 else values.shape
            raise DatasetError(
                f"{src.where}: {name} has {got} values per frame; robot {robot_name!r} has {n} joints "
                f"({robot.dof[0]} + {robot.dof[1]}) and 2 grippers = {n + 2} "
                f"({', '.join(F.state_names(robot))}); import with the robot that recorded it"
            )
        _check_finite(src, name, values)
    if T < 2:
        raise DatasetError(f"{src.where} has {T} frame(s); an episode needs at least 2")
    joints, grip = F.unpack(np.asarray(src.state, dtype=np.float32), robot.dof)
    targets, command = F.unpack(np.asarray(src.action, dtype=np.float32), robot.dof)
    x = src.extras
    opening = x.get("gripper_opening", grip * np.float32(gripper_range)).astype(np.float32)
    if src.velocity is not None and src.velocity.shape[-1] == n + 2:
        velocity = F.unpack(np.asarray(src.velocity, dtype=np.float32), robot.dof)[0]
    elif src.velocity is not None and src.velocity.shape[-1] == n:
        velocity = np.asarray(src.velocity, dtype=np.float32)
    else:
        velocity = np.gradient(joints.astype(np.float64), 1.0 / fps, axis=0).astype(np.float32)
    _check_finite(src, "the joint velocities", velocity)
    steps = {
        "joint_positions": joints,
        "joint_velocities": velocity,
        "gripper_opening": opening,
        "gripper_open": np.asarray(x.get("gripper_open", opening > 0.95 * gripper_range), dtype=bool).reshape(T, 2),
        "gripper_command": command > 0.5,
        "tool_poses": x["tool_poses"].reshape(T, 2, 7) if "tool_poses" in x else tool_poses(robot, joints),
        "commanded_joints": targets,
        "commanded_tool_poses": x["commanded_tool_poses"].reshape(T, 2, 7)
        if "commanded_tool_poses" in x
        else tool_poses(robot, targets),
    }
    keyframes = np.asarray(
        src.keyframes
        if src.keyframes is not None
        else keyframe_discovery(steps["joint_velocities"], steps["gripper_open"], arm_dof=robot.dof),
        dtype=np.int64,
    )
    if src.frame_recorded is not None:
        frame_steps = np.flatnonzero(src.frame_recorded)
    else:
        frame_steps = np.array(sorted(set(keyframes.tolist()) | set(range(0, T, frame_stride))), dtype=np.int64)
    cams = {}
    for source_cam, name in cameras.items():
        missing = [
            key.format(camera=source_cam)
            for key, have in (
                (F.DEPTH_KEY, src.depth),
                (F.EXTRINSICS_KEY, src.extrinsics),
                (F.INTRINSICS_KEY, src.intrinsics),
            )
            if source_cam not in have
        ]
        if missing:
            raise DatasetError(
                f"{src.where}: camera {source_cam!r} has no {', '.join(missing)}; kstar's RGB-D policies need depth "
                "and calibration: record them, or import with --cameras none for the joints alone"
            )
        cams[name] = {
            "rgb": np.asarray(src.images[source_cam][frame_steps], dtype=np.uint8),
            "depth": np.asarray(src.depth[source_cam][frame_steps], dtype=np.float16),
            "extrinsics": np.asarray(src.extrinsics[source_cam][frame_steps], dtype=np.float32),
            "intrinsics": np.asarray(src.intrinsics[source_cam], dtype=np.float64),
        }
    return Episode(
        seed=int(src.seed if src.seed is not None else src.index),
        task=task,
        robot=robot_name,
        instruction=src.instruction,
        steps=steps,
        keyframes=keyframes,
        frame_steps=frame_steps,
        cameras=cams,
        info={"imported_from": src.where},
    )


def import_dataset(
    source: str | Path,
    out: str | Path,
    robot: str,
    task: str | None = None,
    cameras: str | None = None,
    fps: int | None = None,
    frame_stride: int = DEFAULT_FRAME_STRIDE,
    instruction: str | None = None,
    on_episode: Callable[[int, int], None] | None = None,
) -> ImportReport:
    """Import the dataset at ``source`` into a new store ``out`` for ``robot`` (a name or a description file)."""
    from kstar.robots import load_robot

    out = Path(out)
    if frame_stride < 1:
        raise DatasetError("--frame-stride must be at least 1")
    src = open_source(source)
    model = load_robot(robot)
    robot_name = str(robot)
    if src.kstar.get("robot") and src.kstar["robot"] != robot_name:
        raise DatasetError(
            f"{src.path} was exported from robot {src.kstar['robot']!r}, not {robot_name!r}; "
            f"pass --robot {src.kstar['robot']}"
        )
    fps = int(fps or src.fps or F.FPS.get(robot_name, 0))
    if fps <= 0:
        raise DatasetError(f"{src.path} does not give its control rate; pass --fps")
    task = task or src.kstar.get("task") or "imported"
    gripper_range = float(src.kstar.get("gripper_range") or F.GRIPPER_RANGE.get(robot_name, 1.0))
    cams = parse_cameras(cameras, src.cameras)
    if src.episodes == 0:
        raise DatasetError(f"{src.path} holds no episode")

    frames, size = 0, None
    with staged_dir(out) as staging:
        store = None
        for k, s in enumerate(src):
            if instruction is not None or not s.instruction:
                s.instruction = instruction or task.replace("_", " ")
            ep = build_episode(s, model, robot_name, task, cams, fps, gripper_range, frame_stride)
            sizes = {c["rgb"].shape[1:3] for c in ep.cameras.values()}
            if len(sizes) > 1 or any(h != w for h, w in sizes):
                raise DatasetError(
                    f"{s.where}: camera frames are {sorted(sizes)}; the store keeps square frames of one size "
                    "(resize them when recording or exporting)"
                )
            this = next(iter(sizes))[0] if sizes else int(src.kstar.get("image_size", 0))
            if store is None:
                size = this
                stride = int(src.kstar.get("frame_stride", frame_stride))  # a kstar export keeps its frame steps
                store = EpisodeStore.create(staging, task, robot_name, list(cams.values()), size, stride)
                store.update_meta(robot_only=True, imported_from=str(src.path), source_format=src.format, fps=fps)
            elif this != size:
                raise DatasetError(f"{s.where}: frames of {this} px, the first episode's are {size} px")
            store.write(ep)
            frames += ep.length
            if on_episode:
                on_episode(k + 1, src.episodes)
    return ImportReport(str(out), str(src.path), src.format, robot_name, task, src.episodes, frames,
                        list(cams.values()), fps)  # fmt: skip
