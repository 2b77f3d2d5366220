"""Camera frames as the policy sees them, and the frame cache that decodes each stored frame once.

The image input contract (paper Sec. 3.2 / appendix B.1: each camera's RGB and its world point map),
shared by training and evaluation so that the same simulator state gives the same input:

- ``rgb``: the rendered ``uint8`` image, as float in ``[0, 1]``, channels first;
- ``points``: world XYZ of every pixel from the depth image and the camera's calibration, with the
  depth rounded to float16 and the extrinsics to float32 (as the episode store keeps them) and the
  points rounded to float16, then
  mapped from the workspace box to ``[-1, 1]`` (:meth:`~kstar.data.normalize.Normalizer.positions`)
  and, with ``clip = c > 0`` (``PolicyConfig.point_clip``), clamped to ``[-c, c]``: pixels far outside
  the workspace carry nothing to manipulate, and unclamped they can swamp the input (gym-aloha's
  background renders at its 83 m far plane, i.e. normalised values near 200 beside the table's 1).

:class:`FrameCache` holds the decoded frames of a set of episodes, channels first:
``rgb [F, C, 3, H, W]`` uint8 and ``points [F, C, 3, H, W]`` float16 (world metres), i.e.
``3 * C * H * W * 3`` bytes per frame (83 KB for one 96 px camera, 147 KB for one 128 px camera).
It lives in memory when it takes at most ``memory_limit`` bytes (default: a quarter of the machine's
RAM, ``KSTAR_FRAME_CACHE_GB`` overrides), else in memory-mapped ``.npy`` files under
``STORE/frame_cache/KEY/``, written once (the ``complete`` marker last) and reused by later runs.
Reading a sample is then a slice of two arrays instead of about 30 zarr reads and a depth unprojection.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Sequence

import numpy as np
import torch

from kstar.data.store import EpisodeStore
from kstar.exceptions import DatasetError

CACHE_DIR = "frame_cache"


def depth_to_points(depth: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray, dtype=np.float32) -> np.ndarray:
    """World coordinates ``[..., H, W, 3]`` of every pixel of depth images ``[..., H, W]``.

    ``extrinsics`` is one ``[4, 4]`` for every image or ``[..., 4, 4]``, one per image.
    """
    h, w = depth.shape[-2:]
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    pix = np.stack([u, v, np.ones_like(u)], axis=-1).astype(np.float64)
    rays = pix @ np.linalg.inv(intrinsics).T  # [H, W, 3], z = 1
    cam = rays * depth[..., None]
    ext = np.asarray(extrinsics)
    if ext.ndim == 2:
        world = cam @ ext[:3, :3].T + ext[:3, 3]
    else:
        world = np.einsum("...hwj,...ij->...hwi", cam, ext[..., :3, :3]) + ext[..., None, None, :3, 3]
    return world.astype(dtype)


def points_from_depth(depth: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray) -> np.ndarray:
    """World XYZ ``[F, H, W, 3]`` float16 of depth images ``[F, H, W]`` (depth rounded to float16 and
    extrinsics to float32 first, as stored).

    ``extrinsics`` is ``[F, 4, 4]`` (camera-to-world, OpenCV axes) or one ``[4, 4]`` for every frame.
    """
    depth = np.asarray(depth).astype(np.float16).astype(np.float64)
    if depth.ndim == 2:
        depth = depth[None]
    ext = np.asarray(extrinsics).astype(np.float32).astype(np.float64)
    ext = np.broadcast_to(ext, (depth.shape[0], 4, 4)) if ext.ndim == 2 else ext
    return depth_to_points(depth, intrinsics, ext, dtype=np.float16)


def image_input(
    rgb: torch.Tensor, points: torch.Tensor, normalizer, clip: float = 0.0
) -> tuple[torch.Tensor, torch.Tensor]:
    """Policy input from ``uint8`` RGB and float16 world points, both ``[..., 3, H, W]`` (see module doc)."""
    pts = normalizer.positions(points.float(), dim=-3)
    return rgb.float().mul_(1 / 255), pts.clamp_(-clip, clip) if clip > 0 else pts


def stack_views(views: Sequence[tuple]) -> tuple[np.ndarray, np.ndarray]:
    """``rgb [C, 3, H, W]`` uint8 and ``points [C, 3, H, W]`` float16 of one frame of C cameras, each
    given as ``(rgb [H, W, 3], depth [H, W], intrinsics, extrinsics [4, 4])``."""
    rgb = np.stack([v[0].transpose(2, 0, 1) for v in views])
    pts = np.stack([points_from_depth(v[1], v[2], v[3])[0] for v in views]).transpose(0, 3, 1, 2)
    return rgb, np.ascontiguousarray(pts)


def camera_arrays(frames: dict, cameras: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """:func:`stack_views` of freshly rendered ``CameraFrame`` s (closed loop)."""
    return stack_views([(f.rgb, f.depth, f.intrinsics, f.extrinsics) for f in (frames[c] for c in cameras)])


def default_memory_limit() -> int:
    """Bytes a frame cache may take in memory: ``KSTAR_FRAME_CACHE_GB``, else a quarter of the RAM."""
    if os.environ.get("KSTAR_FRAME_CACHE_GB"):
        return int(float(os.environ["KSTAR_FRAME_CACHE_GB"]) * 2**30)
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 4
    except (ValueError, OSError, AttributeError):
        return 4 * 2**30


class FrameCache:
    """Decoded frames of some episodes of one store: row ``offsets[e] + j`` is episode e's j-th frame."""

    def __init__(self, rgb: np.ndarray, points: np.ndarray, offsets: list[int], location: str):
        self.rgb, self.points, self.offsets, self.location = rgb, points, offsets, location

    @property
    def nbytes(self) -> int:
        return int(self.rgb.nbytes + self.points.nbytes)

    @classmethod
    def build(
        cls,
        store: EpisodeStore,
        names: Sequence[str],
        frame_counts: Sequence[int],
        cameras: Sequence[str],
        image_size: int,
        memory_limit: int | None = None,
    ) -> FrameCache:
        """Decode the frames of episodes ``names`` (with ``frame_counts`` frames each) of ``store``."""
        total = int(sum(frame_counts))
        shape = (total, len(cameras), 3, image_size, image_size)
        need = total * len(cameras) * 3 * image_size * image_size * 3
        limit = default_memory_limit() if memory_limit is None else memory_limit
        offsets = [0, *np.cumsum(frame_counts).tolist()][:-1]
        if need <= limit:
            rgb, pts = np.empty(shape, np.uint8), np.empty(shape, np.float16)
            cls._fill(store, names, cameras, offsets, rgb, pts)
            return cls(rgb, pts, offsets, "memory")
        key = hashlib.sha1(json.dumps([list(names), list(cameras), image_size]).encode()).hexdigest()[:16]
        folder = store.path / CACHE_DIR / key
        if not (folder / "complete").exists():
            shutil.rmtree(folder, ignore_errors=True)  # a cache a killed run left half-written
            # built aside and renamed into place, so that processes building it at once (DDP) do not mix
            part = folder.with_name(f"{key}.part-{os.getpid()}")
            shutil.rmtree(part, ignore_errors=True)
            try:
                part.mkdir(parents=True)
                rgb = np.lib.format.open_memmap(part / "rgb.npy", "w+", np.uint8, shape)
                pts = np.lib.format.open_memmap(part / "points.npy", "w+", np.float16, shape)
            except OSError as exc:
                raise DatasetError(
                    f"the frame cache needs {need / 2**30:.1f} GB, more than the {limit / 2**30:.1f} GB allowed in "
                    f"memory, and {part.parent} cannot be written ({exc.strerror}); free disk space or raise "
                    "KSTAR_FRAME_CACHE_GB"
                ) from exc
            cls._fill(store, names, cameras, offsets, rgb, pts)
            rgb.flush()
            pts.flush()
            del rgb, pts
            (part / "complete").write_text(json.dumps({"episodes": list(names), "cameras": list(cameras)}))
            try:
                os.rename(part, folder)
            except OSError:  # another process finished first: use its copy
                shutil.rmtree(part, ignore_errors=True)
        rgb = np.load(folder / "rgb.npy", mmap_mode="r")
        pts = np.load(folder / "points.npy", mmap_mode="r")
        if rgb.shape != shape or pts.shape != shape:
            raise DatasetError(f"{folder} holds frames of another shape; delete it and rerun")
        return cls(rgb, pts, offsets, str(folder))

    @staticmethod
    def _fill(store, names, cameras, offsets, rgb: np.ndarray, pts: np.ndarray) -> None:
        for name, start in zip(names, offsets, strict=True):
            frames = store.read_frames(name, cameras)
            for c, cam in enumerate(cameras):
                f = frames[cam]
                n = len(f["rgb"])
                rgb[start : start + n, c] = f["rgb"].transpose(0, 3, 1, 2)
                p = points_from_depth(f["depth"], f["intrinsics"], f["extrinsics"])
                pts[start : start + n, c] = p.transpose(0, 3, 1, 2)

    def gather(self, rows: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """``rgb`` uint8 and ``points`` float16 tensors ``[len(rows), C, 3, H, W]``."""
        return torch.from_numpy(np.ascontiguousarray(self.rgb[rows])), torch.from_numpy(
            np.ascontiguousarray(self.points[rows])
        )
