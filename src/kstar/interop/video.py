"""Camera frames to and from MP4 through PyAV (FFmpeg), as LeRobotDataset stores them.

The encoder follows LeRobot's defaults where they matter to its readers: ``yuv420p``, a keyframe
every 2 frames (``g=2``, so any frame decodes quickly), presentation timestamps ``i / fps``. The codec
is AV1 (``libsvtav1``, LeRobot's default) unless asked otherwise; its quality is set by ``crf`` (lower
is better, LeRobot's 30 by default; the export uses 20). Frames decode within the codec's error, which
``docs/interop.md`` states as measured.
"""

from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path

import numpy as np

from kstar.exceptions import DatasetError

DEFAULT_CODEC = "libsvtav1"
DEFAULT_CRF = 20
#: FFmpeg encoder -> the codec name LeRobot records in ``video.codec``
CODEC_NAMES = {"libsvtav1": "av1", "libaom-av1": "av1", "libx264": "h264", "h264": "h264", "libx265": "hevc"}


def _av():
    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its banner and settings at info level otherwise
    try:
        import av
    except ImportError as exc:  # pragma: no cover - a dependency of kstar
        raise DatasetError("PyAV is needed to read or write videos: pip install av") from exc
    return av


class VideoWriter:
    """One MP4 of ``size`` x ``size`` RGB frames at ``fps``; :meth:`write` appends frames ``[F, H, W, 3]``."""

    def __init__(self, path: str | Path, fps: int, size: int, codec: str = DEFAULT_CODEC, crf: int = DEFAULT_CRF):
        av = _av()
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.frames = 0
        self._container = av.open(str(self.path), mode="w")
        try:
            options = {"g": "2", "crf": str(crf)}
            if codec == "libsvtav1":
                options["preset"] = "8"
            self._stream = self._container.add_stream(codec, rate=fps, options=options)
        except Exception as exc:  # noqa: BLE001 - an encoder this FFmpeg lacks
            self._container.close()
            raise DatasetError(f"video codec {codec!r} is not available in this PyAV ({exc}); choose another") from None
        self._stream.width = self._stream.height = int(size)
        self._stream.pix_fmt = "yuv420p"
        self._stream.time_base = Fraction(1, int(fps))

    def write(self, frames: np.ndarray) -> None:
        av = _av()
        for rgb in np.asarray(frames, dtype=np.uint8):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
            frame.pts = self.frames
            for packet in self._stream.encode(frame):
                self._container.mux(packet)
            self.frames += 1

    def close(self) -> None:
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_video(path: str | Path, start: float = 0.0, end: float | None = None, fps: int | None = None) -> np.ndarray:
    """The RGB frames ``[F, H, W, 3]`` of ``path`` whose timestamps lie in ``[start, end)`` (every frame
    when ``end`` is None); ``fps`` sets the half-frame tolerance of those bounds."""
    av = _av()
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: the video is missing")
    half = 0.5 / fps if fps else 1e-4
    out = []
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            if start > half:  # an episode inside a longer file: jump to the keyframe before it
                container.seek(int((start - half) / stream.time_base), stream=stream, backward=True)
            for frame in container.decode(stream):
                t = float(frame.pts * stream.time_base) if frame.pts is not None else float(frame.time)
                if t < start - half:
                    continue
                if end is not None and t >= end - half:
                    break
                out.append(frame.to_ndarray(format="rgb24"))
    except DatasetError:
        raise
    except Exception as exc:  # noqa: BLE001 - a truncated or foreign file
        raise DatasetError(f"{path}: the video is unreadable ({type(exc).__name__}: {exc})") from None
    if not out:
        raise DatasetError(f"{path}: no frames between {start:.3f} s and {end} s")
    return np.stack(out)
