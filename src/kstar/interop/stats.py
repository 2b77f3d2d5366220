"""Feature statistics as LeRobotDataset writes them (``meta/stats.json``, v2.1's per-episode stats).

Per feature: ``min``, ``max``, ``mean``, ``std``, ``count`` and LeRobot 0.4's quantiles ``q01`` ...
``q99``. Vectors are reduced over frames (one value per dimension), videos per colour channel on
[0, 1] (shape ``[3, 1, 1]``), depth maps and calibration matrices to one value.
"""

from __future__ import annotations

import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
_SAMPLE_PER_BATCH = 4096  # values kept per batch of a reduced-to-one feature, for its quantiles


class FeatureStats:
    """Running statistics of one feature; :meth:`add` takes a batch of frames ``[N, *shape]``."""

    def __init__(self, kind: str, seed: int = 0):
        self.kind = kind  # "vector", "video" or "scalar" (reduced to one value)
        self.count = 0  # frames
        self._n = 0  # rows the moments are over (pixels for a video)
        self._min = self._max = self._sum = self._sumsq = None
        self._sample: list[np.ndarray] = []
        self._rng = np.random.default_rng(seed)

    def _rows(self, values: np.ndarray) -> np.ndarray:
        v = np.asarray(values)
        if self.kind == "video":
            return v.reshape(-1, v.shape[-1]).astype(np.float64) / 255.0
        if self.kind == "scalar":
            return v.reshape(-1, 1).astype(np.float64)
        return v.reshape(len(v), -1).astype(np.float64)

    def add(self, values: np.ndarray) -> None:
        rows = self._rows(values)
        if not len(rows):
            return
        lo, hi = rows.min(axis=0), rows.max(axis=0)
        s, sq = rows.sum(axis=0), (rows**2).sum(axis=0)
        if self._min is None:
            self._min, self._max, self._sum, self._sumsq = lo, hi, s, sq
        else:
            self._min, self._max = np.minimum(self._min, lo), np.maximum(self._max, hi)
            self._sum, self._sumsq = self._sum + s, self._sumsq + sq
        self.count += len(values)
        self._n += len(rows)
        keep = (
            rows if self.kind == "vector" else rows[self._rng.integers(0, len(rows), min(len(rows), _SAMPLE_PER_BATCH))]
        )
        self._sample.append(keep)

    def to_dict(self, quantiles: bool = True) -> dict[str, list]:
        mean = self._sum / self._n
        std = np.sqrt(np.maximum(self._sumsq / self._n - mean**2, 0.0))
        shape = (-1, 1, 1) if self.kind == "video" else (-1,)
        out = {
            "min": self._min,
            "max": self._max,
            "mean": mean,
            "std": std,
        }
        if quantiles:
            sample = np.concatenate(self._sample)
            for q in QUANTILES:
                out[f"q{round(q * 100):02d}"] = np.quantile(sample, q, axis=0)
        result = {k: np.asarray(v).reshape(shape).tolist() for k, v in out.items()}
        result["count"] = [int(self.count)]
        return result


def feature_kind(feature: dict) -> str:
    """How a LeRobot feature's statistics are reduced (see the module docstring)."""
    if feature["dtype"] in ("video", "image"):
        return "video"
    return "vector" if len(feature["shape"]) == 1 else "scalar"
