"""The dense oracle: each demonstration's own joint trajectory executed as DP-J executes its predictions,
exact or with joint errors. How precisely must a joint-space policy reproduce it for the task to succeed?

    python benchmarks/dense_oracle.py STORE [--noise 0,0.005,0.01,0.02] [--chunk 8] [--episodes N] [--json]

For every episode of ``STORE`` (its seed, so the scene is the demonstration's), resets the task and
executes the demonstration's commanded joint positions and gripper commands at the control rate, one
:meth:`kstar.sim.mujoco_task.MujocoTask.step_joints` per step: the targets DP-J is trained to predict
(:class:`kstar.data.dense.DenseJointDataset`, ``target_joints``) through the executor its rollout uses
(:class:`kstar.sim.joint_executor.JointChunkExecutor`). After the last command it holds the last target, up to
DP-J's budget of 1.5 times the demonstration. Exact, this is the success a perfect DP-J
gets (the expert replayed). Perturbed:

- ``--noise S``: every arm joint target moved by Gaussian noise of ``S`` rad, one draw per ``--chunk``
  control steps (default 8, the steps DP-J executes of each prediction), so each executed chunk is off
  by its own constant, as a receding-horizon prediction's error would be; the draw is seeded by the
  episode seed and ``S``. ``--arms`` restricts it.

No camera is rendered: a few seconds per episode on one core. The tool-tip displacement a joint error
causes is reported too (``tool_error_cm``: the mean over steps and arms of the distance between the tool
tips of the noisy and the exact targets, by the robot's forward kinematics), so the curve reads in the
same centimetres as ``keyframe_oracle.py --noise``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import mujoco
import numpy as np

from keyframe_oracle import load_demos  # benchmarks/, beside this script
from kstar.data.store import Episode
from kstar.robots.limits import min_joint_limit_margin
from kstar.stats import wilson_interval


def noise_offsets(seed: int, noise_rad: float, steps: int, chunk: int, mask: np.ndarray) -> np.ndarray:
    """``[steps, J]`` joint offsets (rad): one Gaussian draw per ``chunk`` steps, zero where ``mask`` is 0."""
    rng = np.random.default_rng([seed, int(round(noise_rad * 1e6))])
    draws = rng.normal(0.0, noise_rad, size=(int(np.ceil(steps / chunk)), mask.size)) * mask
    return np.repeat(draws, chunk, axis=0)[:steps]


def tool_tips(env, data: mujoco.MjData, q: np.ndarray) -> np.ndarray:
    """Tool-tip positions ``[2, 3]`` of the joint positions ``q [J]`` (forward kinematics on ``data``)."""
    for arm, idx in enumerate(env.arm_qpos):
        data.qpos[idx] = q[env.arm_slice(arm)]
    mujoco.mj_kinematics(env.mj_model, data)
    return np.stack([data.site_xpos[s].copy() for s in env.grip_sites])


def tool_error_cm(env, exact: np.ndarray, noisy: np.ndarray) -> float:
    """Mean tool-tip distance (cm) between the joint targets ``exact`` and ``noisy`` ``[T, J]``, both arms."""
    data = mujoco.MjData(env.mj_model)
    data.qpos[:] = env.mj_data.qpos
    dist = [np.linalg.norm(tool_tips(env, data, a) - tool_tips(env, data, b), axis=-1).mean()
            for a, b in zip(exact, noisy, strict=True)]  # fmt: skip
    return float(np.mean(dist) * 100)


def episode(env, demo: Episode, noise_rad: float, chunk: int, mask: np.ndarray) -> dict:
    """Replay ``demo``'s commanded joints (steps 1 .. T-1: row i holds what was commanded from state i-1),
    then hold the last target up to 1.5 T steps; success, steps, furthest phase, joint margin."""
    env.reset(demo.seed)
    q_cmd = np.asarray(demo.steps["commanded_joints"], dtype=float)[1:]
    grip = np.asarray(demo.steps["gripper_command"], dtype=bool)[1:]
    offsets = noise_offsets(demo.seed, noise_rad, len(q_cmd), chunk, mask)
    targets = np.clip(q_cmd + offsets, env.joint_lower, env.joint_upper)
    budget = int(np.ceil(1.5 * demo.length))
    margin = float("inf")
    steps = 0
    for t in range(budget):
        k = min(t, len(targets) - 1)
        env.step_joints(targets[k], grip[k])
        steps += 1
        q = env.joint_positions()
        margin = min(margin, min_joint_limit_margin(q, env.joint_lower, env.joint_upper))
        if env.succeeded:
            break
    every = max(1, len(q_cmd) // 40)  # the tool error on 40 steps of the trajectory is enough for a mean
    return {
        "seed": demo.seed,
        "success": bool(env.succeeded),
        "steps": steps,
        "demo_steps": demo.length,
        "furthest_phase": env.furthest_phase,
        "min_joint_margin": round(margin, 4),
        "tool_error_cm": round(tool_error_cm(env, q_cmd[::every], targets[::every]), 3) if noise_rad else 0.0,
    }


def summary(eps: list[dict], phases: list[str]) -> dict:
    n, k = len(eps), sum(e["success"] for e in eps)
    reached = {p: sum(e["furthest_phase"] >= i for e in eps) / n for i, p in enumerate(phases)}
    return {
        "episodes": n,
        "successes": k,
        "success_rate": k / n,
        "ci95": [round(x, 3) for x in wilson_interval(k, n)],
        "phase_rates": reached,
        "tool_error_cm": round(float(np.mean([e["tool_error_cm"] for e in eps])), 3),
        "failed_seeds": [e["seed"] for e in eps if not e["success"]],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("store", type=Path, help="a demonstration store (kstar collect)")
    parser.add_argument("--noise", default="0", help="comma-separated Gaussian joint noise, rad (default 0)")
    parser.add_argument("--chunk", type=int, default=8, help="control steps per noise draw (default 8, DP-J's)")
    parser.add_argument("--arms", default="0,1", help="the arms --noise moves (default 0,1)")
    parser.add_argument("--episodes", type=int, default=None, help="only the store's first N episodes")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    try:
        levels = [float(x) for x in args.noise.split(",") if x.strip()]
        arms = {int(a) for a in args.arms.split(",")}
    except ValueError:
        raise SystemExit("--noise takes comma-separated numbers (rad), --arms comma-separated 0 and/or 1") from None
    if not levels or min(levels) < 0:
        raise SystemExit(f"--noise takes numbers >= 0 (rad), got {args.noise!r}")
    if arms - {0, 1} or not arms:
        raise SystemExit(f"--arms takes 0 and/or 1, got {args.arms!r}")
    if args.chunk < 1:
        raise SystemExit(f"--chunk must be at least 1 control step, got {args.chunk}")
    demos, task, env = load_demos(args.store, args.episodes)
    per_arm = env.joint_lower.size // 2
    mask = np.asarray([float(a in arms) for a in range(2) for _ in range(per_arm)])
    rows = []
    for s in levels:
        eps = []
        for i, demo in enumerate(demos):
            eps.append(episode(env, demo, s, args.chunk, mask))
            if not args.json:
                e = eps[-1]
                print(f"noise {s} rad [{i + 1}/{len(demos)}] seed {demo.seed}: "
                      f"{'success' if e['success'] else 'failure'} in {e['steps']} steps", flush=True)  # fmt: skip
        rows.append({"noise_rad": s, **summary(eps, env.phases), "per_episode": eps})
    env.close()
    out = {"store": str(args.store), "task": task, "chunk": args.chunk, "noise_arms": sorted(arms), "levels": rows}
    if args.json:
        print(json.dumps(out))
        return
    for r in rows:
        lo, hi = r["ci95"]
        print(f"noise {r['noise_rad']} rad (tool tip {r['tool_error_cm']:.2f} cm): success "
              f"{r['successes']}/{r['episodes']} [{lo:.0%}, {hi:.0%}]")  # fmt: skip


if __name__ == "__main__":
    main()
