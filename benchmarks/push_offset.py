"""Where a push_box policy leaves the box: its offset from the target centre at the end of an episode.

    python benchmarks/push_offset.py RUN --seeds 100000,100010 [--ik-seed current] [--json]
    python benchmarks/push_offset.py --scenes EVAL_JSON [--train-store STORE] [--json]

Replays evaluation episodes (``kstar.policy.rollout.run_keyframe_episode``: the same scenes, sampler
generator and executor as ``kstar eval``) and reports, in the task frame (x along the box's long side and
the arms' axis, y the push direction), the box centre minus the target centre in cm. Success needs both
within 5 cm (``kstar.sim.tasks.push_box``). About 20-40 s an episode on one core.

``--scenes``: no policy; for every episode of a ``kstar eval`` results file, its outcome and its scene's
variation (the task frame's shift on the table's axes, cm, and yaw, rad: box and target move together; the
push runs along the table's y within the +/-10 deg yaw), with the Spearman correlation of failure against
each (scipy's p) and how many of the training store's scenes share the failures' range of the y shift.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from scipy.stats import spearmanr

from kstar.data.store import EpisodeStore
from kstar.policy import load_policy
from kstar.policy.rollout import run_keyframe_episode
from kstar.sim.poses import rot_z
from kstar.sim.tasks import make_env


def offset(policy, env, seed: int, ik_seed: str) -> dict:
    """One episode: its outcome and the box's final offset from the target (task frame, cm)."""
    with torch.no_grad():
        ev = run_keyframe_episode(policy, env, seed, ik_seed=ik_seed)
    box = env.object_poses()["box"][:3]
    d = rot_z(-env.frame.yaw) @ (box - env.target)
    return {"seed": seed, "success": bool(ev.success), "decisions": ev.decisions,
            "box_minus_target_cm": [round(100 * float(v), 1) for v in d[:2]], **variation(env)}  # fmt: skip


def variation(env) -> dict:
    """The scene's variation after a reset: the task frame's shift (cm) and yaw (rad)."""
    return {"shift_cm": [round(100 * float(v), 2) for v in env.frame.shift[:2]], "yaw": round(env.frame.yaw, 4)}


def scenes(eval_file: Path, train_store: Path | None) -> dict:
    """Failure against the scene's variation over the episodes of ``eval_file``."""
    found = json.loads(eval_file.read_text())
    if found.get("task") != "push_box" or "per_episode" not in found:
        raise SystemExit(f"error: {eval_file} is no push_box results file of `kstar eval` (task "
                         f"{found.get('task')!r}); give an eval_push_box_*.json")  # fmt: skip
    episodes = found["per_episode"]
    env = make_env("push_box", image_size=32)
    rows = []
    for ep in episodes:
        env.reset(int(ep["seed"]))
        rows.append({"seed": int(ep["seed"]), "success": bool(ep["success"]), **variation(env)})
    failed = np.array([not r["success"] for r in rows], float)
    features = {
        "shift_x": np.array([r["shift_cm"][0] for r in rows]),
        "shift_y": np.array([r["shift_cm"][1] for r in rows]),
        "yaw": np.array([r["yaw"] for r in rows]),
    }
    out = {"episodes": len(rows), "failures": int(failed.sum()), "features": {}}
    for name, vals in features.items():
        rho, p = spearmanr(vals, failed) if failed.any() and not failed.all() else (float("nan"), float("nan"))
        lost = vals[failed == 1]
        span = [float(lost.min()), float(lost.max())] if len(lost) else None
        out["features"][name] = {"rho": round(float(rho), 3), "p_value": float(p), "failures_range": span}
    if failed.any():
        lo = out["features"]["shift_y"]["failures_range"][0]
        inside = features["shift_y"] >= lo
        out["shift_y_at_least_failures_min"] = {"cm": lo, "scenes": int(inside.sum()),
                                                "failures": int(failed[inside].sum())}  # fmt: skip
        if train_store is not None:
            seeds = EpisodeStore.open(train_store).seeds()
            train = []
            for seed in seeds:
                env.reset(int(seed))
                train.append(100 * env.frame.shift[1])
            out["shift_y_at_least_failures_min"]["training_scenes"] = int((np.array(train) >= lo).sum())
            out["training_scenes"] = len(seeds)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, nargs="?", help="a run or checkpoint directory of a push_box policy")
    parser.add_argument("--seeds", help="comma-separated evaluation episode seeds")
    parser.add_argument("--scenes", type=Path, metavar="EVAL_JSON", help="a push_box results file of `kstar eval`")
    parser.add_argument("--train-store", type=Path, help="with --scenes: the store the policy trained on")
    parser.add_argument("--ik-seed", choices=("current", "predicted"), default="current")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.scenes is not None:
        try:
            found = scenes(args.scenes, args.train_store)
        except (OSError, json.JSONDecodeError) as exc:
            raise SystemExit(f"error: cannot read {args.scenes} or the store: {exc}") from None
        print(json.dumps(found) if args.json else json.dumps(found, indent=1))
        return
    if args.run is None or args.seeds is None:
        parser.error("give RUN and --seeds (or --scenes EVAL_JSON)")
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
