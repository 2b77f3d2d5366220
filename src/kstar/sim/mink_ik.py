"""Both arms' joint paths by mink's QP inverse kinematics, kept apart by a collision-avoidance limit.

:class:`BimanualMinkIK` plans one decision for the two arms together. From the commanded joints it
integrates mink's differential IK (one quadratic programme per step, solved by quadprog) toward the
two tool targets:

- a :class:`mink.FrameTask` per tool tip (position and orientation);
- a :class:`mink.PostureTask` toward the joints of the last waypoint, which holds the redundant joint
  (and everything that is not an arm: the fingers, the objects) where it is, so the path does not wander
  in the arm's null space;
- :class:`mink.ConfigurationLimit` (the joint limits) and a :class:`mink.VelocityLimit` (at most
  ``max_step`` rad per joint per step, so the path is traced finely enough for the next limit);
- :class:`mink.CollisionAvoidanceLimit` between every collision geom of one arm (links, hand, fingers)
  and every one of the other: no step brings two of them closer than ``min_distance``.

The distances come from a private copy of the model with MuJoCo's legacy convex collision (libccd):
MuJoCo 3's native convex distance returns a spurious 0 for some mesh pairs well apart (the ALOHA
fingers), which would hold the QP back from targets 6 cm clear. The QP can stop short of a target
(inside the IK's 1 cm feasibility bar, not at its 0.1 mm convergence); the executor then polishes each
end point by damped least squares (:meth:`~kstar.sim.executor.PoseExecutor._polish`: the millimetres an
insertion's peg needs), kept only where the arms stay apart.

The result is a joint path per arm whose every point keeps the arms apart, not only its end. A
differential IK can run into a joint limit where another branch of the arm reaches the target (a
pointing-down tool turned to point sideways); the executor then falls back to the damped-least-squares
plan of that arm (:mod:`kstar.sim.ik`, global seeds and a joint-space move) and keeps it only if
:meth:`BimanualMinkIK.clearance` finds the two arms apart along it. An arm whose target neither
reaches within the tolerances of :mod:`kstar.sim.ik` is infeasible and stays where it is (RLBench2's
planner refuses a path it cannot find); when only the other arm stood in the way the report says so
(``blocked``), so that the feasibility figures keep measuring the policy: a target reachable only
through the other arm counts against the decision, not as a contact.
"""

from __future__ import annotations

import copy
import logging
from dataclasses import dataclass

import mujoco
import numpy as np

from kstar.sim.ik import IK_POS_TOL, IK_ROT_TOL
from kstar.sim.mujoco_task import MujocoTask


@dataclass
class MinkPlan:
    """Joint paths ``[K+1, J_arm]`` per arm and what became of each target."""

    paths: list[np.ndarray]
    reached: list[bool]
    blocked: list[bool]  # not reached, and the collision limit was active at the end


#: where the integration stops: the damped-least-squares IK's own convergence (m, rad)
CONVERGED = (1e-4, 1e-3)
#: how close an intermediate waypoint of the straight tool path is followed (m, rad)
WAYPOINT_TOL = (2e-3, 2e-2)


class _OwnLimitsFilter(logging.Filter):
    """mink logs a warning for every joint sitting on its limit (a closed finger does); the executor's
    own joint-margin figure already reports limits, so these lines are dropped."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "is outside of its limits" not in record.getMessage()


class BimanualMinkIK:
    """mink IK of both tool tips of a :class:`MujocoTask`, with the two arms kept ``min_distance`` apart."""

    def __init__(
        self,
        env: MujocoTask,
        min_distance: float = 0.01,
        detection_distance: float = 0.10,
        max_step: float = 0.02,
        posture_cost: float = 1e-3,
        iterations: int = 300,
        dt: float = 0.05,
        cartesian_step: float = 0.02,
    ):
        import mink  # only where the mink executor is asked for

        self.mink = mink
        if not any(isinstance(f, _OwnLimitsFilter) for f in logging.getLogger().filters):
            logging.getLogger().addFilter(_OwnLimitsFilter())
        self.env = env
        m = copy.deepcopy(env.mj_model)  # distances only: the simulation keeps its own collision settings
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_NATIVECCD)  # see the module docstring
        self.model = m
        self.dt = dt
        self.iterations = iterations
        self.cartesian_step = cartesian_step
        self.config = mink.Configuration(m)
        names = [m.site(s).name for s in env.grip_sites]
        self.tools = [
            mink.FrameTask(n, "site", position_cost=1.0, orientation_cost=0.3, lm_damping=1e-3) for n in names
        ]
        self.arm_dofs = [np.asarray(i) for i in env.arm_qvel]
        arm = np.concatenate(self.arm_dofs)
        cost = np.full(m.nv, 1e3)  # everything but the arms stays put ...
        cost[arm] = posture_cost  # ... and the arms prefer where they are
        self.posture = mink.PostureTask(m, cost=cost)
        geoms = [
            [g for g in range(m.ngeom) if env.geom_owner[g] == a and (m.geom_contype[g] or m.geom_conaffinity[g])]
            for a in range(2)
        ]
        self.collision = mink.CollisionAvoidanceLimit(
            m,
            [(geoms[0], geoms[1])],
            minimum_distance_from_collisions=min_distance,
            collision_detection_distance=detection_distance,
        )
        self.min_distance = min_distance
        joint_names = [m.joint(j).name for j in range(m.njnt) if m.jnt_dofadr[j] in set(arm.tolist())]
        self.limits = [
            mink.ConfigurationLimit(m),
            mink.VelocityLimit(m, {n: max_step / dt for n in joint_names}),
            self.collision,
        ]
        self._frozen = np.setdiff1d(np.arange(m.nv), arm)
        limited = [j for j in range(m.njnt) if m.jnt_limited[j] and m.jnt_type[j] in (2, 3)]  # slide, hinge
        self._limited_qpos = np.array([m.jnt_qposadr[j] for j in limited], dtype=int)
        self._limited_range = m.jnt_range[limited].copy()

    def closest_distance(self) -> float:
        """The smallest distance between the two arms' collision geoms now (inf beyond the detection distance)."""
        c = self.collision
        d = [c._compute_contact_with_minimum_distance(self.config.data, a, b).dist for a, b in c.geom_id_pairs]
        return float(min(d, default=np.inf))

    def distance_at(self, qpos: np.ndarray) -> float:
        """:meth:`closest_distance` with the whole state ``qpos``."""
        self.config.update(np.asarray(qpos, float))
        return self.closest_distance()

    def clearance(self, qpos: np.ndarray, paths, samples: int = 24) -> float:
        """The closest the two arms come when both follow ``paths`` (``[K+1, J_arm]`` each) in step, as the
        executor moves them (the same fraction of each path at a time), sampled ``samples`` times."""
        from kstar.sim.executor import _along

        q = np.asarray(qpos, float).copy()
        closest = np.inf
        for u in np.linspace(0.0, 1.0, samples + 1):
            for a, idx in enumerate(self.env.arm_qpos):
                q[idx] = _along(np.asarray(paths[a]), u)
            self.config.update(q)
            closest = min(closest, self.closest_distance())
        return closest

    def _errors(self) -> list[tuple[float, float]]:
        out = []
        for task in self.tools:
            e = task.compute_error(self.config)
            out.append((float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))))
        return out

    def _set_targets(self, targets) -> None:
        for task, (pos, quat) in zip(self.tools, targets, strict=True):
            rot = self.mink.SO3(np.asarray(quat, float) / np.linalg.norm(quat))
            task.set_target(self.mink.SE3.from_rotation_and_translation(rot, np.asarray(pos, float)))

    def _converge(self, tasks, frozen: np.ndarray, fixed, tol: tuple[float, float], iterations: int) -> None:
        """Integrate the QP until every moving tool is within ``tol`` of its target (or it stalls)."""
        for _ in range(iterations):
            if all(f or (p <= tol[0] and r <= tol[1]) for f, (p, r) in zip(fixed, self._errors(), strict=True)):
                break
            try:
                v = self.mink.solve_ik(self.config, tasks, self.dt, "quadprog", damping=1e-3, limits=self.limits)
            except AssertionError:  # mink 0.0.5 asserts when quadprog finds no solution: stop here
                break
            v[frozen] = 0.0
            if np.max(np.abs(v)) * self.dt < 1e-5:  # held by a limit or at a local minimum
                break
            self.config.integrate_inplace(v, self.dt)

    def plan(
        self, qpos: np.ndarray, q_start: np.ndarray, targets, fixed: tuple[bool, bool] = (False, False)
    ) -> MinkPlan:
        """Paths from arm joints ``q_start`` ``[J]`` (the rest of the state from ``qpos``) to ``targets``
        (two ``(pos [3], quat wxyz [4])``); an arm in ``fixed`` stays where it is.

        Like the damped-least-squares executor (and RLBench's linear paths) each tool follows the straight
        line (position lerp, rotation slerp) to its target, one waypoint per ``cartesian_step``; the QP
        solves each waypoint from the last, so every point of the path keeps the arms apart."""
        from kstar.sim.executor import slerp  # the executor imports this module

        env = self.env
        q = np.asarray(qpos, float).copy()
        for a, idx in enumerate(env.arm_qpos):
            q[idx] = q_start[env.arm_slice(a)]
        # a finger pressed a hair past its limit makes the QP's limit rows infeasible: plan from inside
        lo, hi = self._limited_range.T
        q[self._limited_qpos] = np.clip(q[self._limited_qpos], lo + 1e-6, hi - 1e-6)
        self.config.update(q)
        self.posture.set_target(q)
        d = self.config.data
        start = []
        for s in env.grip_sites:
            quat = np.zeros(4)
            mujoco.mju_mat2Quat(quat, d.site_xmat[s])
            start.append((d.site_xpos[s].copy(), quat))
        moving = [np.linalg.norm(np.asarray(t[0]) - p0) for t, (p0, _), f in zip(targets, start, fixed, strict=True)
                  if not f]  # fmt: skip
        dist = max(moving, default=0.0)
        k = max(1, int(np.ceil(dist / self.cartesian_step)))
        tasks = [self.posture] + [t for t, f in zip(self.tools, fixed, strict=True) if not f]
        frozen = np.concatenate([self._frozen, *[self.arm_dofs[a] for a in range(2) if fixed[a]]]).astype(int)
        paths = [[q[idx].copy()] for idx in env.arm_qpos]
        for i in range(1, k + 1):
            u = i / k
            self._set_targets(
                [
                    (p0 + u * (np.asarray(t[0], float) - p0), slerp(q0, np.asarray(t[1], float), u))
                    for t, (p0, q0) in zip(targets, start, strict=True)
                ]
            )
            self.posture.set_target(self.config.data.qpos.copy())  # the least joint motion from here
            tol = CONVERGED if i == k else WAYPOINT_TOL
            self._converge(tasks, frozen, fixed, tol, self.iterations if i == k else 40)
            for a, idx in enumerate(env.arm_qpos):
                paths[a].append(self.config.data.qpos[idx].copy())
        errors = self._errors()
        reached = [f or (p <= IK_POS_TOL and r <= IK_ROT_TOL) for f, (p, r) in zip(fixed, errors, strict=True)]
        near = self.closest_distance() <= self.min_distance + 0.005
        return MinkPlan(
            paths=[np.asarray(p) for p in paths],
            reached=reached,
            blocked=[not ok and near for ok in reached],
        )


def mink_available() -> bool:
    """Whether mink and its QP solver import (they come with the project's dependencies)."""
    try:
        import mink  # noqa: F401
        import qpsolvers

        return "quadprog" in qpsolvers.available_solvers
    except ImportError:
        return False


__all__ = ["BimanualMinkIK", "MinkPlan", "mink_available"]
