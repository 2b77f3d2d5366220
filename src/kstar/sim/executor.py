"""The pose executor: the one way experts and policies move the robots (RLBench2 semantics).

A decision is, per arm, a target tool-tip pose (position + ``wxyz`` quaternion) and a gripper
command (open or closed). :meth:`PoseExecutor.execute` validates both targets and plans each arm's
joint-space path from the commanded joints: along the straight tool path (IK of poses every 2 cm,
each warm-started from the last, like RLBench's linear paths) when that works; otherwise, or when a
joint seed is given (a policy's predicted joints) and the straight path ends elsewhere, one IK solve
within joint limits seeded by the joint guess, then the current joints, then the start pose, then
four random restarts fixed per arm (the same for every target), and a straight joint-space move.
Both arms then move together with the simulator's joint controller (trapezoidal timing, on average
at most ``max_joint_speed`` rad/s per joint and ``max_tool_speed`` m/s and at most
``max_tool_acceleration`` m/s^2 per tool tip), settle, and the grippers whose command changed are
actuated until a closing one's fingers stop (on an object or shut) and an opening one reads open, at
most ``gripper_steps``; a decision that only changes a gripper skips the motion and settling phases
(fewer still frames, so fewer spurious "stopped" keyframes). An arm whose target the IK cannot reach
stays where it is and is reported as an IK failure. The report also counts arm-arm contacts and the
smallest joint-limit margin along the path. Execution stops as soon as the task succeeds.

That is the default IK (``ik="dls"``). ``ik="mink"`` plans both arms in one QP with a collision-avoidance limit
between them instead (:mod:`kstar.sim.mink_ik`), falling back to the plan above per arm only where the arms stay
apart along it; a target reachable only through the other arm is refused and reported as ``blocked``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cache

import mujoco
import numpy as np
from threadpoolctl import threadpool_limits

from kstar.exceptions import InvalidTarget
from kstar.robots.limits import min_joint_limit_margin
from kstar.robots.transforms import quat_to_matrix
from kstar.sim.ik import ArmIK, rotation_error
from kstar.sim.mujoco_task import MujocoTask, StepInfo


@dataclass(frozen=True)
class ArmCommand:
    """Target of one arm: tool-tip position ``[3]`` (m, world), orientation ``[4]`` (wxyz), gripper."""

    pos: np.ndarray
    quat: np.ndarray
    gripper_open: bool

    @staticmethod
    def from_vector(v: np.ndarray) -> ArmCommand:
        """From ``[x, y, z, qw, qx, qy, qz, open]``."""
        v = np.asarray(v, dtype=float)
        return ArmCommand(pos=v[:3], quat=v[3:7], gripper_open=bool(v[7] > 0.5))


@dataclass
class ArmReport:
    ik_failed: bool
    ik_pos_error: float
    ik_rot_error: float
    blocked: bool = False  # infeasible because the collision limit held it back (the mink IK only)
    pos_error: float = float("nan")  # after the motion
    rot_error: float = float("nan")

    @property
    def reached(self) -> bool:
        return self.pos_error <= 0.01 and self.rot_error <= 0.05


@dataclass
class ExecutionReport:
    arms: list[ArmReport]
    steps: int = 0
    contact_steps: int = 0
    min_joint_margin: float = float("inf")
    success: bool = False
    contacts: list[tuple[str, str]] = field(default_factory=list)
    #: the decision was not executed: its action had a NaN or an infinite value
    invalid: bool = False
    #: the robot's state (:meth:`MujocoTask.lowdim_state`) after the decision (:meth:`PoseExecutor.act`) or
    #: after each control step (:class:`~kstar.sim.joint_executor.JointChunkExecutor`)
    states: list[dict] = field(default_factory=list)

    @property
    def arm_contact(self) -> bool:
        return self.contact_steps > 0

    @property
    def ik_failures(self) -> int:
        return sum(a.ik_failed for a in self.arms)

    @property
    def blocked(self) -> bool:
        """An arm's target was only reachable through the other arm (counted as an IK failure too)."""
        return any(a.blocked for a in self.arms)


def validate_command(cmd: ArmCommand, arm: int) -> None:
    pos, quat = np.asarray(cmd.pos, float), np.asarray(cmd.quat, float)
    if pos.shape != (3,) or quat.shape != (4,):
        raise InvalidTarget(
            f"arm {arm}: target needs a position [3] and a quaternion [4], got {pos.shape}, {quat.shape}"
        )
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(quat))):
        raise InvalidTarget(f"arm {arm}: target pose has NaN or infinite values; refusing to send it to the simulator")
    if abs(np.linalg.norm(quat) - 1.0) > 1e-3:
        raise InvalidTarget(
            f"arm {arm}: target quaternion has norm {np.linalg.norm(quat):.4f}, not 1; normalise it (wxyz) first"
        )


def slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    """Spherical interpolation of ``wxyz`` quaternions (shortest way)."""
    q0, q1 = q0 / np.linalg.norm(q0), q1 / np.linalg.norm(q1)
    dot = float(q0 @ q1)
    if dot < 0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        out = q0 + s * (q1 - q0)
        return out / np.linalg.norm(out)
    theta = np.arccos(dot)
    return (np.sin((1 - s) * theta) * q0 + np.sin(s * theta) * q1) / np.sin(theta)


def _along(path: np.ndarray, s: float) -> np.ndarray:
    """Point at fraction ``s`` of a piecewise-linear joint path ``[K+1, 7]`` (equal segments)."""
    x = s * (len(path) - 1)
    i = min(int(x), len(path) - 2)
    return path[i] + (x - i) * (path[i + 1] - path[i])


#: the executor's IK: "dls" (damped least squares per arm, :mod:`kstar.sim.ik`) or "mink" (both arms in one
#: QP with a collision-avoidance limit between them, :mod:`kstar.sim.mink_ik`)
IK_SOLVERS = ("dls", "mink")
RESTARTS, RESTART_SEED = 4, 0  # the IK's last-resort seeds per arm, uniform within the joint limits
RAMP = 0.1  # fraction of a motion spent accelerating (and decelerating)
GRIPPER_MIN_STEPS = 4  # a gripper phase lasts at least this many control steps ...
GRIPPER_QUIET = 2e-4  # ... and a closing one ends when its fingers moved less than this (m) for two steps


def trapezoid(u: np.ndarray, ramp: float = RAMP) -> np.ndarray:
    """Trapezoidal time scaling on [0, 1]: constant acceleration for the first and last ``ramp``.

    Unlike a minimum-jerk profile it leaves rest within a control step or two, so PerAct2's keyframe
    heuristic (which calls an arm stopped below 0.1 rad/s) sees a motion only where it ends.
    """
    u = np.asarray(u, dtype=float)
    v = 1.0 / (1.0 - ramp)
    return np.where(
        u < ramp,
        v * u**2 / (2 * ramp),
        np.where(u <= 1 - ramp, v * ramp / 2 + v * (u - ramp), 1 - v * (1 - u) ** 2 / (2 * ramp)),
    )


@cache
def single_thread_blas() -> None:
    """Limit numpy's BLAS to one thread in this process (once per process).

    The IK solves 6x6 systems thousands of times per episode; with OpenBLAS's default threads each
    solve took 3 ms instead of 10 us when other processes shared the cores (a failed-IK decision: 7.1 s
    instead of 0.3 s), so every simulating process (collection, evaluation workers) runs BLAS single-threaded.
    """

    threadpool_limits(limits=1, user_api="blas")


class PoseExecutor:
    """Executes bimanual pose decisions on a :class:`MujocoTask`."""

    def __init__(
        self,
        env: MujocoTask,
        max_joint_speed: float = 1.0,
        min_steps: int = 5,
        settle_steps: int = 2,
        max_settle_steps: int = 30,
        gripper_steps: int = 12,
        cartesian_step: float = 0.02,
        max_tool_speed: float = 0.25,
        max_tool_acceleration: float = 0.75,
        stop_on_success: bool = True,
        ik: str = "dls",
    ):
        if ik not in IK_SOLVERS:
            raise InvalidTarget(f"unknown IK {ik!r}; choose one of {', '.join(IK_SOLVERS)}")
        self.env = env
        self.ik = ik
        self.max_joint_speed = max_joint_speed
        self.min_steps = min_steps
        self.settle_steps = settle_steps
        self.max_settle_steps = max_settle_steps
        self.gripper_steps = gripper_steps
        self.cartesian_step = cartesian_step
        self.max_tool_speed = max_tool_speed
        self.max_tool_acceleration = max_tool_acceleration
        self.stop_on_success = stop_on_success
        m = env.mj_model
        self.lower, self.upper = env.joint_lower, env.joint_upper
        self.iks = [
            ArmIK(
                m,
                env.arm_qpos[a],
                env.arm_qvel[a],
                env.grip_sites[a],
                self.lower[env.arm_slice(a)],
                self.upper[env.arm_slice(a)],
            )
            for a in range(2)
        ]
        # Fixed random restarts per arm. (They were once drawn from a hash of the target: an expert's
        # fixed target then always met the same branch, and a policy's target 1 mm away another one.)
        limits = [(self.lower[env.arm_slice(a)], self.upper[env.arm_slice(a)]) for a in range(2)]
        self.restarts = [
            np.random.default_rng(RESTART_SEED + a).uniform(lo, hi, (RESTARTS, lo.size))
            for a, (lo, hi) in enumerate(limits)
        ]
        self.on_step: Callable[[StepInfo], None] | None = None  # e.g. a demonstration recorder
        self.mink = None
        if ik == "mink":
            from kstar.sim.mink_ik import BimanualMinkIK

            self.mink = BimanualMinkIK(env)
        single_thread_blas()

    def _seeds(self, arm: int, current: np.ndarray, joint_seed: np.ndarray | None) -> list[np.ndarray]:
        """IK seeds in the order tried: the joint guess, the current joints, the start pose, then the
        arm's fixed restarts (the same for every target, so that nearby targets reach the same branch)."""
        sl = self.env.arm_slice(arm)
        seeds = [] if joint_seed is None else [np.asarray(joint_seed, float)[sl]]
        return [*seeds, current, self.env.start_joints[sl], *self.restarts[arm]]

    def _settled(self, q1: np.ndarray) -> bool:
        """The arms are nearly at rest (at the target, or held against a contact)."""
        return bool(np.max(np.abs(self.env.joint_velocities())) < 0.1)

    def _step(self, q: np.ndarray, grip: np.ndarray, report: ExecutionReport) -> bool:
        info = self.env.step_joints(q, grip)
        report.steps += 1
        actual = self.env.joint_positions()
        report.min_joint_margin = min(report.min_joint_margin, min_joint_limit_margin(actual, self.lower, self.upper))
        if info.arm_contact:
            report.contact_steps += 1
            report.contacts.extend(c for c in info.contacts if c not in report.contacts)
        if self.on_step is not None:
            self.on_step(info)
        report.success = info.success
        return info.success

    def _cartesian_path(self, arm: int, qpos: np.ndarray, q0: np.ndarray, cmd: ArmCommand) -> list[np.ndarray] | None:
        """Joint waypoints along the straight tool path (position lerp, rotation slerp), or None."""
        p0, r0 = self.iks[arm].site_pose(qpos, q0)  # from the commanded joints (keeps a squeeze)
        p1, r1 = np.asarray(cmd.pos, float), quat_to_matrix(cmd.quat)
        q_start = np.zeros(4)
        mujoco.mju_mat2Quat(q_start, r0.reshape(9))
        angle = float(np.linalg.norm(rotation_error(r1, r0)))
        k = int(max(1, np.ceil(np.linalg.norm(p1 - p0) / self.cartesian_step), np.ceil(angle / 0.1)))
        path, q = [q0], q0
        for i in range(1, k + 1):
            s = i / k
            quat = slerp(q_start, np.asarray(cmd.quat, float), s)
            res = self.iks[arm].solve(qpos, p0 + s * (p1 - p0), quat_to_matrix(quat), [q], iterations=60)
            if not res.success or np.max(np.abs(res.q - q)) > 0.5:  # unreachable or a flip: give up
                return None
            path.append(res.q)
            q = res.q
        return path

    def plan(
        self, arm: int, qpos: np.ndarray, cur: np.ndarray, cmd: ArmCommand, joint_seed: np.ndarray | None = None
    ) -> tuple[np.ndarray, bool]:
        """One arm's joint path ``[K+1, J]`` from its commanded joints ``cur`` to ``cmd``, and whether
        the IK failed (then the path stays at ``cur``); see the module docstring for the order tried."""
        pos, mat = np.asarray(cmd.pos, float), quat_to_matrix(cmd.quat)
        cart = self._cartesian_path(arm, qpos, cur, cmd)
        res = None
        if joint_seed is not None or cart is None:
            res = self.iks[arm].solve(qpos, pos, mat, self._seeds(arm, cur, joint_seed))
        if cart is not None and (res is None or not res.success or np.max(np.abs(cart[-1] - res.q)) < 0.3):
            path = cart  # the straight tool path ends where the (seeded) IK does, or IK failed
        elif res is not None and res.success:
            path = [cur, res.q]
        else:
            path = [cur, cur]  # unreachable: this arm stays where it is (RLBench2)
        return np.asarray(path), cart is None and not (res is not None and res.success)

    def _plan_mink(self, qpos: np.ndarray, q0: np.ndarray, commands: Sequence[ArmCommand], joint_seed=None):
        """Both arms' paths by the mink QP (:mod:`kstar.sim.mink_ik`). An arm it cannot bring to its target
        falls back to the damped-least-squares plan, kept only when the arms stay apart along it; an arm
        that neither reaches, or only through the other arm, stays where it is (RLBench2)."""
        env = self.env
        targets = [(c.pos, c.quat) for c in commands]
        plan = self.mink.plan(qpos, q0, targets)
        paths = [np.asarray(p) for p in plan.paths]
        failed, blocked = [not r for r in plan.reached], list(plan.blocked)
        apart = self.mink.min_distance
        for arm in (a for a in range(2) if failed[a]):
            start = q0[env.arm_slice(arm)]
            paths[arm] = np.stack([start, start])
            path, ik_failed = self.plan(arm, qpos, start, commands[arm], joint_seed)
            if ik_failed:
                continue
            trial = [paths[0], paths[1]]
            trial[arm] = path
            if self.mink.clearance(qpos, trial) >= apart:
                paths[arm], failed[arm], blocked[arm] = path, False, False
            else:
                blocked[arm] = True  # reachable, but only through the other arm
        if any(failed) and not all(failed):  # the other arm was planned beside a moving one: plan it again alone
            keep = tuple(failed)
            again = self.mink.plan(qpos, q0, targets, fixed=keep)
            for arm in (a for a in range(2) if not failed[a]):
                if again.reached[arm]:
                    paths[arm] = np.asarray(again.paths[arm])
        paths = self._polish(qpos, paths, commands, failed)
        return paths, failed, [f and b for f, b in zip(failed, blocked, strict=True)]

    def _polish(self, qpos: np.ndarray, paths: list[np.ndarray], commands: Sequence[ArmCommand], failed) -> list:
        """The QP's end points refined by damped least squares to the IK's 0.1 mm / 1 mrad, arm by arm,
        each kept only when it stays within 0.1 rad of the QP's and the arms stay as far apart as the
        collision limit keeps them (or as they already were, when the QP ended closer)."""
        paths = [np.array(p, float) for p in paths]
        state = np.asarray(qpos, float).copy()
        for a, idx in enumerate(self.env.arm_qpos):
            state[idx] = paths[a][-1]
        for arm, cmd in enumerate(commands):
            if failed[arm]:
                continue
            end = paths[arm][-1]
            res = self.iks[arm].solve(state, np.asarray(cmd.pos, float), quat_to_matrix(cmd.quat), [end], iterations=60)
            if not res.success or np.max(np.abs(res.q - end)) > 0.1:
                continue
            before = self.mink.distance_at(state)
            trial = state.copy()
            trial[self.env.arm_qpos[arm]] = res.q
            if self.mink.distance_at(trial) >= min(self.mink.min_distance, before):
                paths[arm][-1] = res.q
                state = trial
        return paths

    action_space = "keyframe_pose"

    def act(self, action: dict, ik_seed: str = "predicted") -> ExecutionReport:
        """One decision of a keyframe-pose policy: ``{"pos" [2, 3], "quat" [2, 4] wxyz, "gripper_open" [2],
        "joints" [J] or None}`` (the predicted joints seed the IK first when ``ik_seed="predicted"``). An
        action with a NaN or an infinite value is not executed (``report.invalid``)."""
        pos, quat = np.asarray(action["pos"], float), np.asarray(action["quat"], float)
        joints = action.get("joints")
        joints = None if joints is None else np.asarray(joints, float)
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(quat))) or (
            joints is not None and not np.all(np.isfinite(joints))
        ):
            return ExecutionReport(arms=[], invalid=True, states=[self.env.lowdim_state()])
        grip = np.asarray(action["gripper_open"], bool)
        commands = [ArmCommand(pos[a], quat[a] / np.linalg.norm(quat[a]), bool(grip[a])) for a in range(2)]
        report = self.execute(commands, joint_seed=joints if ik_seed == "predicted" else None)
        report.states = [self.env.lowdim_state()]
        return report

    def execute(self, commands: Sequence[ArmCommand], joint_seed: np.ndarray | None = None) -> ExecutionReport:
        """Move both arms to their targets, then actuate changed grippers (see the module docstring)."""
        if len(commands) != 2:
            raise InvalidTarget(f"a bimanual decision has 2 arm commands, got {len(commands)}")
        for arm, cmd in enumerate(commands):
            validate_command(cmd, arm)
        env = self.env
        q0 = env.q_target.copy()  # plan from the commanded joints: an arm held against a contact stays so
        qpos = env.mj_data.qpos.copy()
        report = ExecutionReport(arms=[])
        if self.mink is not None:
            paths, failed, blocked = self._plan_mink(qpos, q0, commands, joint_seed)
        else:
            planned = [
                self.plan(arm, qpos, q0[env.arm_slice(arm)], cmd, joint_seed) for arm, cmd in enumerate(commands)
            ]
            paths, failed, blocked = [p for p, _ in planned], [f for _, f in planned], [False, False]
        for arm, cmd in enumerate(commands):
            e_pos, e_rot = self.iks[arm]._pose_error(
                paths[arm][-1], np.asarray(cmd.pos, float), quat_to_matrix(cmd.quat)
            )
            report.arms.append(
                ArmReport(failed[arm], float(np.linalg.norm(e_pos)), float(np.linalg.norm(e_rot)), blocked[arm])
            )
        q1 = np.concatenate([p[-1] for p in paths])
        grip_now = env.gripper_cmd_open.copy()
        travel = max(float(np.abs(np.diff(p, axis=0)).sum(axis=0).max()) for p in paths)
        reach = max(
            float(np.linalg.norm(np.asarray(c.pos) - self.iks[a].site_pose(qpos, q0[env.arm_slice(a)])[0]))
            for a, c in enumerate(commands)
        )
        ramp = RAMP
        seconds = max(
            travel / self.max_joint_speed,
            reach / self.max_tool_speed,
            np.sqrt(reach / (ramp * (1 - ramp) * self.max_tool_acceleration)),  # peak tool acceleration
        )
        n = max(self.min_steps, int(np.ceil(seconds * env.control_freq)))
        still = travel < 1e-6 and self._settled(q1)  # a gripper-only decision: no motion phase
        for s in trapezoid(np.arange(1, n + 1) / n) if not still else ():
            q = np.concatenate([_along(p, s) for p in paths])
            if self._step(q, grip_now, report) and self.stop_on_success:
                return self._finish(report, commands)
        for i in range(self.max_settle_steps if not still else 0):
            if self._step(q1, grip_now, report) and self.stop_on_success:
                return self._finish(report, commands)
            if i + 1 >= self.settle_steps and self._settled(q1):
                break
        grip_new = np.array([c.gripper_open for c in commands])
        if np.any(grip_new != grip_now):
            changed = grip_new != grip_now
            last, quiet = env.gripper_opening(), np.zeros(2, dtype=int)
            for k in range(self.gripper_steps):
                if self._step(q1, grip_new, report) and self.stop_on_success:
                    break
                opening = env.gripper_opening()
                quiet = np.where(np.abs(opening - last) < GRIPPER_QUIET, quiet + 1, 0)
                last = opening
                # an opening gripper is done when it reads open; a closing one when its fingers stopped
                done = np.where(grip_new, env.gripper_open(), quiet >= 2)
                if k + 1 >= GRIPPER_MIN_STEPS and np.all(done[changed]):
                    break
        return self._finish(report, commands)

    def _finish(self, report: ExecutionReport, commands: Sequence[ArmCommand]) -> ExecutionReport:
        poses = self.env.tool_poses()
        for arm, cmd in enumerate(commands):
            report.arms[arm].pos_error = float(np.linalg.norm(poses[arm, :3] - cmd.pos))
            report.arms[arm].rot_error = float(
                np.linalg.norm(rotation_error(quat_to_matrix(cmd.quat), quat_to_matrix(poses[arm, 3:])))
            )
        return report

    def hold(self, steps: int) -> ExecutionReport:
        """Keep the current joint targets for ``steps`` control steps (e.g. to let a task settle)."""
        report = ExecutionReport(arms=[])
        q, grip = self.env.q_target.copy(), self.env.gripper_cmd_open.copy()
        for _ in range(steps):
            if self._step(q, grip, report):
                break
        return report
