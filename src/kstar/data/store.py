"""The episode store: demonstrations on disk in zarr (chunked, zstd-compressed). Layout: ``docs/dataset.md``.

Writing is atomic at episode granularity: an episode is written aside (``STORE/.staging/NAME``),
with a SHA-256 digest and the chunk count of every array in its attributes and the ``complete`` mark
last, then renamed into ``episodes/``. Readers see complete episodes only and check what they read:
:meth:`EpisodeStore.read` and :meth:`EpisodeStore.read_frames` (whole arrays) compare digests,
:meth:`EpisodeStore.verify` checks an episode cheaply (arrays and chunk files present, lengths
agree) or fully (every digest), so a missing chunk (which zarr would read as zeros) or a truncated
one is refused, never trained on. :meth:`EpisodeStore.repair` drops what a killed or damaged write
left. Every problem with a store on disk raises a :class:`~kstar.exceptions.DatasetError` that
names the episode and the array, on one line.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kstar import __version__
from kstar.exceptions import DatasetError

SCHEMA_VERSION = 2  # 2: per-array digests and chunk counts, atomic episodes; 1 is still read
META_KEY = "kstar_store"
#: 2: the RLBench2-faithful Panda tasks (``docs/tasks.md``); stores without the key hold tables v1's scenes
TASK_VERSION = 2
#: the tasks whose scenes changed with task version 2 (their v1 scenes are now ``<task>_v1``)
_CHANGED_IN_V2 = ("push_box", "lift_ball", "handover_item_easy", "pick_laptop", "sweep_dustpan")
STAGING = ".staging"
REPAIR_HINT = "run `kstar collect --resume` with the same settings to recollect it"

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
)
#: per-step arrays only a simulator records (object poses, the full physics state); optional: a store
#: written from a real robot's recording (or an import) has none, and the image configs never read them
SIM_ARRAYS = ("object_state", "sim_state")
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
    import zarr  # the store format; imported where a store is opened

    return zarr


def digest(array: np.ndarray) -> str:
    """SHA-256 of an array's dtype, shape and bytes."""
    a = np.ascontiguousarray(array)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())
    return h.hexdigest()


def _chunk_files(folder: Path) -> int:
    """Chunk files of a zarr v3 array folder (everything below it but its ``zarr.json``)."""
    return sum(len([f for f in files if f != "zarr.json"]) for _, _, files in os.walk(folder))


def new_meta(task: str, robot: str, cameras, image_size: int, frame_stride: int) -> dict[str, Any]:
    """The top-level metadata of a store (written by :meth:`EpisodeStore.create`, or rebuilt by
    :func:`kstar.data.audit.rebuild_metadata`)."""
    return {
        "schema_version": SCHEMA_VERSION,
        "task": task,
        "robot": robot,
        "cameras": list(cameras),
        "image_size": int(image_size),
        "frame_stride": int(frame_stride),
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "kstar_version": __version__,
        "task_version": TASK_VERSION,
    }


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
        meta = new_meta(task, robot, cameras, image_size, frame_stride)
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
        if "task_version" not in meta and meta.get("task") in _CHANGED_IN_V2:
            raise DatasetError(
                f"{path} holds tables v1's {meta['task']!r} scenes (collected before the RLBench2-faithful tasks, "
                f"now {meta['task']}_v1); re-collect it for {meta['task']!r}, or read it with kstar at tag tables-v1"
            )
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

    def episode_attrs(self, name: str) -> dict[str, Any]:
        return dict(self._episodes_group()[name].attrs)

    def seeds(self) -> list[int]:
        group = self._episodes_group()
        return [int(group[n].attrs["seed"]) for n in self.episode_names()]

    def next_name(self) -> str:
        names = [n for n in self.episode_names(complete_only=False) if n.isdigit()]
        return f"{max((int(n) for n in names), default=-1) + 1:06d}"

    def write(self, episode: Episode, name: str | None = None) -> str:
        """Store ``episode`` as ``name`` (default: the next free name), atomically (see the module doc)."""
        zarr = _zarr()
        name = name or self.next_name()
        staging = self.path / STAGING / name
        shutil.rmtree(staging, ignore_errors=True)
        staging.parent.mkdir(parents=True, exist_ok=True)
        g = zarr.open_group(str(staging), mode="w")
        arrays: dict[str, np.ndarray] = {}
        for key in (*STEP_ARRAYS, *(k for k in SIM_ARRAYS if k in episode.steps)):
            arr = np.asarray(episode.steps[key])
            g.create_array(key, data=arr, chunks=arr.shape or (1,))
            arrays[key] = arr
        for key, values in (("keyframes", episode.keyframes), ("frame_steps", episode.frame_steps)):
            arrays[key] = np.asarray(values, dtype=np.int32)
            g.create_array(key, data=arrays[key])
        if episode.cameras:
            cams = g.create_group("cameras")
            for cam, values in episode.cameras.items():
                c = cams.create_group(cam)
                for key in ("rgb", "depth"):
                    a = np.asarray(values[key])
                    c.create_array(key, data=a, chunks=(1, *a.shape[1:]))
                    arrays[f"cameras/{cam}/{key}"] = a
                for key, dtype in (("extrinsics", np.float32), ("intrinsics", np.float64)):
                    arrays[f"cameras/{cam}/{key}"] = np.asarray(values[key], dtype=dtype)
                    c.create_array(key, data=arrays[f"cameras/{cam}/{key}"])
        g.attrs.update(
            {
                "seed": int(episode.seed),
                "task": episode.task,
                "robot": episode.robot,
                "instruction": episode.instruction,
                "steps": episode.length,
                "keyframes": [int(k) for k in episode.keyframes],
                "info": episode.info,
                "digests": {k: digest(a) for k, a in arrays.items()},
                "chunks": {k: _chunk_files(staging / k) for k in arrays},
            }
        )
        g.attrs["complete"] = True
        final = self.path / "episodes" / name
        if final.exists():  # a damaged episode being recollected under its own name
            shutil.rmtree(final)
        os.replace(staging, final)
        return name

    # ------------------------------------------------------------------ integrity
    def _expected_arrays(self, digests: dict | None = None) -> list[str]:
        """Every array an episode must hold: the robot's, the cameras', and the simulator's ones its digests
        name (an episode without digests is from before they were optional: it has them all)."""
        cams = [f"cameras/{c}/{k}" for c in self.meta.get("cameras", []) for k in (*CAMERA_ARRAYS, "intrinsics")]
        sim = [k for k in SIM_ARRAYS if digests is None or k in digests]
        return [*STEP_ARRAYS, *sim, "keyframes", "frame_steps", *cams]

    def _step_arrays(self, attrs: dict) -> list[str]:
        """The per-step arrays of an episode with attributes ``attrs`` (:data:`SIM_ARRAYS` when recorded)."""
        digests = attrs.get("digests")
        return [*STEP_ARRAYS, *(k for k in SIM_ARRAYS if digests is None or k in digests)]

    def verify(self, name: str, full: bool = False) -> None:
        """Raise :class:`DatasetError` naming the first problem of episode ``name``.

        Cheap (default): complete mark, every array present, every chunk file present, lengths agree.
        ``full``: also read every array and compare its digest (catches truncated or altered chunks).
        """
        where = f"{self.path}: episode {name}"
        try:
            g = self._episodes_group()[name]
            attrs = dict(g.attrs)
        except Exception as exc:  # noqa: BLE001 - any unreadable group metadata
            raise DatasetError(f"{where} is unreadable ({type(exc).__name__}); {REPAIR_HINT}") from None
        if not attrs.get("complete"):
            raise DatasetError(f"{where} is incomplete; {REPAIR_HINT}")
        digests, chunks = attrs.get("digests"), attrs.get("chunks")
        folder = self.path / "episodes" / name
        for key in self._expected_arrays(digests):
            if not (folder / key / "zarr.json").is_file():
                raise DatasetError(f"{where} is missing array '{key}'; {REPAIR_HINT}")
            if chunks is not None and _chunk_files(folder / key) != chunks.get(key):
                raise DatasetError(
                    f"{where}: array '{key}' has {_chunk_files(folder / key)} of its {chunks.get(key)} chunk files; "
                    f"{REPAIR_HINT}"
                )
        lengths = {k: g[k].shape[0] for k in self._step_arrays(attrs)}
        if len(set(lengths.values())) != 1 or lengths["joint_positions"] != attrs.get("steps"):
            raise DatasetError(f"{where} has arrays of different lengths {lengths}; {REPAIR_HINT}")
        frames = g["frame_steps"].shape[0]
        for cam in self.meta.get("cameras", []):
            for key in CAMERA_ARRAYS:
                if g[f"cameras/{cam}/{key}"].shape[0] != frames:
                    raise DatasetError(f"{where}: camera '{cam}' {key} does not have {frames} frames; {REPAIR_HINT}")
        if full:
            for key in self._expected_arrays(digests):
                self._check_digest(name, key, self._load(name, g, key), digests)

    def _load(self, name: str, group, key: str, sel=Ellipsis) -> np.ndarray:
        try:
            return group[key][sel]
        except KeyError:
            raise DatasetError(f"{self.path}: episode {name} is missing array '{key}'; {REPAIR_HINT}") from None
        except Exception as exc:  # noqa: BLE001 - a codec or I/O error on a damaged chunk
            raise DatasetError(
                f"{self.path}: episode {name} array '{key}' is unreadable ({type(exc).__name__}); {REPAIR_HINT}"
            ) from None

    def _check_digest(self, name: str, key: str, values: np.ndarray, digests: dict | None) -> None:
        if digests is not None and digests.get(key) != digest(values):
            raise DatasetError(f"{self.path}: episode {name} array '{key}' does not match its digest; {REPAIR_HINT}")

    def repair(self, full: bool = True) -> dict[str, list]:
        """Remove half-written and damaged episodes (their seeds, to recollect) and staging leftovers."""
        shutil.rmtree(self.path / STAGING, ignore_errors=True)
        gone = self.discard_incomplete()
        damaged: list[tuple[str, int | None, str]] = []
        for n in self.episode_names():
            try:
                self.verify(n, full=full)
            except DatasetError as exc:
                try:
                    seed = int(self._episodes_group()[n].attrs["seed"])
                except Exception:  # noqa: BLE001
                    seed = None
                damaged.append((n, seed, str(exc)))
                shutil.rmtree(self.path / "episodes" / n, ignore_errors=True)
        return {"incomplete": gone, "damaged": damaged}

    def read(self, name: str, cameras: bool = True) -> Episode:
        group = self._episodes_group()
        try:
            g = group[name]
        except KeyError as exc:
            raise DatasetError(f"{self.path}: episode {name} does not exist") from exc
        attrs = dict(g.attrs)
        self.verify(name)
        digests = attrs.get("digests")
        steps = {}
        step_keys = self._step_arrays(attrs)
        for key in (*step_keys, "keyframes", "frame_steps"):
            steps[key] = self._load(name, g, key)
            self._check_digest(name, key, steps[key], digests)
        cams: dict[str, dict[str, np.ndarray]] = {}
        if cameras:
            cams = self.read_frames(name, self.meta["cameras"])
        return Episode(
            seed=int(attrs["seed"]),
            task=attrs["task"],
            robot=attrs["robot"],
            instruction=attrs["instruction"],
            steps={k: steps[k] for k in step_keys},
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
        digests = dict(group.attrs).get("digests") if frame is None else None
        for cam in cameras:
            if f"cameras/{cam}" not in group:
                raise DatasetError(f"{self.path}: episode {name} has no camera '{cam}'; collect with --cameras")
            out[cam] = {}
            for key in (*CAMERA_ARRAYS, "intrinsics"):
                path = f"cameras/{cam}/{key}"
                out[cam][key] = self._load(
                    name, group, path, Ellipsis if frame is None or key == "intrinsics" else frame
                )
                self._check_digest(name, path, out[cam][key], digests)
        return out

    def nbytes(self) -> int:
        return sum(p.stat().st_size for p in self.path.rglob("*") if p.is_file())
