"""The episode store: demonstrations on disk in zarr (chunked, zstd-compressed). Layout: ``docs/dataset.md``.

Writing is crash-safe at episode granularity: an episode's group is marked ``complete`` only after
all its arrays are written, readers see complete episodes only, and :meth:`EpisodeStore.discard_incomplete`
removes what a killed collection left half-written. Every problem with a store on disk raises a
:class:`~kstar.exceptions.DatasetError` that names the part.
"""

from __future__ import annotations

import datetime as _dt
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kstar import __version__
from kstar.exceptions import DatasetError

SCHEMA_VERSION = 1
META_KEY = "kstar_store"

#: per-step arrays of every episode: name -> (dtype, trailing shape given the robot/task sizes)
STEP_ARRAYS = (
    "joint_positions",
    "joint_velocities",
    "gripper_opening",
    "gripper_open",
    "gripper_command",
    "tool_poses",
    "commanded_joints",
    "commanded_tool_poses",
    "object_state",
    "sim_state",
)
CAMERA_ARRAYS = ("rgb", "depth", "extrinsics")


@dataclass
class Episode:
    """One demonstration in memory (see ``docs/dataset.md`` for shapes and units)."""

    seed: int
    task: str
    robot: str
    instruction: str
    steps: dict[str, np.ndarray]  # name -> [T, ...]
    keyframes: np.ndarray  # [K] step indices
    frame_steps: np.ndarray  # [F] step indices with camera frames
    cameras: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)  # cam -> rgb/depth/extrinsics/intrinsics
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def length(self) -> int:
        return len(self.steps["joint_positions"])


def _zarr():
    import zarr

    return zarr


class EpisodeStore:
    """A directory of demonstrations of one task, one robot, one camera setup."""

    def __init__(self, path: str | Path, root, meta: dict[str, Any]):
        self.path = Path(path)
        self.root = root
        self.meta = meta

    # ------------------------------------------------------------------ open / create
    @classmethod
    def create(
        cls, path: str | Path, task: str, robot: str, cameras, image_size: int, frame_stride: int
    ) -> EpisodeStore:
        zarr = _zarr()
        path = Path(path)
        if path.exists() and any(path.iterdir()):
            raise DatasetError(f"{path} exists and is not empty; pass --resume to continue it or choose another --out")
        meta = {
            "schema_version": SCHEMA_VERSION,
            "task": task,
            "robot": robot,
            "cameras": list(cameras),
            "image_size": int(image_size),
            "frame_stride": int(frame_stride),
            "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "kstar_version": __version__,
        }
        root = zarr.open_group(str(path), mode="w")
        root.create_group("episodes")
        root.attrs[META_KEY] = meta
        return cls(path, root, meta)

    def update_meta(self, **values) -> None:
        """Add provenance entries (e.g. the renderer's mesh ratio) to the store's metadata."""
        self.meta = {**self.meta, **values}
        self.root.attrs[META_KEY] = self.meta

    @classmethod
    def open(cls, path: str | Path, task: str | None = None, robot: str | None = None, mode: str = "r") -> EpisodeStore:
        zarr = _zarr()
        path = Path(path)
        if not path.is_dir():
            raise DatasetError(f"{path} does not exist or is not a directory; collect demos with `kstar collect`")
        if not (path / "zarr.json").is_file():
            raise DatasetError(f"{path} is not a kstar episode store (no zarr.json); collect one with `kstar collect`")
        try:
            root = zarr.open_group(str(path), mode=mode)
            meta = dict(root.attrs.get(META_KEY, {}))
        except Exception as exc:  # truncated / corrupt metadata
            raise DatasetError(
                f"{path}: the store's metadata is unreadable ({type(exc).__name__}); re-collect it"
            ) from exc
        if not meta:
            raise DatasetError(f"{path} is a zarr store but not a kstar episode store (no '{META_KEY}' metadata)")
        version = int(meta.get("schema_version", -1))
        if version > SCHEMA_VERSION:
            raise DatasetError(
                f"{path} has schema version {version}, newer than this kstar reads ({SCHEMA_VERSION}); upgrade kstar"
            )
        if version < 1:
            raise DatasetError(f"{path}: unknown schema version {version!r}; re-collect the store")
        if "episodes" not in root:
            raise DatasetError(f"{path}: the 'episodes' group is missing; the store is truncated, re-collect it")
        store = cls(path, root, meta)
        if task is not None and meta.get("task") != task:
            raise DatasetError(
                f"{path} holds {meta.get('task')!r} demos, not {task!r}; pass the matching --task/--data"
            )
        if robot is not None and meta.get("robot") != robot:
            raise DatasetError(
                f"{path} holds demos of robot {meta.get('robot')!r}, not {robot!r}; use data of {robot!r}"
            )
        return store

    # ------------------------------------------------------------------ episodes
    def _episodes_group(self):
        return self.root["episodes"]

    def episode_names(self, complete_only: bool = True) -> list[str]:
        group = self._episodes_group()
        names = sorted(group.group_keys())
        if not complete_only:
            return names
        out = []
        for n in names:
            try:
                if group[n].attrs.get("complete", False):
                    out.append(n)
            except Exception:  # a half-written group: not complete
                continue
        return out

    def __len__(self) -> int:
        return len(self.episode_names())

    def discard_incomplete(self) -> list[str]:
        """Delete episode groups a killed writer left without the ``complete`` mark."""
        complete = set(self.episode_names())
        gone = [n for n in self.episode_names(complete_only=False) if n not in complete]
        for n in gone:
            shutil.rmtree(self.path / "episodes" / n, ignore_errors=True)
        # a directory without valid group metadata is invisible to zarr: remove those too
        for d in (self.path / "episodes").iterdir():
            if d.is_dir() and d.name not in complete and d.name not in gone:
                shutil.rmtree(d, ignore_errors=True)
                gone.append(d.name)
        return gone

    def seeds(self) -> list[int]:
        group = self._episodes_group()
        return [int(group[n].attrs["seed"]) for n in self.episode_names()]

    def write(self, episode: Episode) -> str:
        """Append ``episode`` as the next episode; the ``complete`` mark is written last."""
        name = f"{len(self.episode_names(complete_only=False)):06d}"
        g = self._episodes_group().create_group(name)
        for key in STEP_ARRAYS:
            arr = np.asarray(episode.steps[key])
            g.create_array(key, data=arr, chunks=arr.shape or (1,))
        g.create_array("keyframes", data=np.asarray(episode.keyframes, dtype=np.int32))
        g.create_array("frame_steps", data=np.asarray(episode.frame_steps, dtype=np.int32))
        if episode.cameras:
            cams = g.create_group("cameras")
            for cam, arrays in episode.cameras.items():
                c = cams.create_group(cam)
                for key in ("rgb", "depth"):
                    a = np.asarray(arrays[key])
                    c.create_array(key, data=a, chunks=(1, *a.shape[1:]))
                c.create_array("extrinsics", data=np.asarray(arrays["extrinsics"], dtype=np.float32))
                c.create_array("intrinsics", data=np.asarray(arrays["intrinsics"], dtype=np.float64))
        g.attrs.update(
            {
                "seed": int(episode.seed),
                "task": episode.task,
                "robot": episode.robot,
                "instruction": episode.instruction,
                "steps": episode.length,
                "keyframes": [int(k) for k in episode.keyframes],
                "info": episode.info,
            }
        )
        g.attrs["complete"] = True
        return name

    def read(self, name: str, cameras: bool = True) -> Episode:
        group = self._episodes_group()
        try:
            g = group[name]
        except KeyError as exc:
            raise DatasetError(f"{self.path}: episode {name} does not exist") from exc
        attrs = dict(g.attrs)
        if not attrs.get("complete"):
            raise DatasetError(f"{self.path}: episode {name} is incomplete; run `kstar collect --resume` to repair")
        steps = {}
        for key in (*STEP_ARRAYS, "keyframes", "frame_steps"):
            if key not in g:
                raise DatasetError(
                    f"{self.path}: episode {name} is missing array '{key}'; the store is damaged, re-collect it"
                )
            steps[key] = g[key][...]
        lengths = {k: len(steps[k]) for k in STEP_ARRAYS}
        if len(set(lengths.values())) != 1 or lengths["joint_positions"] != attrs.get("steps"):
            raise DatasetError(f"{self.path}: episode {name} has arrays of different lengths {lengths}; re-collect it")
        cams: dict[str, dict[str, np.ndarray]] = {}
        if cameras:
            for cam in self.meta["cameras"]:
                path = f"cameras/{cam}"
                if path not in g:
                    raise DatasetError(f"{self.path}: episode {name} is missing camera '{cam}'; re-collect it")
                c = g[path]
                cams[cam] = {}
                for key in (*CAMERA_ARRAYS, "intrinsics"):
                    if key not in c:
                        raise DatasetError(
                            f"{self.path}: episode {name} camera '{cam}' is missing '{key}'; re-collect it"
                        )
                    cams[cam][key] = c[key][...]
        return Episode(
            seed=int(attrs["seed"]),
            task=attrs["task"],
            robot=attrs["robot"],
            instruction=attrs["instruction"],
            steps={k: steps[k] for k in STEP_ARRAYS},
            keyframes=steps["keyframes"].astype(np.int64),
            frame_steps=steps["frame_steps"].astype(np.int64),
            cameras=cams,
            info=dict(attrs.get("info", {})),
        )

    def read_frames(self, name: str, cameras, frame: int | None = None) -> dict[str, dict[str, np.ndarray]]:
        """Camera arrays of episode ``name``: cam -> rgb, depth, extrinsics (every frame, or frame ``frame``)
        and intrinsics."""
        try:
            group = self._episodes_group()[name]
        except KeyError as exc:
            raise DatasetError(f"{self.path}: episode {name} does not exist") from exc
        out: dict[str, dict[str, np.ndarray]] = {}
        sel = slice(None) if frame is None else frame
        for cam in cameras:
            if f"cameras/{cam}" not in group:
                raise DatasetError(f"{self.path}: episode {name} has no camera '{cam}'; collect with --cameras")
            c = group[f"cameras/{cam}"]
            try:
                out[cam] = {k: c[k][sel] for k in CAMERA_ARRAYS} | {"intrinsics": c["intrinsics"][...]}
            except KeyError as exc:
                raise DatasetError(
                    f"{self.path}: episode {name} camera '{cam}' is missing {exc}; the store is damaged, re-collect it"
                ) from exc
        return out

    def nbytes(self) -> int:
        return sum(p.stat().st_size for p in self.path.rglob("*") if p.is_file())
