"""Videos of episodes: frames of one camera every k control steps, written as MP4 (imageio/ffmpeg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kstar.sim.mujoco_task import MujocoTask


class VideoRecorder:
    """Collect frames from ``env`` (call :meth:`capture` as an executor ``on_step`` hook)."""

    def __init__(self, env: MujocoTask, cameras=("front", "overhead"), size: int = 256, every: int = 2):
        self.env = env
        self.cameras = tuple(cameras)
        self.size = size
        self.every = every
        self.frames: list[np.ndarray] = []
        self._count = 0

    def capture(self, _info=None) -> None:
        self._count += 1
        if self._count % self.every:
            return
        frames = self.env.render(self.cameras, size=self.size)
        self.frames.append(np.concatenate([frames[c].rgb for c in self.cameras], axis=1))

    def save(self, path: str | Path, fps: int = 10) -> Path:
        import imageio.v2 as imageio  # videos only

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if not self.frames:
            raise ValueError("no frames were captured")
        imageio.mimwrite(path, self.frames, fps=fps, macro_block_size=1)
        return path
