"""Readers of other people's demonstrations: LeRobotDataset v3.0 and v2.1, and ACT/ALOHA HDF5.

Each yields :class:`SourceEpisode` objects, the arrays as the source has them (``observation.state``
and ``action`` as ``[T, D]``, frames per camera), which :mod:`kstar.interop.importer` turns into
store episodes for a robot. Layouts read (``docs/interop.md``):

- **LeRobot v3.0**: ``meta/info.json``, ``meta/tasks.parquet``, ``meta/episodes/*/*.parquet`` (each
  episode's rows in a data file and its span in each camera's video file), ``data/``, ``videos/``;
- **LeRobot v2.1**: ``meta/episodes.jsonl``, ``meta/tasks.jsonl``, one Parquet and one MP4 per camera
  per episode, at ``data_path`` / ``video_path`` of ``info.json``;
- **ACT HDF5** (ACT's ``record_sim_episodes.py``, ALOHA's recorder): one ``episode_N.hdf5`` per
  episode with ``/observations/qpos [T, 14]``, ``/observations/qvel``, ``/observations/images/CAM
  [T, H, W, 3]`` and ``/action [T, 14]``; a file, or a folder of them.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kstar.exceptions import DatasetError
from kstar.interop import features as F
from kstar.interop.parquet import read_table
from kstar.interop.video import read_video


@dataclass
class SourceEpisode:
    """One episode as its source records it."""

    index: int
    where: str  # for error messages: the file or dataset and the episode
    instruction: str
    state: np.ndarray  # [T, D]
    action: np.ndarray  # [T, D]
    images: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> [T, H, W, 3] uint8
    depth: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> [T, H, W] metres
    extrinsics: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> [T, 4, 4] camera-to-world
    intrinsics: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> [3, 3]
    extras: dict[str, np.ndarray] = field(default_factory=dict)  # store step array -> [T, ...] (kstar's export)
    velocity: np.ndarray | None = None  # [T, n] when recorded
    frame_recorded: np.ndarray | None = None  # [T] bool (kstar's export)
    seed: int | None = None
    keyframes: list[int] | None = None

    @property
    def length(self) -> int:
        return len(self.state)


@dataclass
class Source:
    """A dataset to import: its format, control rate, cameras, and its episodes (read lazily)."""

    path: Path
    format: str  # "lerobot-v3.0", "lerobot-v2.1" or "act-hdf5"
    fps: int | None
    cameras: list[str]
    episodes: int
    kstar: dict  # the "kstar" block of a kstar export's info.json, else {}
    _read: object = None

    def __iter__(self) -> Iterator[SourceEpisode]:
        return self._read()


def open_source(path: str | Path) -> Source:
    """The dataset at ``path``: a LeRobotDataset folder (``meta/info.json``), or ACT HDF5 file(s)."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path} does not exist")
    if path.is_dir() and (path / "meta" / "info.json").is_file():
        return _lerobot(path)
    files = _hdf5_files(path)
    if files:
        return _act(path, files)
    raise DatasetError(
        f"{path} is neither a LeRobotDataset (no meta/info.json) nor ACT HDF5 (*.hdf5); "
        "give the dataset's root folder or its episode files"
    )


# ------------------------------------------------------------------------------------------- LeRobot
def _load_info(path: Path) -> dict:
    try:
        info = json.loads((path / "meta" / "info.json").read_text())
        version, features, fps = info["codebase_version"], info["features"], info["fps"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DatasetError(f"{path}/meta/info.json is unreadable or lacks {exc}; is this a LeRobotDataset?") from None
    if version not in ("v3.0", "v2.1", "v2.0"):
        raise DatasetError(f"{path}: LeRobotDataset {version} is not read here (v3.0 and v2.1 are)")
    for key in ("observation.state", "action"):
        if key not in features:
            raise DatasetError(f"{path}: the dataset has no {key!r} feature; kstar needs joint states and actions")
    info["fps"] = int(fps)
    return info


def _lerobot(path: Path) -> Source:
    info = _load_info(path)
    features = info["features"]
    cams = F.cameras_of(features)
    v3 = info["codebase_version"] == "v3.0"
    episodes = _v3_episodes(path) if v3 else _jsonl(path / "meta" / "episodes.jsonl")
    tasks = _v3_tasks(path) if v3 else {t["task_index"]: t["task"] for t in _jsonl(path / "meta" / "tasks.jsonl")}

    def read() -> Iterator[SourceEpisode]:
        cache: dict[Path, dict] = {}
        for ep in sorted(episodes, key=lambda e: e["episode_index"]):
            i = int(ep["episode_index"])
            where = f"{path}: episode {i}"
            if v3:
                file = path / info["data_path"].format(
                    chunk_index=ep["data/chunk_index"], file_index=ep["data/file_index"]
                )
                if file not in cache:
                    cache.clear()
                    cache[file] = read_table(file, features)
                table = cache[file]
                rows = np.flatnonzero(table["episode_index"] == i)
            else:
                chunk = i // int(info.get("chunks_size", 1000))
                file = path / info["data_path"].format(episode_chunk=chunk, episode_index=i)
                table = read_table(file, features)
                rows = np.arange(len(table["episode_index"]))
            if len(rows) != int(ep["length"]):
                raise DatasetError(
                    f"{where}: {len(rows)} rows in {file.name}, the episode's metadata says {ep['length']}"
                )
            col = {k: v[rows] for k, v in table.items()}
            task_index = int(col["task_index"][0]) if "task_index" in col else 0
            instruction = tasks.get(task_index) or (ep.get("tasks") or [""])[0]
            src = SourceEpisode(i, where, str(instruction), col["observation.state"], col["action"])
            for cam in cams:
                key = F.IMAGE_KEY.format(camera=cam)
                if v3:
                    video = path / info["video_path"].format(
                        video_key=key,
                        chunk_index=ep[f"videos/{key}/chunk_index"],
                        file_index=ep[f"videos/{key}/file_index"],
                    )
                    start, end = float(ep[f"videos/{key}/from_timestamp"]), float(ep[f"videos/{key}/to_timestamp"])
                else:
                    video = path / info["video_path"].format(episode_chunk=chunk, video_key=key, episode_index=i)
                    start, end = 0.0, None
                frames = read_video(video, start, end, info["fps"])
                if len(frames) != src.length:
                    raise DatasetError(
                        f"{where}: {video.name} has {len(frames)} frames of {key}, the episode {src.length}"
                    )
                src.images[cam] = frames
                for target, pattern in ((src.depth, F.DEPTH_KEY), (src.extrinsics, F.EXTRINSICS_KEY)):
                    if pattern.format(camera=cam) in col:
                        target[cam] = col[pattern.format(camera=cam)]
                if F.INTRINSICS_KEY.format(camera=cam) in col:
                    src.intrinsics[cam] = col[F.INTRINSICS_KEY.format(camera=cam)][0]
            for array, (key, _, _) in F.EXTRA_STEP_FEATURES.items():
                if key in col:
                    src.extras[array] = col[key]
            if "observation.velocity" in col:
                src.velocity = col["observation.velocity"]
            if F.FRAME_RECORDED in col:
                src.frame_recorded = np.asarray(col[F.FRAME_RECORDED], dtype=bool).reshape(-1)
            if ep.get("kstar_seed") is not None:
                src.seed = int(ep["kstar_seed"])
            if ep.get("kstar_keyframes") is not None:
                src.keyframes = [int(k) for k in ep["kstar_keyframes"]]
            yield src

    fmt = "lerobot-v3.0" if v3 else f"lerobot-{info['codebase_version']}"
    return Source(path, fmt, info["fps"], cams, len(episodes), dict(info.get("kstar", {})), read)


def _jsonl(path: Path) -> list[dict]:
    try:
        return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path} is missing or unreadable ({type(exc).__name__})") from None


def _v3_episodes(path: Path) -> list[dict]:
    import pyarrow.parquet as pq

    files = sorted((path / "meta" / "episodes").glob("*/*.parquet"))
    if not files:
        raise DatasetError(f"{path}: meta/episodes/ holds no Parquet file; the dataset is incomplete")
    rows: list[dict] = []
    for f in files:
        try:
            table = pq.read_table(f)
        except Exception as exc:  # noqa: BLE001
            raise DatasetError(f"{f}: unreadable ({type(exc).__name__})") from None
        keep = [c for c in table.column_names if not c.startswith("stats/")]
        rows += table.select(keep).to_pylist()
    return rows


def _v3_tasks(path: Path) -> dict[int, str]:
    import pandas as pd

    try:
        tasks = pd.read_parquet(path / "meta" / "tasks.parquet")
    except Exception as exc:  # noqa: BLE001
        raise DatasetError(f"{path}/meta/tasks.parquet is missing or unreadable ({type(exc).__name__})") from None
    if "task" in tasks.columns:  # written without the task as the index
        return {int(r.task_index): str(r.task) for r in tasks.itertuples()}
    return {int(index): str(task) for task, index in zip(tasks.index, tasks["task_index"], strict=True)}


# ------------------------------------------------------------------------------------------- ACT HDF5
def _hdf5_files(path: Path) -> list[Path]:
    if path.is_file() and path.suffix in (".hdf5", ".h5"):
        return [path]
    if path.is_dir():
        files = [*path.glob("*.hdf5"), *path.glob("*.h5")]
        number = re.compile(r"(\d+)")
        return sorted(files, key=lambda p: [int(t) if t.isdigit() else t for t in number.split(p.stem)])
    return []


def _act(path: Path, files: list[Path]) -> Source:
    import h5py

    def cameras(file: Path) -> list[str]:
        try:
            with h5py.File(file, "r") as h:
                return sorted(h["observations/images"].keys()) if "observations/images" in h else []
        except OSError as exc:
            raise DatasetError(f"{file}: not a readable HDF5 file ({exc})") from None

    def read() -> Iterator[SourceEpisode]:
        for i, file in enumerate(files):
            where = f"{file}"
            try:
                with h5py.File(file, "r") as h:
                    for key in ("observations/qpos", "action"):
                        if key not in h:
                            raise DatasetError(f"{where} has no /{key}; is it an ACT episode (record_sim_episodes)?")
                    src = SourceEpisode(i, where, "", np.asarray(h["observations/qpos"]), np.asarray(h["action"]))
                    if "observations/qvel" in h:
                        src.velocity = np.asarray(h["observations/qvel"])
                    for cam in cameras(file):
                        src.images[cam] = np.asarray(h[f"observations/images/{cam}"])
                        if src.images[cam].ndim != 4 or len(src.images[cam]) != src.length:
                            raise DatasetError(
                                f"{where}: /observations/images/{cam} is {src.images[cam].shape}, "
                                f"expected [{src.length}, H, W, 3] (compressed images are not read)"
                            )
            except OSError as exc:
                raise DatasetError(f"{where}: not a readable HDF5 file ({exc})") from None
            yield src

    return Source(path, "act-hdf5", None, cameras(files[0]), len(files), {}, read)
