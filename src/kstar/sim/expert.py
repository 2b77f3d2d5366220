"""Running scripted experts: one episode = reset to a seed, execute the task's expert decisions.

The expert of each task (its ``expert()`` generator) yields bimanual decisions computed from the
scene as it is when each decision is asked for; :func:`run_expert_episode` executes them through the
same :class:`~kstar.sim.executor.PoseExecutor` a policy uses and reports what happened. A simulator
instability ends the episode as a failure with its reason; the caller goes on.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from kstar.protocol import EpisodeEval
from kstar.sim.executor import ExecutionReport, PoseExecutor
from kstar.sim.mujoco_task import MujocoTask, SimulationUnstable, StepInfo


def run_expert_episode(
    env: MujocoTask,
    seed: int,
    stop_on_success: bool = True,
    on_step: Callable[[StepInfo], None] | None = None,
    on_decision: Callable[[list, ExecutionReport], None] | None = None,
    on_reset: Callable[[], None] | None = None,
    ik: str = "dls",
) -> EpisodeEval:
    """Reset ``env`` to ``seed`` and run the task's expert through the executor's ``ik``
    (:data:`kstar.sim.executor.IK_SOLVERS`); never raises on a physics blow-up."""
    start = time.perf_counter()
    env.reset(seed)
    if on_reset is not None:
        on_reset()
    executor = PoseExecutor(env, stop_on_success=stop_on_success, ik=ik)
    executor.on_step = on_step
    decisions = ik_failures = ik_decisions = contact_decisions = contact_steps = blocked = 0
    margin = float("inf")
    reason = ""
    try:
        for commands in env.expert():
            report = executor.execute(commands)
            decisions += 1
            ik_failures += report.ik_failures
            ik_decisions += int(report.ik_failures > 0)
            contact_decisions += int(report.arm_contact)
            contact_steps += report.contact_steps
            blocked += int(report.blocked)
            margin = min(margin, report.min_joint_margin)
            if on_decision is not None:
                on_decision(commands, report)
            if env.succeeded and stop_on_success:
                break
        if not env.succeeded:
            executor.hold(10)  # let the scene come to rest; success may still arrive
    except SimulationUnstable as exc:
        reason = str(exc)
    success = bool(env.succeeded) and not reason
    if not success and not reason:
        reason = "the success condition did not hold at the end of the expert"
    return EpisodeEval(
        seed=seed,
        success=success,
        decisions=decisions,
        invalid_decisions=0,
        ik_failure_decisions=ik_decisions,
        ik_failures=ik_failures,
        arm_contact_decisions=contact_decisions,
        arm_contact_steps=contact_steps,
        min_joint_margin=float(margin) if np.isfinite(margin) else float("nan"),
        policy_ms=0.0,
        wall_seconds=time.perf_counter() - start,
        reason=reason,
        furthest_phase=env.furthest_phase,
        phases_hit=sorted(env.phases_hit),
        sim_seconds=float(env.cur_time),
        blocked_decisions=blocked,
    )
