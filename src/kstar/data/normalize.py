"""Normalisation statistics and the processor that applies them (lerobot's "processor" role).

Positions are mapped from the workspace box to [-1, 1], joint angles from their limits to [-1, 1]
(both fixed by the robot and scene, not by the data); the low-dim observation vector is standardised
with the mean and standard deviation of the training demonstrations. :class:`Normalizer` is saved as
JSON beside every dataset and checkpoint.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from kstar.data.rotations import wrap_angle
from kstar.exceptions import DatasetError


@dataclass
class Normalizer:
    position_low: list[float]  # workspace box [3]
    position_high: list[float]
    joint_low: list[float]  # joint limits [n]
    joint_high: list[float]
    state_mean: list[float]  # low-dim observation vector [S]
    state_std: list[float]
    task: str = ""
    robot: str = ""
    episodes: int = 0
    joint_continuous: list[bool] = field(default_factory=list)  # joints without limits: wrapped into [-pi, pi)

    def _t(self, values, like: torch.Tensor) -> torch.Tensor:
        return torch.as_tensor(values, dtype=like.dtype, device=like.device)

    def _box(self, p: torch.Tensor, dim: int) -> tuple[torch.Tensor, torch.Tensor]:
        shape = [1] * p.ndim
        shape[dim] = 3
        return self._t(self.position_low, p).view(shape), self._t(self.position_high, p).view(shape)

    def positions(self, p: torch.Tensor, dim: int = -1) -> torch.Tensor:
        """Positions (xyz along ``dim``: last, or e.g. -3 for channel-first point maps) to [-1, 1]."""
        lo, hi = self._box(p, dim)
        return 2 * (p - lo) / (hi - lo) - 1

    def unpositions(self, p: torch.Tensor) -> torch.Tensor:
        lo, hi = self._t(self.position_low, p), self._t(self.position_high, p)
        return (p + 1) / 2 * (hi - lo) + lo

    def joints(self, q: torch.Tensor) -> torch.Tensor:
        """Joint angles from their limits to [-1, 1]; a continuous joint's angle is wrapped into [-pi, pi)
        first, so 3 pi / 2 and -pi / 2 (the same posture) normalise alike."""
        lo, hi = self._t(self.joint_low, q), self._t(self.joint_high, q)
        if any(self.joint_continuous):
            q = torch.where(torch.as_tensor(self.joint_continuous, device=q.device), wrap_angle(q), q)
        return 2 * (q - lo) / (hi - lo) - 1

    def unjoints(self, q: torch.Tensor) -> torch.Tensor:
        lo, hi = self._t(self.joint_low, q), self._t(self.joint_high, q)
        return (q + 1) / 2 * (hi - lo) + lo

    def state(self, s: torch.Tensor) -> torch.Tensor:
        return (s - self._t(self.state_mean, s)) / self._t(self.state_std, s)

    def to_dict(self) -> dict:
        return asdict(self)

    def save(self, path: str | Path) -> None:
        """Atomic write (temporary file + rename): a kill leaves the old file or the new one."""
        path = Path(path)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=1))
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str | Path) -> Normalizer:
        path = Path(path)
        if not path.is_file():
            raise DatasetError(f"normalisation statistics {path} are missing; recompute them or re-train")
        try:
            raw = json.loads(path.read_text())
            out = cls(**raw)
        except (json.JSONDecodeError, TypeError) as exc:
            raise DatasetError(f"normalisation statistics {path} are unreadable ({exc}); recompute them") from exc
        if not np.all(np.isfinite(out.state_std)) or np.min(out.state_std) <= 0:
            raise DatasetError(f"normalisation statistics {path} hold a non-positive or non-finite std")
        return out
