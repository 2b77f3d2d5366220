"""The one closed-loop episode loop: observation -> ``policy.select_action`` -> the action space's executor.

As lerobot's evaluation ``rollout()`` and diffusion_policy's env runners, the loop is the evaluator's and a
policy only answers for its next action. A policy (an *agent*: what a policy's registered ``agent``
factory, :mod:`kstar.policy.registry`, makes of a loaded checkpoint; :class:`kstar.serve.RemoteAgent` for a
policy server) has

- ``action_space``: ``"keyframe_pose"`` (KStar, ST-only, DP-EE: the next-best pose per arm, executed
  through IK by :class:`~kstar.sim.executor.PoseExecutor`) or ``"joint_trajectory"`` (DP-J: a chunk of
  joint targets at the control rate, :class:`~kstar.sim.joint_executor.JointChunkExecutor`);
- ``reset(instruction, seed)``: a new episode (its history cleared, its sampling generator seeded by the
  episode's seed, so an episode is repeatable);
- ``decision_budget(max_decisions) -> int``: how many decisions it may take (25 keyframes, RLBench2's
  budget; DP-J counts chunks of its own);
- ``select_action(observation: RobotObservation) -> dict``: the action, in its action space's keys.

Each decision adds its executor's feasibility figures (IK failures, blocked targets, arm-arm contacts,
joint-limit margins) to the episode's :class:`~kstar.protocol.EpisodeEval`; the episode ends on success,
when the budget is spent, or when the simulation becomes unstable.
"""

from __future__ import annotations

import time

from kstar.data.observation import RobotObservation
from kstar.protocol import MAX_DECISIONS, EpisodeEval
from kstar.sim.executor import PoseExecutor
from kstar.sim.joint_executor import JointChunkExecutor
from kstar.sim.mujoco_task import MujocoTask, SimulationUnstable

#: the executor of each action space: ``(env, ik) -> executor`` with ``act(action, ik_seed) -> ExecutionReport``
EXECUTORS = {
    "keyframe_pose": lambda env, ik: PoseExecutor(env, ik=ik),
    "joint_trajectory": lambda env, ik: JointChunkExecutor(env),
}


def finish_episode(ev: EpisodeEval, env: MujocoTask, policy_seconds: float, start: float) -> EpisodeEval:
    """The episode's outcome and timings (success only without an instability)."""
    ev.success = bool(env.succeeded) and not ev.reason
    ev.furthest_phase, ev.phases_hit = env.furthest_phase, sorted(env.phases_hit)
    ev.policy_ms = 1000 * policy_seconds / max(ev.decisions, 1)
    ev.wall_seconds = time.perf_counter() - start
    ev.sim_seconds = float(env.cur_time)
    return ev


def rollout(
    agent,
    env: MujocoTask,
    seed: int,
    recorder=None,
    max_decisions: int = MAX_DECISIONS,
    ik_seed: str = "predicted",
    ik: str = "dls",
) -> EpisodeEval:
    """One closed-loop episode of ``agent`` on ``env`` reset to ``seed``. ``ik_seed="predicted"``: a
    keyframe policy's predicted joints (KStar's regularizer) seed the IK first; ``"current"``: only the
    current joints and the fixed fallbacks (a fair comparison with a policy that predicts no joints).
    ``ik`` is the pose executor's IK; ``recorder.capture(step_info)`` sees every control step (videos)."""
    start = time.perf_counter()
    env.reset(seed)
    if agent.action_space not in EXECUTORS:
        raise ValueError(f"no executor for action space {agent.action_space!r}; known: {', '.join(EXECUTORS)}")
    executor = EXECUTORS[agent.action_space](env, ik)
    if recorder is not None:
        executor.on_step = recorder.capture
    agent.reset(env.instruction, seed)
    ev = EpisodeEval(seed)
    policy_seconds = 0.0
    trajectory = [env.lowdim_state()]
    try:
        for _ in range(agent.decision_budget(max_decisions)):
            obs = RobotObservation(trajectory[-1], env.instruction, env.render, trajectory)
            t0 = time.perf_counter()
            action = agent.select_action(obs)
            policy_seconds += time.perf_counter() - t0
            ev.decisions += 1
            report = executor.act(action, ik_seed)
            trajectory = report.states or [env.lowdim_state()]
            if report.invalid:
                ev.invalid_decisions += 1
                continue
            ev.ik_failures += report.ik_failures
            ev.ik_failure_decisions += int(report.ik_failures > 0)
            ev.arm_contact_decisions += int(report.arm_contact)
            ev.arm_contact_steps += report.contact_steps
            ev.blocked_decisions += int(report.blocked)
            ev.min_joint_margin = min(ev.min_joint_margin, report.min_joint_margin)
            if env.succeeded:
                break
    except SimulationUnstable as exc:
        ev.reason = str(exc)
    return finish_episode(ev, env, policy_seconds, start)


__all__ = ["EXECUTORS", "finish_episode", "rollout"]
