"""Closed-loop evaluation of a trained policy, with the kinematic-feasibility figures (BENCHMARK.md).

Each episode resets the task to an evaluation seed (from 100000 upward, which no demonstration
uses), then asks the policy for at most 25 decisions. A decision is the first element of the
predicted chunk: a tool-tip pose and gripper command per arm, executed by the pose executor (IK
seeded by the policy's predicted joints when the kinematics regularizer is on). Per decision we
record IK failures (an arm's target unreachable within limits: position error over 1 cm or
orientation error over 0.05 rad), arm-arm contacts during its execution, the smallest joint-limit
margin along the path, and the policy's own time. A prediction with NaN is an invalid decision (the
arms stay), not a crash. W worker processes evaluate the same seeds to the same results as one.

DP-J (joint trajectories) decides in receding horizon instead: each decision predicts ``pred_horizon``
joint targets and executes the first ``action_horizon`` at the control rate. Its budget is in control
steps, not decisions: 1.5x the longest training demonstration (recorded in ``run.json``), so it gets
at least the time the expert needed; it has no IK, so its IK-failure figures are 0 by construction.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from kstar.data.dataset import state_vector
from kstar.data.frames import camera_arrays, image_input
from kstar.exceptions import CheckpointError, KStarError
from kstar.paths import ensure_writable_dir
from kstar.policy import load_policy
from kstar.policy.checkpoint import read_run
from kstar.protocol import EVAL_SEED, MAX_DECISIONS, EpisodeEval, eval_file, summarize
from kstar.sim.executor import ArmCommand, PoseExecutor
from kstar.sim.mujoco_task import MujocoTask, SimulationUnstable
from kstar.sim.tasks import make_env, task_class, task_robot


def observation(policy, env: MujocoTask, history: list[np.ndarray], frames: list | None = None) -> dict:
    """The policy's input batch (B = 1) from the simulator, as the dataset serves it in training.

    ``history``: the joints at the previous decisions. ``frames`` (rgbd with ``image_history > 0``):
    the raw camera arrays of the previous decisions; this decision's are appended to it.
    """
    cfg, norm = policy.config, policy.normalizer
    s = env.lowdim_state()
    state = state_vector(s["joint_positions"], s["gripper_open"], s["tool_poses"], s["object_state"])
    past = history[-cfg.history :] if cfg.history > 0 else []
    first = history[0] if history else s["joint_positions"]  # the episode's first joints, as in training
    past = [first] * (cfg.history - len(past)) + past
    batch = {
        "state": norm.state(torch.as_tensor(state)).unsqueeze(0),
        "joint_history": torch.as_tensor(np.stack([*past, s["joint_positions"]]), dtype=torch.float32).unsqueeze(0),
    }
    if cfg.obs_mode == "rgbd":
        now = camera_arrays(env.render(cfg.cameras, size=cfg.image_size), cfg.cameras)
        n = cfg.image_history if cfg.action_space == "keyframe_pose" else 0
        views = [now]
        if n > 0:
            frames = [] if frames is None else frames
            earlier = frames[-n:]
            views = [(frames or [now])[0]] * (n - len(earlier)) + earlier + [now]
            frames.append(now)
        rgb = torch.from_numpy(np.concatenate([v[0] for v in views]))
        pts = torch.from_numpy(np.concatenate([v[1] for v in views]))
        rgb, pts = image_input(rgb, pts, norm)
        batch["rgb"], batch["points"] = rgb.unsqueeze(0), pts.unsqueeze(0)
    return batch


def _finish_episode(ev: EpisodeEval, env: MujocoTask, policy_seconds: float, start: float) -> EpisodeEval:
    ev.success = bool(env.succeeded) and not ev.reason
    ev.furthest_phase, ev.phases_hit = env.furthest_phase, sorted(env.phases_hit)
    ev.policy_ms = 1000 * policy_seconds / max(ev.decisions, 1)
    ev.wall_seconds = time.perf_counter() - start
    return ev


def dense_observation(policy, env: MujocoTask, states: list[np.ndarray], render: bool = True) -> dict:
    """DP-J's input batch (B = 1): the last ``obs_horizon`` control-step states (start-padded).

    ``render=False`` only records the state (between decisions, where no camera frame is used).
    """
    cfg, norm = policy.config, policy.normalizer
    s = env.lowdim_state()
    states.append(state_vector(s["joint_positions"], s["gripper_open"], s["tool_poses"], s["object_state"]))
    hist = states[-cfg.obs_horizon :]
    hist = [hist[0]] * (cfg.obs_horizon - len(hist)) + hist
    batch = {"state_history": norm.state(torch.as_tensor(np.stack(hist))).unsqueeze(0)}
    if cfg.obs_mode == "rgbd" and render:
        batch.update({k: v for k, v in observation(policy, env, []).items() if k in ("rgb", "points")})
    return batch


def dense_budget(policy) -> int:
    """DP-J's decisions per episode: 1.5x the longest training demonstration, in executed chunks."""
    steps = int(policy.info.get("max_demo_steps") or MAX_DECISIONS * policy.config.action_horizon)
    return int(np.ceil(1.5 * steps / policy.config.action_horizon))


def run_joint_trajectory_episode(policy, env: MujocoTask, seed: int, recorder=None) -> EpisodeEval:
    start = time.perf_counter()
    env.reset(seed)
    text = policy.text.encode([env.instruction])
    gen = torch.Generator().manual_seed(seed)
    lo, hi = np.asarray(policy.robot.lower), np.asarray(policy.robot.upper)
    states: list[np.ndarray] = []
    ev = EpisodeEval(seed, False, 0, 0, 0, 0, 0, 0, float("inf"), 0.0, 0.0)
    policy_seconds = 0.0
    try:
        for _ in range(dense_budget(policy)):
            t0 = time.perf_counter()
            pred = policy.model.predict_action(dense_observation(policy, env, states), text, generator=gen)
            policy_seconds += time.perf_counter() - t0
            ev.decisions += 1
            joints = pred["joints"][0].double().numpy()
            grip = pred["gripper_open"][0].numpy()
            if not np.all(np.isfinite(joints)):
                ev.invalid_decisions += 1
                env.step_joints(env.q_target, env.gripper_cmd_open)
                continue
            contact = 0
            for k in range(policy.config.action_horizon):
                info = env.step_joints(joints[k], grip[k])
                if recorder is not None:
                    recorder.capture(info)
                contact += int(info.arm_contact)
                q = env.joint_positions()
                ev.min_joint_margin = min(ev.min_joint_margin, float(np.min(np.minimum(q - lo, hi - q))))
                if k < policy.config.action_horizon - 1:
                    dense_observation(policy, env, states, render=False)  # the control-rate state history
                if env.succeeded:
                    break
            ev.arm_contact_decisions += int(contact > 0)
            ev.arm_contact_steps += contact
            if env.succeeded:
                break
    except SimulationUnstable as exc:
        ev.reason = str(exc)
    return _finish_episode(ev, env, policy_seconds, start)


IK_SEEDS = ("predicted", "current")


def run_policy_episode(
    policy,
    env: MujocoTask,
    seed: int,
    recorder=None,
    max_decisions: int = MAX_DECISIONS,
    ik_seed: str = "predicted",
) -> EpisodeEval:
    """One closed-loop episode. ``ik_seed="predicted"``: the policy's predicted joints (KStar's
    regularizer) seed the IK first; ``"current"``: only the current joints and the fixed fallbacks,
    as for a policy without joint predictions (a fair comparison of the policies alone)."""
    if policy.config.action_space == "joint_trajectory":
        return run_joint_trajectory_episode(policy, env, seed, recorder)
    start = time.perf_counter()
    env.reset(seed)
    executor = PoseExecutor(env)
    if recorder is not None:
        executor.on_step = recorder.capture
    text = policy.text.encode([env.instruction])
    gen = torch.Generator().manual_seed(seed)
    history: list[np.ndarray] = []
    frames: list = []
    ev = EpisodeEval(seed, False, 0, 0, 0, 0, 0, 0, float("inf"), 0.0, 0.0)
    policy_seconds = 0.0
    try:
        for _ in range(max_decisions):
            t0 = time.perf_counter()
            batch = observation(policy, env, history, frames)
            pred = policy.model.predict_action(batch, text, generator=gen)
            policy_seconds += time.perf_counter() - t0
            history.append(env.joint_positions().astype(np.float32))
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
            ev.min_joint_margin = min(ev.min_joint_margin, report.min_joint_margin)
            if env.succeeded:
                break
    except SimulationUnstable as exc:
        ev.reason = str(exc)
    return _finish_episode(ev, env, policy_seconds, start)


def _check(run: Path, task: str) -> None:
    """Refuse a checkpoint of another task or robot before loading anything heavy."""

    config, info = read_run(run)
    tasks = info.get("tasks") or list(config.tasks)
    if tasks and task not in tasks:
        raise CheckpointError(
            f"the checkpoint was trained on {', '.join(tasks)}, not {task}; "
            "evaluate it on its task or train one for this task"
        )

    if config.robot != task_robot(task):
        raise CheckpointError(
            f"the checkpoint is for robot {config.robot!r}; task {task} uses {task_robot(task)}: "
            "train one on this task's demos"
        )


_w: dict = {}  # per worker process: the loaded policy and environment


def _init_worker(run: str, task: str, denoising_steps: int | None = None, ik_seed: str = "predicted") -> None:

    torch.set_num_threads(1)
    _w["policy"] = policy = load_policy(run, denoising_steps)
    _w["env"] = make_env(task, image_size=policy.config.image_size)
    _w["ik_seed"] = ik_seed


def _episode_in_worker(seed: int) -> EpisodeEval:
    return run_policy_episode(_w["policy"], _w["env"], seed, ik_seed=_w["ik_seed"])


def evaluate(
    run: str | Path,
    task: str,
    episodes: int = 100,
    seed: int = EVAL_SEED,
    workers: int = 1,
    video_dir: str | Path | None = None,
    video_episodes: int = 2,
    on_episode=None,
    denoising_steps: int | None = None,
    ik_seed: str = "predicted",
) -> dict:
    """Roll the run's policy out on ``episodes`` seeds from ``seed``; the summary (also written to RUN).

    ``denoising_steps`` overrides the checkpoint's ``inference_steps``, ``ik_seed`` chooses what seeds
    the IK (:func:`run_policy_episode`); the results file's name says when either differs from the default.
    """

    task_class(task)
    if ik_seed not in IK_SEEDS:
        raise KStarError(f"unknown --ik-seed {ik_seed!r}; use {' or '.join(IK_SEEDS)}")
    run = Path(run)
    _check(run, task)
    ensure_writable_dir(run, "checkpoint directory (the evaluation is written there)")
    if video_dir is not None:
        ensure_writable_dir(video_dir, "video folder")
    policy = load_policy(run, denoising_steps)
    start = time.perf_counter()
    results: list[EpisodeEval] = []
    seeds = list(range(seed, seed + episodes))
    videos = []
    if workers == 1 or video_dir is not None:
        env = make_env(task, image_size=policy.config.image_size)
        for i, s in enumerate(seeds):
            recorder = None
            if video_dir is not None and i < video_episodes:
                from kstar.sim.video import VideoRecorder

                recorder = VideoRecorder(env)
            results.append(run_policy_episode(policy, env, s, recorder, ik_seed=ik_seed))
            if recorder is not None and recorder.frames:
                tag = "success" if results[-1].success else "failure"
                videos.append(str(recorder.save(Path(video_dir) / f"{task}_seed{s}_{tag}.mp4")))
            if on_episode is not None:
                on_episode(results[-1])
        env.close()
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(workers, initializer=_init_worker, initargs=(str(run), task, denoising_steps, ik_seed)) as pool:
            for r in pool.imap(_episode_in_worker, seeds):
                results.append(r)
                if on_episode is not None:
                    on_episode(r)
    summary = summarize(task, results, time.perf_counter() - start, workers, task_class(task).phases)
    summary["checkpoint"] = str(run)
    summary["policy"] = policy.config.policy
    summary["seed"] = seed
    summary["denoising_steps"] = policy.config.inference_steps
    summary["ik_seed"] = ik_seed
    summary["videos"] = videos
    summary["per_episode"] = [asdict(r) for r in results]
    out = eval_file(run, task, seed, episodes, denoising_steps, ik_seed)
    out.write_text(json.dumps(summary, indent=1))
    summary["results_file"] = str(out)
    return summary
