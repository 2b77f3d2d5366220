"""The demonstrations a training dataset serves from: :class:`EpisodeSet`, and :class:`ImageIndex`.

Both sample datasets (:class:`~kstar.data.dataset.KeyframeDataset` for the keyframe policies,
:class:`~kstar.data.dense.DenseJointDataset` for DP-J) hold an :class:`EpisodeSet` instead of deriving
one from the other: the stores opened and checked against the data spec and the robot, the episodes
read (their keyframes merged when ``keyframe_merge`` asks), each episode's raw state vectors, the
normalisation statistics (computed here, or a checkpoint's), and the frame caches of ``rgbd`` data.
A dataset (an :class:`EpisodeSamples`) then only decides which steps are samples (``index``), which
frames each holds (``image_steps``) and what it serves (``item``); :class:`ImageIndex` serves the camera
frames of those samples, batched, from the caches (or decoded per sample without them).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from kstar.data.frames import FrameCache, stack_views
from kstar.data.keyframes import drop_start_keyframes, merge_close_keyframes
from kstar.data.normalize import Normalizer
from kstar.data.observation import step_state
from kstar.data.spec import DataSpec
from kstar.data.store import Episode, EpisodeStore
from kstar.exceptions import DatasetError

#: Smallest standard deviation of a state feature (m, rad, or unitless rotation components). Features
#: that barely vary in the demonstrations (a tool orientation every demo keeps, an object that stays
#: put) would otherwise turn a 5 mm or 0.5 degree deviation in closed loop into tens of standard
#: deviations: with a floor of 1e-4, sweep_dustpan's state reached |z| = 31 after one decision.
STATE_STD_FLOOR = 0.02


def episode_states(ep: Episode, object_state: bool = True) -> np.ndarray:
    """The raw :func:`~kstar.data.observation.state_vector` of every step of ``ep``, ``[T, S]``; without
    the object state when ``object_state`` is False (which then is never read)."""
    return np.stack([step_state(ep.steps, i, object_state) for i in range(ep.length)])


def compute_normalizer(
    episodes: Sequence[Episode], robot, task: str, states: Sequence[np.ndarray] | None = None
) -> Normalizer:
    """Statistics of ``episodes``; ``states`` (their :func:`episode_states`) when already computed."""
    states = np.concatenate(states if states is not None else [episode_states(e) for e in episodes])
    std = np.maximum(states.astype(np.float64).std(axis=0), STATE_STD_FLOOR)
    return Normalizer(
        position_low=robot.workspace_bounds[0].tolist(),
        position_high=robot.workspace_bounds[1].tolist(),
        joint_low=robot.lower.tolist(),
        joint_high=robot.upper.tolist(),
        joint_continuous=[bool(c) for c in getattr(robot, "continuous", [])],
        state_mean=states.mean(axis=0).tolist(),
        state_std=std.tolist(),
        task=task,
        robot=robot.name,
        episodes=len(episodes),
    )


class EpisodeSet:
    """The episodes of one or more stores (several = multi-task), as a data spec and a robot need them."""

    def __init__(
        self,
        stores: Sequence[str | Path] | str | Path,
        spec: DataSpec,
        robot,
        episodes: Sequence[int] | None = None,
        normalizer: Normalizer | None = None,
        task: str | None = None,
        cache: bool = True,
        memory_limit: int | None = None,
    ):
        """``episodes``: indices to keep (over all stores, in order); ``cache``: decode every frame once
        (:class:`~kstar.data.frames.FrameCache`), else per sample."""
        paths = [stores] if isinstance(stores, str | Path) else list(stores)
        self.spec, self.robot, self.memory_limit = spec, robot, memory_limit
        self.stores = [EpisodeStore.open(p, robot=robot.name, task=task if len(paths) == 1 else None) for p in paths]
        if spec.obs_mode not in ("lowdim", "rgbd"):
            raise DatasetError(f"obs_mode must be 'lowdim' or 'rgbd', got {spec.obs_mode!r}")
        if spec.obs_mode == "rgbd":
            self._check_cameras()
        self.episodes: list[Episode] = []
        self.sources: list[tuple[int, str]] = []  # (store index, episode name) of each episode
        for k, s in enumerate(self.stores):
            self._read_store(k, s)
        if episodes is not None:
            keep = list(episodes)
            if max(keep, default=-1) >= len(self.episodes):
                raise DatasetError(f"episode index {max(keep)} out of range ({len(self.episodes)} episodes)")
            self.episodes = [self.episodes[i] for i in keep]
            self.sources = [self.sources[i] for i in keep]
        self.tasks = sorted({e.task for e in self.episodes})
        self.states = [episode_states(e, spec.object_state) for e in self.episodes]
        self.normalizer = normalizer or compute_normalizer(self.episodes, robot, ",".join(self.tasks), self.states)
        self.frame_pos = [{int(s): j for j, s in enumerate(ep.frame_steps)} for ep in self.episodes]
        self.cached = cache
        self.caches: list[FrameCache] = []
        if spec.obs_mode == "rgbd" and cache:
            self.caches = [self._build_cache(k) for k in range(len(self.stores))]

    def _check_cameras(self) -> None:
        for s in self.stores:
            missing = [c for c in self.spec.cameras if c not in s.meta["cameras"]]
            if missing:
                raise DatasetError(f"{s.path} has no camera(s) {', '.join(missing)}; collect with --cameras")
            if s.meta["image_size"] != self.spec.image_size:
                raise DatasetError(
                    f"{s.path} holds {s.meta['image_size']} px images, the config asks {self.spec.image_size}"
                )

    def _read_store(self, k: int, store: EpisodeStore) -> None:
        names = store.episode_names()
        if not names:
            raise DatasetError(f"{store.path} holds no complete episode; collect demos first")
        seeds: dict[int, str] = {}
        for n in names:
            ep = store.read(n, cameras=False)
            if ep.seed in seeds:  # a copied episode would be trained on twice
                raise DatasetError(
                    f"{store.path}: episode {n} repeats seed {ep.seed} of episode {seeds[ep.seed]}; "
                    "`kstar collect --resume` moves it to quarantine/"
                )
            seeds[ep.seed] = n
            if ep.steps["joint_positions"].shape[1] != self.robot.n_joints:
                raise DatasetError(
                    f"{store.path}: episode {n} has {ep.steps['joint_positions'].shape[1]} joints, robot "
                    f"{self.robot.name} has {self.robot.n_joints}"
                )
            if self.spec.object_state and "object_state" not in ep.steps:
                raise DatasetError(
                    f"{store.path}: episode {n} has no object state (a robot's recording); this config reads "
                    "the simulator's objects: train it with --config cpu or paper"
                )
            if self.spec.keyframe_merge > 0:
                tips, grips, bar = ep.steps["tool_poses"][..., :3], ep.steps["gripper_open"], self.spec.keyframe_merge
                keys = merge_close_keyframes(ep.keyframes, tips, grips, bar)
                if self.spec.keyframe_merge_start:
                    keys = drop_start_keyframes(keys, tips, grips, bar)
                ep = dataclasses.replace(ep, keyframes=np.asarray(keys, dtype=ep.keyframes.dtype))
            self.episodes.append(ep)
            self.sources.append((k, n))

    def _episodes_of(self, k: int) -> list[int]:
        return [e for e, (store, _) in enumerate(self.sources) if store == k]

    def _build_cache(self, k: int) -> FrameCache:
        mine = self._episodes_of(k)
        return FrameCache.build(
            self.stores[k],
            [self.sources[e][1] for e in mine],
            [len(self.episodes[e].frame_steps) for e in mine],
            self.spec.cameras,
            self.spec.image_size,
            self.memory_limit,
        )

    def frame_rows(self) -> list[int]:
        """Per episode, the cache row of its first frame within its store's cache."""
        first = [0] * len(self.episodes)
        for k in range(len(self.stores)):
            mine = self._episodes_of(k)
            starts = np.cumsum([0] + [len(self.episodes[e].frame_steps) for e in mine])
            for i, e in enumerate(mine):
                first[e] = int(starts[i])
        return first

    def decode(self, e_idx: int, step: int) -> tuple[np.ndarray, np.ndarray]:
        """Uncached: ``rgb [C, 3, H, W]`` uint8 and ``points`` float16 of one stored frame, read from the store."""
        k, name = self.sources[e_idx]
        frames = self.stores[k].read_frames(name, self.spec.cameras, frame=self.frame_pos[e_idx][step])
        keys = ("rgb", "depth", "intrinsics", "extrinsics")
        return stack_views([tuple(frames[c][key] for key in keys) for c in self.spec.cameras])


class ImageIndex:
    """The camera frames of a dataset's samples: ``frames[i]`` lists the ``(episode, step)`` s whose frames
    sample ``i`` holds (oldest first), all from one episode."""

    def __init__(self, data: EpisodeSet, frames: Sequence[Sequence[tuple[int, int]]]):
        self.data, self.frames = data, [list(f) for f in frames]
        first = data.frame_rows()
        rows = []
        for sample in self.frames:
            try:
                rows.append([first[e] + data.frame_pos[e][t] for e, t in sample])
            except KeyError as exc:
                e = sample[0][0]
                raise DatasetError(
                    f"{data.stores[data.sources[e][0]].path}: episode {data.sources[e][1]} has no camera "
                    f"frame at step {exc}; re-collect it"
                ) from None
        self.rows = np.asarray(rows, dtype=np.int64).reshape(len(self.frames), -1)
        self.store = np.asarray([data.sources[f[0][0]][0] for f in self.frames], dtype=np.int64)

    def images(self, indices) -> dict[str, torch.Tensor]:
        """Raw ``rgb`` (uint8) and ``points`` (float16, metres) ``[B, T C, 3, H, W]`` of samples ``indices``."""
        indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        data = self.data
        t, c, size = self.rows.shape[1], len(data.spec.cameras), data.spec.image_size
        shape = (len(indices), t * c, 3, size, size)
        if data.cached:
            rgb, pts = torch.empty(shape, dtype=torch.uint8), torch.empty(shape, dtype=torch.float16)
            stores = self.store[indices]
            for k in np.unique(stores):
                sel = np.flatnonzero(stores == k)
                r, p = data.caches[k].gather(self.rows[indices[sel]].reshape(-1))
                rgb[sel] = r.reshape(len(sel), t * c, 3, size, size)
                pts[sel] = p.reshape(len(sel), t * c, 3, size, size)
            return {"rgb": rgb, "points": pts}
        decoded = [[data.decode(e, s) for e, s in self.frames[i]] for i in indices]
        rgb = torch.from_numpy(np.stack([np.concatenate([d[0] for d in row]) for row in decoded]))
        pts = torch.from_numpy(np.stack([np.concatenate([d[1] for d in row]) for row in decoded]))
        return {"rgb": rgb, "points": pts}


class EpisodeSamples(Dataset):
    """What both sample datasets share: an :class:`EpisodeSet` (``self.data``), the samples ``index`` of
    ``(episode, step)`` pairs, and their images. Subclasses define ``sample_index``, ``image_steps``
    and ``item``."""

    def __init__(
        self,
        stores: Sequence[str | Path] | str | Path,
        spec: DataSpec,
        robot,
        episodes: Sequence[int] | None = None,
        normalizer: Normalizer | None = None,
        **options,
    ):
        """The :class:`EpisodeSet` of ``stores`` (``options``: its ``task``, ``cache``, ``memory_limit``),
        then the samples the subclass picks (:meth:`sample_index`) and their frame rows."""
        self.data = EpisodeSet(stores, spec, robot, episodes, normalizer, **options)
        self.spec, self.robot = spec, robot
        self.index: list[tuple[int, int]] = self.sample_index()
        self.index_images()

    # the episode set's parts, as the trainer and the tests read them
    episodes = property(lambda self: self.data.episodes)
    stores = property(lambda self: self.data.stores)
    tasks = property(lambda self: self.data.tasks)
    normalizer = property(lambda self: self.data.normalizer)
    caches = property(lambda self: self.data.caches)
    _states = property(lambda self: self.data.states)

    def sample_index(self) -> list[tuple[int, int]]:
        """The ``(episode, step)`` of every sample."""
        raise NotImplementedError

    def image_steps(self, e_idx: int, step: int) -> list[int]:
        """The steps whose camera frames the sample at ``step`` of episode ``e_idx`` holds, oldest first."""
        raise NotImplementedError

    def item(self, idx: int) -> dict:
        raise NotImplementedError

    def index_images(self) -> None:
        """Frame rows of every sample's images (call again after changing ``self.index``)."""
        if self.spec.obs_mode == "rgbd":
            self._images = ImageIndex(self.data, [[(e, t) for t in self.image_steps(e, s)] for e, s in self.index])

    def images(self, indices) -> dict[str, torch.Tensor]:
        """Raw ``rgb`` (uint8), ``points`` (float16, metres) ``[B, T C, 3, H, W]`` of samples ``indices``
        (oldest frame first), as :func:`~kstar.data.observation.raw_observation` has them."""
        return self._images.images(indices)

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, idx: int) -> dict:
        sample = self.item(idx)
        if self.spec.obs_mode == "rgbd":
            sample.update({k: v[0] for k, v in self.images([idx]).items()})
        return sample
