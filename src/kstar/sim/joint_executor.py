"""The executor of the joint-trajectory action space: a chunk of joint targets, one per control step.

A policy in this action space (DP-J, :mod:`kstar.policy.dp_joint`) answers each decision with
``{"joints" [H, J] rad, "gripper_open" [H, 2] bool}``; :meth:`JointChunkExecutor.act` sends row ``k`` to
the joint-position controller at control step ``k`` (no IK: the targets are joints already), stops early
on success, and reports the decision's feasibility figures as the pose executor does (arm-arm contact
steps, the smallest joint-limit margin) plus the robot's state after every step it executed, the
control-rate history a receding-horizon policy reads at its next decision. A chunk with a NaN or an
infinite target is not sent: the arms hold their commanded joints for one step and the decision counts
as invalid (``docs/interfaces.md``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from kstar.robots.limits import min_joint_limit_margin
from kstar.sim.executor import ExecutionReport
from kstar.sim.mujoco_task import MujocoTask, StepInfo


class JointChunkExecutor:
    """Executes joint-target chunks on a :class:`MujocoTask`."""

    action_space = "joint_trajectory"

    def __init__(self, env: MujocoTask, stop_on_success: bool = True):
        self.env = env
        self.stop_on_success = stop_on_success
        self.on_step: Callable[[StepInfo], None] | None = None  # e.g. a video recorder

    def act(self, action: dict, ik_seed: str = "current") -> ExecutionReport:
        """Execute one decision's chunk (``ik_seed`` is the pose executor's and means nothing here)."""
        joints = np.asarray(action["joints"], float)
        grip = np.asarray(action["gripper_open"], bool)
        env = self.env
        report = ExecutionReport(arms=[])
        if not np.all(np.isfinite(joints)):
            report.invalid = True
            env.step_joints(env.q_target, env.gripper_cmd_open)
            report.states.append(env.lowdim_state())
            return report
        for k in range(len(joints)):
            info = env.step_joints(joints[k], grip[k])
            report.steps += 1
            if self.on_step is not None:
                self.on_step(info)
            report.contact_steps += int(info.arm_contact)
            margin = min_joint_limit_margin(env.joint_positions(), env.joint_lower, env.joint_upper)
            report.min_joint_margin = min(report.min_joint_margin, margin)
            report.states.append(env.lowdim_state())
            report.success = info.success
            if info.success and self.stop_on_success:
                break
        return report


__all__ = ["JointChunkExecutor"]
