"""Where a push_box policy leaves the box: its offset from the target centre at the end of an episode.

    python benchmarks/push_offset.py RUN --seeds 100000,100010 [--ik-seed current] [--json]

Replays evaluation episodes (``kstar.rollout.rollout``: the same scenes, sampler
generator and executor as ``kstar eval``) and reports, in the task frame (x along the box's long side and
the arms' axis, y the push direction), the box centre minus the target centre in cm. Success needs both
within 5 cm (``kstar.sim.tasks.push_box``). About 20-40 s an episode on one core.

Each row also gives the scene's variation (the task frame's shift on the table's axes, cm, and yaw, rad: box
and target move together; the push runs along the table's y within the +/-10 deg yaw). Which scenes a cell
fails, against that variation and the training scenes, is ``benchmarks/scene_difficulty.py --cells``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from kstar.evaluate import run_policy_episode
from kstar.policy import load_policy
from kstar.sim.poses import rot_z
from kstar.sim.tasks import make_env


def offset(policy, env, seed: int, ik_seed: str) -> dict:
    """One episode: its outcome and the box's final offset from the target (task frame, cm)."""
    with torch.no_grad():
        ev = run_policy_episode(policy, env, seed, ik_seed=ik_seed)
    box = env.object_poses()["box"][:3]
    d = rot_z(-env.frame.yaw) @ (box - env.target)
    return {"seed": seed, "success": bool(ev.success), "decisions": ev.decisions,
            "box_minus_target_cm": [round(100 * float(v), 1) for v in d[:2]], **variation(env)}  # fmt: skip


def variation(env) -> dict:
    """The scene's variation after a reset: the task frame's shift (cm) and yaw (rad)."""
    return {"shift_cm": [round(100 * float(v), 2) for v in env.frame.shift[:2]], "yaw": round(env.frame.yaw, 4)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a run or checkpoint directory of a push_box policy")
    parser.add_argument("--seeds", required=True, help="comma-separated evaluation episode seeds")
    parser.add_argument("--ik-seed", choices=("current", "predicted"), default="current")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    policy = load_policy(args.run)
    policy.model.eval()
    env = make_env("push_box", image_size=policy.config.image_size)
    for s in args.seeds.split(","):
        row = offset(policy, env, int(s), args.ik_seed)
        if args.json:
            print(json.dumps(row), flush=True)
        else:
            x, y = row["box_minus_target_cm"]
            print(f"seed {s}: {'success' if row['success'] else 'failure'} after {row['decisions']} decisions, "
                  f"box - target x {x:+.1f} cm, y {y:+.1f} cm", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
