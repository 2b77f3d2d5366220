"""Damped-least-squares inverse kinematics of one arm's tool tip, within joint limits.

Runs on a private ``MjData`` of the simulator's own model, so the kinematics are exactly the
simulator's. Each iteration solves ``dq = J^T (J J^T + lambda^2 I)^-1 e`` for the 6-D pose error
``e`` (position; rotation as an axis-angle vector), steps, and clips ``q`` to the joint limits. Seeds
are tried in order (warm start first); the first that converges wins, else the best is returned.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

#: A solution is feasible when its residual is within these (the IK failure bar of docs/benchmark.md).
IK_POS_TOL = 0.01
IK_ROT_TOL = 0.05


@dataclass(frozen=True)
class IKResult:
    q: np.ndarray
    pos_error: float
    rot_error: float

    @property
    def success(self) -> bool:
        return self.pos_error <= IK_POS_TOL and self.rot_error <= IK_ROT_TOL


def rotation_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Axis-angle vector (world frame) rotating ``current`` onto ``target`` (3x3 matrices)."""
    qt, qc, dq = np.zeros(4), np.zeros(4), np.zeros(3)
    mujoco.mju_mat2Quat(qt, target.reshape(9))
    mujoco.mju_mat2Quat(qc, current.reshape(9))
    mujoco.mju_subQuat(dq, qt, qc)  # in current's frame
    return current.reshape(3, 3) @ dq


class ArmIK:
    """IK for one arm: ``qpos_idx``/``dof_idx`` address its joints, ``site`` is its tool tip."""

    def __init__(self, model: mujoco.MjModel, qpos_idx, dof_idx, site: int, lower, upper):
        self.model = model
        self.data = mujoco.MjData(model)
        self.qpos_idx = np.asarray(qpos_idx)
        self.dof_idx = np.asarray(dof_idx)
        self.site = site
        self.lower = np.asarray(lower, float)
        self.upper = np.asarray(upper, float)
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))

    def site_pose(self, qpos: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool-tip position and rotation matrix at arm joints ``q`` (the rest of the state from ``qpos``)."""
        self.data.qpos[:] = qpos
        self.data.qpos[self.qpos_idx] = q
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.site_xpos[self.site].copy(), self.data.site_xmat[self.site].reshape(3, 3).copy()

    def _pose_error(self, q, pos, mat):
        d = self.data
        d.qpos[self.qpos_idx] = q
        mujoco.mj_kinematics(self.model, d)
        e_pos = pos - d.site_xpos[self.site]
        e_rot = rotation_error(mat, d.site_xmat[self.site].reshape(3, 3))
        return e_pos, e_rot

    def solve(
        self,
        qpos: np.ndarray,
        pos: np.ndarray,
        mat: np.ndarray,
        seeds: Sequence[np.ndarray],
        iterations: int = 150,
        damping: float = 0.05,
    ) -> IKResult:
        """Joint angles putting the tool tip at ``pos`` with orientation ``mat``; ``qpos`` is the full state."""
        self.data.qpos[:] = qpos
        best: IKResult | None = None
        for seed in seeds:
            q = np.clip(np.asarray(seed, float), self.lower, self.upper)
            for _ in range(iterations):
                e_pos, e_rot = self._pose_error(q, pos, mat)
                if np.linalg.norm(e_pos) < 1e-4 and np.linalg.norm(e_rot) < 1e-3:
                    break
                mujoco.mj_comPos(self.model, self.data)
                mujoco.mj_jacSite(self.model, self.data, self._jacp, self._jacr, self.site)
                jac = np.vstack([self._jacp[:, self.dof_idx], self._jacr[:, self.dof_idx]])
                err = np.concatenate([e_pos, e_rot])
                dq = jac.T @ np.linalg.solve(jac @ jac.T + damping**2 * np.eye(6), err)
                step = np.max(np.abs(dq))
                if step > 0.3:  # trust region: at most 0.3 rad per joint per iteration
                    dq *= 0.3 / step
                q = np.clip(q + dq, self.lower, self.upper)
            e_pos, e_rot = self._pose_error(q, pos, mat)
            result = IKResult(
                q=q.copy(), pos_error=float(np.linalg.norm(e_pos)), rot_error=float(np.linalg.norm(e_rot))
            )
            if best is None or (result.pos_error + 0.2 * result.rot_error) < (best.pos_error + 0.2 * best.rot_error):
                best = result
            if result.success:
                return result
        assert best is not None
        return best
