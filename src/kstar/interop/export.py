"""``kstar export``: an episode store as a LeRobotDataset, v3.0 (LeRobot 0.4) or v2.1 (openpi, GR00T).

v3.0 (``docs/interop.md`` has both layouts)::

    meta/info.json                       codebase_version, robot_type, fps, features, totals, path templates
    meta/tasks.parquet                   task string (index) -> task_index
    meta/episodes/chunk-000/file-000.parquet
                                         per episode: its length, data and video files, timestamps in them
    meta/stats.json                      per feature: min, max, mean, std, count, q01 ... q99
    data/chunk-000/file-NNN.parquet      one row per control step, episodes one after another
    videos/observation.images.CAM/chunk-000/file-NNN.mp4

v2.1 has one parquet and one MP4 per camera per episode, ``meta/episodes.jsonl``, ``meta/tasks.jsonl``
and ``meta/episodes_stats.jsonl``. Features: :mod:`kstar.interop.features`. The dataset is written
aside (``OUT.partial``) and renamed when complete, so an interrupted export leaves no ``OUT``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from kstar import __version__
from kstar.data.store import EpisodeStore
from kstar.exceptions import DatasetError
from kstar.interop import features as F
from kstar.interop.parquet import write_table
from kstar.interop.stats import FeatureStats, feature_kind
from kstar.interop.video import CODEC_NAMES, DEFAULT_CODEC, DEFAULT_CRF, VideoWriter
from kstar.paths import staged_dir

FORMATS = ("lerobot-v3", "lerobot-v2.1")
CHUNKS_SIZE = 1000  # files per chunk folder (LeRobot's default)
DATA_FILE_MB = 100  # v3.0: a data file is closed once this many MB of rows are in it (LeRobot's default)
VIDEO_FILE_MB = 200


@dataclass
class ExportReport:
    out: str
    format: str
    episodes: int
    frames: int
    cameras: list[str]
    fps: int
    codec: str
    bytes: int

    def to_dict(self) -> dict:
        return asdict(self)


def _robot(store: EpisodeStore):
    from kstar.robots import load_robot

    return load_robot(store.meta["robot"])


def episode_frames(ep, robot, cameras, gripper_range: float) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """One episode as LeRobot columns (without the index columns) and its held video frames per camera."""
    T, dof, s = ep.length, robot.dof, ep.steps
    cols = {
        "observation.state": F.pack(s["joint_positions"], s["gripper_opening"] / np.float32(gripper_range), dof),
        "action": F.pack(s["commanded_joints"], s["gripper_command"].astype(np.float32), dof),
    }
    for array, (key, dtype, _) in F.EXTRA_STEP_FEATURES.items():
        cols[key] = np.asarray(s[array]).reshape(T, -1).astype(dtype)
    cols[F.FRAME_RECORDED] = np.isin(np.arange(T), ep.frame_steps).astype(np.float32)
    held = F.held_frames(ep.frame_steps, T)
    videos = {}
    for cam in cameras:
        c = ep.cameras[cam]
        videos[cam] = c["rgb"][held]
        cols[F.DEPTH_KEY.format(camera=cam)] = np.asarray(c["depth"], dtype=np.float16)[held]
        cols[F.EXTRINSICS_KEY.format(camera=cam)] = np.asarray(c["extrinsics"], dtype=np.float32)[held]
        cols[F.INTRINSICS_KEY.format(camera=cam)] = np.broadcast_to(np.asarray(c["intrinsics"], np.float64), (T, 3, 3))
    return cols, videos


def _index_columns(T: int, fps: int, episode: int, start: int, task: int) -> dict[str, np.ndarray]:
    return {
        "timestamp": (np.arange(T) / fps).astype(np.float32),
        "frame_index": np.arange(T, dtype=np.int64),
        "episode_index": np.full(T, episode, dtype=np.int64),
        "index": np.arange(start, start + T, dtype=np.int64),
        "task_index": np.full(T, task, dtype=np.int64),
    }


def export_store(
    store_path: str | Path,
    out: str | Path,
    fmt: str = "lerobot-v3",
    fps: int | None = None,
    codec: str = DEFAULT_CODEC,
    crf: int = DEFAULT_CRF,
    on_episode: Callable[[int, int], None] | None = None,
) -> ExportReport:
    """Write the store at ``store_path`` as a LeRobotDataset in ``out`` (``fmt``: one of :data:`FORMATS`)."""
    if fmt not in FORMATS:
        raise DatasetError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")
    store = EpisodeStore.open(store_path)
    names = store.episode_names()
    if not names:
        raise DatasetError(f"{store.path} holds no complete episode; nothing to export")
    out = Path(out)
    meta, robot = store.meta, _robot(store)
    fps = int(fps or F.FPS.get(meta["robot"], 0))
    if fps <= 0:
        raise DatasetError(f"the control rate of robot {meta['robot']!r} is not known; pass --fps")
    gripper_range = F.GRIPPER_RANGE.get(meta["robot"], 1.0)
    cameras, size = list(meta.get("cameras", [])), int(meta["image_size"])
    features = {**F.step_features(robot, gripper_range)}
    for cam in cameras:
        features.update(F.camera_features(cam, size, fps, CODEC_NAMES.get(codec, codec)))
    features.update(F.DEFAULT_FEATURES)

    with staged_dir(out) as staging:
        staging.mkdir(parents=True)
        writer = (_V3Writer if fmt == "lerobot-v3" else _V21Writer)(staging, features, cameras, fps, size, codec, crf)
        tasks: dict[str, int] = {}
        for i, name in enumerate(names):
            ep = store.read(name, cameras=True)
            task = tasks.setdefault(ep.instruction, len(tasks))
            cols, videos = episode_frames(ep, robot, cameras, gripper_range)
            cols.update(_index_columns(ep.length, fps, i, writer.frames, task))
            writer.add(i, ep, cols, videos)
            if on_episode:
                on_episode(i + 1, len(names))
        info = {
            "codebase_version": writer.version,
            "robot_type": meta["robot"],
            "total_episodes": len(names),
            "total_frames": writer.frames,
            "total_tasks": len(tasks),
            "chunks_size": CHUNKS_SIZE,
            "fps": fps,
            "splits": {"train": f"0:{len(names)}"},
            **writer.info_paths(),
            "features": features,
            "kstar": {
                "task": meta["task"],
                "robot": meta["robot"],
                "cameras": cameras,
                "image_size": size,
                "frame_stride": meta["frame_stride"],
                "gripper_range": gripper_range,
                "schema_version": meta["schema_version"],
                "kstar_version": __version__,
            },
        }
        writer.finish(tasks, info)
    size_bytes = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    return ExportReport(str(out), fmt, len(names), writer.frames, cameras, fps, codec, size_bytes)


class _Writer:
    """What both layouts share: feature statistics, the episodes' metadata rows, the info file."""

    version = ""

    def __init__(self, root: Path, features: dict, cameras: list[str], fps: int, size: int, codec: str, crf: int):
        self.root, self.features, self.cameras = root, features, cameras
        self.fps, self.size, self.codec, self.crf = fps, size, codec, crf
        self.frames = 0
        self.episodes: list[dict] = []
        self.stats = {k: FeatureStats(feature_kind(f)) for k, f in features.items()}

    def _add_stats(self, stats: dict[str, FeatureStats], cols: dict, videos: dict, recorded: np.ndarray) -> None:
        for key, values in cols.items():
            stats[key].add(values)
        for cam, frames in videos.items():
            stats[F.IMAGE_KEY.format(camera=cam)].add(frames[recorded])

    def _episode_meta(self, i: int, ep, length: int) -> dict:
        return {
            "episode_index": i,
            "tasks": [ep.instruction],
            "length": length,
            "kstar_seed": int(ep.seed),
            "kstar_keyframes": [int(k) for k in ep.keyframes],
        }

    def _write_info(self, info: dict) -> None:
        (self.root / "meta").mkdir(parents=True, exist_ok=True)
        (self.root / "meta" / "info.json").write_text(json.dumps(info, indent=2))


class _V3Writer(_Writer):
    version = "v3.0"

    def __init__(self, *args):
        super().__init__(*args)
        self.data_file, self.data_bytes, self.data_tables = 0, 0, []
        self.video_file = {c: 0 for c in self.cameras}
        self.video_frames = {c: 0 for c in self.cameras}
        self.videos: dict[str, VideoWriter] = {}

    def _data_path(self, file: int) -> Path:
        return self.root / f"data/chunk-{file // CHUNKS_SIZE:03d}/file-{file % CHUNKS_SIZE:03d}.parquet"

    def _video_path(self, cam: str, file: int) -> Path:
        key = F.IMAGE_KEY.format(camera=cam)
        return self.root / f"videos/{key}/chunk-{file // CHUNKS_SIZE:03d}/file-{file % CHUNKS_SIZE:03d}.mp4"

    def _flush_data(self) -> None:
        if self.data_tables:
            merged = {k: np.concatenate([t[k] for t in self.data_tables]) for k in self.data_tables[0]}
            write_table(self._data_path(self.data_file), merged, self.features)
            self.data_file, self.data_bytes, self.data_tables = self.data_file + 1, 0, []

    def add(self, i: int, ep, cols: dict, videos: dict) -> None:
        T = ep.length
        self._add_stats(self.stats, cols, videos, cols[F.FRAME_RECORDED] > 0)
        row = self._episode_meta(i, ep, T)
        nbytes = sum(np.asarray(v).nbytes for v in cols.values())
        if self.data_tables and self.data_bytes + nbytes > DATA_FILE_MB * 2**20:
            self._flush_data()
        row.update({
            "data/chunk_index": self.data_file // CHUNKS_SIZE,
            "data/file_index": self.data_file % CHUNKS_SIZE,
            "dataset_from_index": self.frames,
            "dataset_to_index": self.frames + T,
        })  # fmt: skip
        self.data_tables.append(cols)
        self.data_bytes += nbytes
        for cam, frames in videos.items():
            path = self._video_path(cam, self.video_file[cam])
            if cam in self.videos and path.stat().st_size > VIDEO_FILE_MB * 2**20:
                self.videos.pop(cam).close()
                self.video_file[cam] += 1
                self.video_frames[cam] = 0
            if cam not in self.videos:
                self.videos[cam] = VideoWriter(self._video_path(cam, self.video_file[cam]), self.fps, self.size,
                                               self.codec, self.crf)  # fmt: skip
            key, start = F.IMAGE_KEY.format(camera=cam), self.video_frames[cam]
            self.videos[cam].write(frames)
            self.video_frames[cam] += T
            row.update({
                f"videos/{key}/chunk_index": self.video_file[cam] // CHUNKS_SIZE,
                f"videos/{key}/file_index": self.video_file[cam] % CHUNKS_SIZE,
                f"videos/{key}/from_timestamp": start / self.fps,
                f"videos/{key}/to_timestamp": (start + T) / self.fps,
            })  # fmt: skip
        row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = 0, 0
        self.episodes.append(row)
        self.frames += T

    def info_paths(self) -> dict:
        return {
            "data_files_size_in_mb": DATA_FILE_MB,
            "video_files_size_in_mb": VIDEO_FILE_MB,
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
            if self.cameras
            else None,
        }

    def finish(self, tasks: dict[str, int], info: dict) -> None:
        import pandas as pd

        self._flush_data()
        for v in self.videos.values():
            v.close()
        meta = self.root / "meta"
        (meta / "episodes/chunk-000").mkdir(parents=True, exist_ok=True)
        pd.DataFrame(self.episodes).to_parquet(meta / "episodes/chunk-000/file-000.parquet", index=False)
        pd.DataFrame({"task_index": list(tasks.values())}, index=list(tasks)).to_parquet(meta / "tasks.parquet")
        (meta / "stats.json").write_text(json.dumps({k: s.to_dict() for k, s in self.stats.items()}))
        self._write_info(info)


class _V21Writer(_Writer):
    version = "v2.1"

    def add(self, i: int, ep, cols: dict, videos: dict) -> None:
        chunk = i // CHUNKS_SIZE
        write_table(self.root / f"data/chunk-{chunk:03d}/episode_{i:06d}.parquet", cols, self.features)
        for cam, frames in videos.items():
            key = F.IMAGE_KEY.format(camera=cam)
            path = self.root / f"videos/chunk-{chunk:03d}/{key}/episode_{i:06d}.mp4"
            with VideoWriter(path, self.fps, self.size, self.codec, self.crf) as w:
                w.write(frames)
        own = {k: FeatureStats(feature_kind(f)) for k, f in self.features.items()}
        self._add_stats(own, cols, videos, cols[F.FRAME_RECORDED] > 0)
        self._add_stats(self.stats, cols, videos, cols[F.FRAME_RECORDED] > 0)
        row = self._episode_meta(i, ep, ep.length)
        row["stats"] = {k: s.to_dict(quantiles=False) for k, s in own.items()}
        self.episodes.append(row)
        self.frames += ep.length

    def info_paths(self) -> dict:
        n = len(self.episodes)
        return {
            "total_chunks": max(1, math.ceil(n / CHUNKS_SIZE)),
            "total_videos": n * len(self.cameras),
            "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
            if self.cameras
            else None,
        }

    def finish(self, tasks: dict[str, int], info: dict) -> None:
        meta = self.root / "meta"
        meta.mkdir(parents=True, exist_ok=True)
        with open(meta / "episodes.jsonl", "w") as f:
            for row in self.episodes:
                f.write(json.dumps({k: v for k, v in row.items() if k != "stats"}) + "\n")
        with open(meta / "episodes_stats.jsonl", "w") as f:
            for row in self.episodes:
                f.write(json.dumps({"episode_index": row["episode_index"], "stats": row["stats"]}) + "\n")
        with open(meta / "tasks.jsonl", "w") as f:
            for task, index in tasks.items():
                f.write(json.dumps({"task_index": index, "task": task}) + "\n")
        (meta / "stats.json").write_text(json.dumps({k: s.to_dict(quantiles=False) for k, s in self.stats.items()}))
        self._write_info(info)
