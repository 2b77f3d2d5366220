"""Why a policy's decisions fail IK: per decision and arm, what was asked and how far it lies from feasible.

    python benchmarks/ik_stuck.py RUN TASK --seeds 100008,100011 [--ik-seed current] [--json]

Replays the closed loop of ``kstar.rollout.rollout`` (same observation, sampler
generator and executor, so the episodes are those of the evaluation) and, for every decision where an
arm's IK fails, reports in cm / rad:

- ``target``: the predicted tool-tip position and its distance from the arm's base (the Panda reaches
  about 85 cm);
- ``ik_residual_*``: how far the executor's best joint solution ends from the target (> 1 cm or
  > 0.05 rad is a failure, :data:`kstar.sim.ik.IK_POS_TOL`);
- ``restarts_residual_*``: the best of 64 extra IK solves from random seeds within the joint limits,
  i.e. whether the target is out of reach altogether or only missed by the executor's seeds;
- for policies with a joint head (KStar, ST-only): ``joints_fk_gap_*``, the distance between the tool
  pose the predicted joints give (MuJoCo forward kinematics) and the predicted pose, and
  ``joints_outside_limits``, by how much (rad) the predicted joints leave the limits; and per arm the
  position gap at every decision (``joints_fk_gap_cm``), failed or not.

Costs about as much as the evaluation of those episodes (one core; up to 25 decisions each).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import mujoco
import numpy as np
import torch

from kstar.policy import load_policy
from kstar.policy.agent import observation
from kstar.robots.transforms import quat_to_matrix
from kstar.sim.executor import ArmCommand, PoseExecutor
from kstar.sim.ik import rotation_error
from kstar.sim.tasks import make_env


def _link0(env, arm: int) -> np.ndarray | None:
    """The arm's base (robosuite's ``robot{i}_link0``), where the scene has one."""
    model = env.mj_model
    name = f"robot{arm}_link0"
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name) < 0:
        return None
    return env.mj_data.xpos[model.body(name).id].copy()


def episode(policy, env, seed: int, ik_seed: str, restarts: int = 64) -> dict:
    """One evaluation episode, with the figures of the module docstring for every arm whose IK failed."""
    env.reset(seed)
    executor = PoseExecutor(env)
    text = policy.text.encode([env.instruction])
    gen = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    history: list[np.ndarray] = []
    frames: list = []
    failures, decisions = [], 0
    fk_gaps: list[list[float]] = [[], []]
    for step in range(25):
        batch = observation(policy, env, history, frames)
        with torch.inference_mode():
            pred = policy.model.predict_action(batch, text, generator=gen)
        history.append(env.joint_positions().astype(np.float32))
        decisions += 1
        pos, quat = pred["pos"][0, 0].double().numpy(), pred["quat"][0, 0].double().numpy()
        joints = pred["joints"][0, 0].double().numpy() if pred["joints"] is not None else None
        commands = [
            ArmCommand(pos[a], quat[a] / np.linalg.norm(quat[a]), bool(pred["gripper_open"][0, 0, a])) for a in range(2)
        ]
        qpos = env.mj_data.qpos.copy()
        if joints is not None:  # the joint head against the pose head, at every decision and arm
            for arm in range(2):
                fk_pos, _ = executor.iks[arm].site_pose(qpos, joints[env.arm_slice(arm)])
                fk_gaps[arm].append(round(100 * float(np.linalg.norm(fk_pos - commands[arm].pos)), 1))
        report = executor.execute(commands, joint_seed=joints if ik_seed == "predicted" else None)
        for arm, arm_report in enumerate(report.arms):
            if not arm_report.ik_failed:
                continue
            ik, cmd = executor.iks[arm], commands[arm]
            mat = quat_to_matrix(cmd.quat)
            base = _link0(env, arm)
            seeds = [rng.uniform(ik.lower, ik.upper) for _ in range(restarts)]
            best = ik.solve(qpos, cmd.pos, mat, seeds)
            row = {
                "decision": step, "arm": arm, "target": [round(float(x), 3) for x in cmd.pos],
                "gripper_open": cmd.gripper_open,
                "ik_residual_cm": round(100 * arm_report.ik_pos_error, 2),
                "ik_residual_rad": round(arm_report.ik_rot_error, 3),
                "restarts_residual_cm": round(100 * best.pos_error, 2),
                "restarts_residual_rad": round(best.rot_error, 3),
            }  # fmt: skip
            if base is not None:
                row["reach_cm"] = round(100 * float(np.linalg.norm(cmd.pos - base)), 1)
            if joints is not None:
                q = joints[env.arm_slice(arm)]
                fk_pos, fk_mat = ik.site_pose(qpos, q)
                row["joints_fk_gap_cm"] = round(100 * float(np.linalg.norm(fk_pos - cmd.pos)), 2)
                row["joints_fk_gap_rad"] = round(float(np.linalg.norm(rotation_error(mat, fk_mat))), 3)
                row["joints_outside_limits"] = round(
                    float(np.max(np.maximum(ik.lower - q, 0) + np.maximum(q - ik.upper, 0))), 3
                )
            failures.append(row)
        if env.succeeded:
            break
    return {
        "seed": seed, "success": bool(env.succeeded), "decisions": decisions, "ik_failures": failures,
        "joints_fk_gap_cm": fk_gaps if joints is not None else None,
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("task")
    parser.add_argument("--seeds", required=True, help="comma-separated evaluation episode seeds")
    parser.add_argument("--ik-seed", choices=("current", "predicted"), default="current")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    policy = load_policy(args.run)
    policy.model.eval()
    env = make_env(args.task, image_size=policy.config.image_size)
    out = [episode(policy, env, int(s), args.ik_seed) for s in args.seeds.split(",")]
    if args.json:
        print(json.dumps(out))
        return
    for ep in out:
        print(f"seed {ep['seed']}: {'success' if ep['success'] else 'failure'}, {ep['decisions']} decisions, "
              f"{len(ep['ik_failures'])} arm IK failures")  # fmt: skip
        if ep["joints_fk_gap_cm"] is not None:
            for arm, gaps in enumerate(ep["joints_fk_gap_cm"]):
                print(f"  arm {arm}: FK of the predicted joints vs the predicted pose, per decision (cm): {gaps}")
        for row in ep["ik_failures"]:
            print("  " + ", ".join(f"{k} {v}" for k, v in row.items()))


if __name__ == "__main__":
    main()
