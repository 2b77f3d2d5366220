"""Closed-loop episodes of the keyframe-pose policies (KStar, ST-only, DP-EE): observation -> decision ->
pose executor, with the per-decision feasibility figures of :class:`~kstar.protocol.EpisodeEval`.

:func:`observation` builds the policy's input from the simulator exactly as
:class:`~kstar.data.dataset.KeyframeDataset` builds it from a stored step (``docs/interfaces.md``);
:func:`run_keyframe_episode` asks for at most 25 decisions, each the first element of the predicted
chunk, executed through IK (seeded by the predicted joints when ``ik_seed="predicted"``).
"""

from __future__ import annotations

import time

import numpy as np
import torch

from kstar.data.frames import camera_arrays
from kstar.data.observation import batched, raw_observation, step_state
from kstar.protocol import MAX_DECISIONS, EpisodeEval
from kstar.sim.executor import ArmCommand, PoseExecutor
from kstar.sim.mujoco_task import MujocoTask, SimulationUnstable


def snapshot_observation(
    config, snapshot: dict, now: tuple | None, history: list[np.ndarray], frames: list | None = None
) -> dict:
    """The policy's raw input batch (B = 1) from one snapshot of the robot, as the dataset serves it in
    training (:mod:`kstar.data.observation`; the policy normalises it). The one path of the simulator's
    closed loop (:func:`observation`) and of the policy server (:mod:`kstar.serve`).

    ``snapshot``: ``joint_positions [J]``, ``gripper_open [2]``, ``tool_poses [2, 7]`` (and
    ``object_state`` for a config that reads it); ``now``: this decision's ``(rgb, points)`` of the
    config's cameras (:func:`~kstar.data.frames.stack_views`; rgbd only); ``history``: the joints at the
    previous decisions; ``frames`` (rgbd with ``image_history > 0``): the views of the previous decisions,
    this decision's appended to it.
    """
    cfg = config
    state = step_state(snapshot, object_state=cfg.object_state)
    past = history[-cfg.history :] if cfg.history > 0 else []
    first = history[0] if history else snapshot["joint_positions"]  # the episode's first joints, as in training
    past = [first] * (cfg.history - len(past)) + past
    rgb = points = None
    if cfg.obs_mode == "rgbd":
        n = cfg.image_history if cfg.action_space == "keyframe_pose" else 0
        views = [now]
        if n > 0:
            frames = [] if frames is None else frames
            earlier = frames[-n:]
            views = [(frames or [now])[0]] * (n - len(earlier)) + earlier + [now]
            frames.append(now)
        rgb, points = np.concatenate([v[0] for v in views]), np.concatenate([v[1] for v in views])
    joint_history = np.stack([*past, snapshot["joint_positions"]])
    return batched(raw_observation(state=state, joint_history=joint_history, rgb=rgb, points=points))


def observation(policy, env: MujocoTask, history: list[np.ndarray], frames: list | None = None) -> dict:
    """:func:`snapshot_observation` of the simulator's current state and cameras."""
    cfg = policy.config
    now = None
    if cfg.obs_mode == "rgbd":
        now = camera_arrays(env.render(cfg.cameras, size=cfg.image_size), cfg.cameras)
    return snapshot_observation(cfg, env.lowdim_state(), now, history, frames)


class LocalDecider:
    """The decisions of an in-process policy over one episode: it keeps the joints (and frames) of the
    previous decisions and the episode's sampling generator (seeded by the episode's seed)."""

    def __init__(self, policy, instruction: str, seed: int):
        self.policy = policy
        self.text = policy.text.encode([instruction])
        self.gen = torch.Generator().manual_seed(seed)
        self.history: list[np.ndarray] = []
        self.frames: list = []

    def __call__(self, env: MujocoTask) -> dict:
        """The predicted chunk (``KStarPolicy.predict_action``'s dict, B = 1) for the current state."""
        batch = observation(self.policy, env, self.history, self.frames)
        pred = self.policy.model.predict_action(batch, self.text, generator=self.gen)
        self.history.append(env.joint_positions().astype(np.float32))
        return pred


def finish_episode(ev: EpisodeEval, env: MujocoTask, policy_seconds: float, start: float) -> EpisodeEval:
    ev.success = bool(env.succeeded) and not ev.reason
    ev.furthest_phase, ev.phases_hit = env.furthest_phase, sorted(env.phases_hit)
    ev.policy_ms = 1000 * policy_seconds / max(ev.decisions, 1)
    ev.wall_seconds = time.perf_counter() - start
    ev.sim_seconds = float(env.cur_time)
    return ev


def run_keyframe_episode(
    policy,
    env: MujocoTask,
    seed: int,
    recorder=None,
    max_decisions: int = MAX_DECISIONS,
    ik_seed: str = "predicted",
    decider=None,
    ik: str = "dls",
) -> EpisodeEval:
    """One closed-loop episode of a keyframe-pose policy. ``ik_seed="predicted"``: the policy's
    predicted joints (KStar's regularizer) seed the IK first; ``"current"``: only the current joints
    and the fixed fallbacks, as for a policy without joint predictions (a fair comparison).
    ``decider(env) -> prediction`` asks for each decision (default: :class:`LocalDecider` of ``policy``;
    :class:`kstar.serve.RemoteDecider` asks a policy server instead)."""
    start = time.perf_counter()
    env.reset(seed)
    executor = PoseExecutor(env, ik=ik)
    if recorder is not None:
        executor.on_step = recorder.capture
    decide = decider if decider is not None else LocalDecider(policy, env.instruction, seed)
    ev = EpisodeEval(seed, False, 0, 0, 0, 0, 0, 0, float("inf"), 0.0, 0.0)
    policy_seconds = 0.0
    try:
        for _ in range(max_decisions):
            t0 = time.perf_counter()
            pred = decide(env)
            policy_seconds += time.perf_counter() - t0
            ev.decisions += 1
            pos, quat = pred["pos"][0, 0].double().numpy(), pred["quat"][0, 0].double().numpy()
            joints = pred["joints"][0, 0].double().numpy() if pred["joints"] is not None else None
            if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(quat))) or (
                joints is not None and not np.all(np.isfinite(joints))
            ):
                ev.invalid_decisions += 1
                continue
            commands = [
                ArmCommand(pos[a], quat[a] / np.linalg.norm(quat[a]), bool(pred["gripper_open"][0, 0, a]))
                for a in range(2)
            ]
            report = executor.execute(commands, joint_seed=joints if ik_seed == "predicted" else None)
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
