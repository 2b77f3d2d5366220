"""The training dataset: keyframe-conditioned samples served exactly as the policy config asks.

A sample at step i of a demonstration (see ``docs/interfaces.md`` for every key and shape):

- observation at i, *raw* (the policy normalises it, :mod:`kstar.data.observation`): the low-dim state
  vector (joints, grippers, tool-tip poses, object state; an ``rgbd`` policy reads only its first
  :func:`proprio_dim` entries, the robot's own state) and, for ``obs_mode="rgbd"``, each camera's RGB
  (uint8) and world XYZ point map (float16) at i and at the ``image_history`` keyframes before it
  (:mod:`kstar.data.frames`: decoded once into a frame cache);
- ``joint_history [n+1, J]``: joints at the ``n`` previous keyframes before i and at i (the
  spatial-temporal graph's input), padded at the start with the first step's joints;
- targets: the next ``m`` keyframes after i (padded with the last keyframe): the commanded tool-tip
  positions (normalised to the workspace box), rotations (6-D), binary gripper states (1 = open)
  and commanded joints (normalised to their limits). Commanded, not measured: where an arm presses
  against an object the measured pose stops at the contact, and a policy copying it would not press.

Samples: every step before the last keyframe (``lowdim``), or every step with camera frames before the
last keyframe (``rgbd``: keyframes and every k-th step, the PerAct-style samples).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from kstar.data.frames import FrameCache, stack_views
from kstar.data.keyframes import merge_close_keyframes
from kstar.data.normalize import Normalizer
from kstar.data.observation import raw_observation
from kstar.data.rotations import matrix_to_rot6d, quat_to_matrix
from kstar.data.spec import DataSpec
from kstar.data.store import Episode, EpisodeStore
from kstar.exceptions import DatasetError

#: Smallest standard deviation of a state feature (m, rad, or unitless rotation components). Features
#: that barely vary in the demonstrations (a tool orientation every demo keeps, an object that stays
#: put) would otherwise turn a 5 mm or 0.5 degree deviation in closed loop into tens of standard
#: deviations: with a floor of 1e-4, sweep_dustpan's state reached |z| = 31 after one decision.
STATE_STD_FLOOR = 0.02


def state_vector(joints, gripper_open, tool_poses, object_state) -> np.ndarray:
    """The low-dim observation ``[J + 2 + 18 + K]``: joints, grippers, tool poses (pos + 6-D), objects."""
    tool = torch.as_tensor(np.asarray(tool_poses, dtype=np.float64))
    rot6d = matrix_to_rot6d(quat_to_matrix(tool[..., 3:])).numpy()
    return np.concatenate(
        [
            np.asarray(joints, dtype=np.float64).reshape(-1),
            np.asarray(gripper_open, dtype=np.float64).reshape(-1),
            np.concatenate([np.asarray(tool_poses)[..., :3], rot6d], axis=-1).reshape(-1),
            np.asarray(object_state, dtype=np.float64).reshape(-1),
        ]
    ).astype(np.float32)


def proprio_dim(n_joints: int) -> int:
    """Entries of :func:`state_vector` that are the robot's own state (joints, grippers, tool poses)."""
    return n_joints + 2 + 2 * 9


def episode_states(ep: Episode) -> np.ndarray:
    s = ep.steps
    return np.stack(
        [
            state_vector(s["joint_positions"][i], s["gripper_open"][i], s["tool_poses"][i], s["object_state"][i])
            for i in range(ep.length)
        ]
    )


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
        state_mean=states.mean(axis=0).tolist(),
        state_std=std.tolist(),
        task=task,
        robot=robot.name,
        episodes=len(episodes),
    )


def history_indices(keyframes: np.ndarray, step: int, n: int) -> list[int]:
    """Steps of the ``n`` keyframes before ``step`` (oldest first) and ``step`` itself; 0-padded at the start."""
    before = [int(k) for k in keyframes if k < step][-n:] if n > 0 else []
    return [0] * (n - len(before)) + before + [step]


def next_keyframes(keyframes: np.ndarray, step: int, m: int) -> list[int]:
    after = [int(k) for k in keyframes if k > step][:m]
    if not after:
        raise ValueError(f"no keyframe after step {step}")
    return after + [after[-1]] * (m - len(after))


class KeyframeDataset(Dataset):
    """Samples of one or more episode stores (several stores = multi-task training)."""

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
        """``cache``: decode every frame once (:class:`~kstar.data.frames.FrameCache`), else per sample."""
        paths = [stores] if isinstance(stores, str | Path) else list(stores)
        self.spec = spec
        self.robot = robot
        self.memory_limit = memory_limit
        self.stores = [EpisodeStore.open(p, robot=robot.name, task=task if len(paths) == 1 else None) for p in paths]
        if spec.obs_mode not in ("lowdim", "rgbd"):
            raise DatasetError(f"obs_mode must be 'lowdim' or 'rgbd', got {spec.obs_mode!r}")
        if spec.obs_mode == "rgbd":
            for s in self.stores:
                missing = [c for c in spec.cameras if c not in s.meta["cameras"]]
                if missing:
                    raise DatasetError(f"{s.path} has no camera(s) {', '.join(missing)}; collect with --cameras")
                if s.meta["image_size"] != spec.image_size:
                    raise DatasetError(
                        f"{s.path} holds {s.meta['image_size']} px images, the config asks {spec.image_size}"
                    )
        self.episodes: list[Episode] = []
        self._sources: list[tuple[int, str]] = []  # (store index, episode name) of each episode
        for k, s in enumerate(self.stores):
            names = s.episode_names()
            if not names:
                raise DatasetError(f"{s.path} holds no complete episode; collect demos first")
            for n in names:
                ep = s.read(n, cameras=False)
                if ep.steps["joint_positions"].shape[1] != robot.n_joints:
                    raise DatasetError(
                        f"{s.path}: episode {n} has {ep.steps['joint_positions'].shape[1]} joints, robot "
                        f"{robot.name} has {robot.n_joints}"
                    )
                if spec.keyframe_merge > 0:
                    keys = merge_close_keyframes(
                        ep.keyframes, ep.steps["tool_poses"][..., :3], ep.steps["gripper_open"], spec.keyframe_merge
                    )
                    ep = dataclasses.replace(ep, keyframes=np.asarray(keys, dtype=ep.keyframes.dtype))
                self.episodes.append(ep)
                self._sources.append((k, n))
        if episodes is not None:
            keep = list(episodes)
            if max(keep, default=-1) >= len(self.episodes):
                raise DatasetError(f"episode index {max(keep)} out of range ({len(self.episodes)} episodes)")
            self.episodes = [self.episodes[i] for i in keep]
            self._sources = [self._sources[i] for i in keep]
        self.tasks = sorted({e.task for e in self.episodes})
        self._states = [episode_states(e) for e in self.episodes]
        self.normalizer = normalizer or compute_normalizer(self.episodes, robot, ",".join(self.tasks), self._states)
        self.index: list[tuple[int, int]] = []
        for e_idx, ep in enumerate(self.episodes):
            if len(ep.keyframes) == 0:
                continue
            last = int(ep.keyframes[-1])
            steps = ep.frame_steps if spec.obs_mode == "rgbd" else np.arange(ep.length)
            self.index += [(e_idx, int(i)) for i in steps if i < last]
        self._frame_pos = [{int(s): j for j, s in enumerate(ep.frame_steps)} for ep in self.episodes]
        self.caches: list[FrameCache] = []
        self.cached = cache
        if spec.obs_mode == "rgbd" and cache:
            self.caches = [self._build_cache(k) for k in range(len(self.stores))]
        self.index_images()

    # ------------------------------------------------------------------ images
    def image_steps(self, e_idx: int, step: int) -> list[int]:
        """Steps whose frames a sample at ``step`` holds: ``image_history`` keyframes before it, then it."""
        return history_indices(self.episodes[e_idx].keyframes, step, self.spec.image_history)

    def _build_cache(self, k: int) -> FrameCache:
        mine = [e for e, (store, _) in enumerate(self._sources) if store == k]
        return FrameCache.build(
            self.stores[k],
            [self._sources[e][1] for e in mine],
            [len(self.episodes[e].frame_steps) for e in mine],
            self.spec.cameras,
            self.spec.image_size,
            self.memory_limit,
        )

    def index_images(self) -> None:
        """Frame-cache rows of every sample's images (call again after changing ``self.index``)."""
        if self.spec.obs_mode != "rgbd":
            return
        local = {}
        for k in range(len(self.stores)):
            mine = [e for e, (store, _) in enumerate(self._sources) if store == k]
            starts = np.cumsum([0] + [len(self.episodes[e].frame_steps) for e in mine])
            local.update({e: int(starts[i]) for i, e in enumerate(mine)})
        rows = []
        for e_idx, step in self.index:
            try:
                rows.append([local[e_idx] + self._frame_pos[e_idx][t] for t in self.image_steps(e_idx, step)])
            except KeyError as exc:
                raise DatasetError(
                    f"{self.stores[self._sources[e_idx][0]].path}: episode {self._sources[e_idx][1]} has no camera "
                    f"frame at step {exc}; re-collect it"
                ) from None
        self._image_rows = np.asarray(rows, dtype=np.int64).reshape(len(self.index), -1)
        self._image_store = np.asarray([self._sources[e][0] for e, _ in self.index], dtype=np.int64)

    def _decode(self, e_idx: int, step: int) -> tuple[np.ndarray, np.ndarray]:
        """Uncached: ``rgb [C, 3, H, W]`` uint8 and ``points`` float16 of one stored frame, read from the store."""
        k, name = self._sources[e_idx]
        frames = self.stores[k].read_frames(name, self.spec.cameras, frame=self._frame_pos[e_idx][step])
        keys = ("rgb", "depth", "intrinsics", "extrinsics")
        return stack_views([tuple(frames[c][key] for key in keys) for c in self.spec.cameras])

    def images(self, indices) -> dict[str, torch.Tensor]:
        """``rgb`` (uint8), ``points`` (float16, metres) ``[B, (h+1) C, 3, H, W]`` of samples ``indices``
        (oldest frame first), raw as :func:`~kstar.data.observation.raw_observation` has them."""
        indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        t, c, size = self._image_rows.shape[1], len(self.spec.cameras), self.spec.image_size
        shape = (len(indices), t * c, 3, size, size)
        if self.cached:
            rgb, pts = torch.empty(shape, dtype=torch.uint8), torch.empty(shape, dtype=torch.float16)
            stores = self._image_store[indices]
            for k in np.unique(stores):
                sel = np.flatnonzero(stores == k)
                r, p = self.caches[k].gather(self._image_rows[indices[sel]].reshape(-1))
                rgb[sel] = r.reshape(len(sel), t * c, 3, size, size)
                pts[sel] = p.reshape(len(sel), t * c, 3, size, size)
        else:
            decoded = [[self._decode(self.index[i][0], s) for s in self.image_steps(*self.index[i])] for i in indices]
            rgb = torch.from_numpy(np.stack([np.concatenate([d[0] for d in row]) for row in decoded]))
            pts = torch.from_numpy(np.stack([np.concatenate([d[1] for d in row]) for row in decoded]))
        return {"rgb": rgb, "points": pts}

    # ------------------------------------------------------------------ samples
    def __len__(self) -> int:
        return len(self.index)

    def item(self, idx: int) -> dict:
        """Sample ``idx`` without its images (:meth:`images` serves those, batched)."""
        e_idx, step = self.index[idx]
        ep, spec, norm = self.episodes[e_idx], self.spec, self.normalizer
        s = ep.steps
        hist = history_indices(ep.keyframes, step, spec.history)
        nxt = next_keyframes(ep.keyframes, step, spec.chunk)
        # targets are what the expert commanded at those keyframes: where an arm presses against an
        # object (the squeezed ball) the measured pose stops short of the commanded one
        tool = torch.as_tensor(s["commanded_tool_poses"][nxt], dtype=torch.float32)  # [m, 2, 7]
        return {
            **raw_observation(state=self._states[e_idx][step], joint_history=s["joint_positions"][hist]),
            "target_pos": norm.positions(tool[..., :3]),
            "target_rot6d": matrix_to_rot6d(quat_to_matrix(tool[..., 3:])),
            "target_gripper": torch.as_tensor(s["gripper_open"][nxt], dtype=torch.float32),
            "target_joints": norm.joints(torch.as_tensor(s["commanded_joints"][nxt], dtype=torch.float32)),
            "instruction": ep.instruction,
            "task": ep.task,
            "episode": e_idx,
            "step": step,
        }

    def __getitem__(self, idx: int) -> dict:
        sample = self.item(idx)
        if self.spec.obs_mode == "rgbd":
            sample.update({k: v[0] for k, v in self.images([idx]).items()})
        return sample
