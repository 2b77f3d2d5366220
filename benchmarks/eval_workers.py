"""Closed-loop evaluation speed with 1 and with 2 worker processes, on the same seeds, side by side.

Evaluates a copy of a run (so the run's own results files stay as they are) on N episodes with each
worker count, one after the other, checks that the episodes agree, and prints episodes per minute,
the speed-up and the machine's load while it ran.

    python benchmarks/eval_workers.py --checkpoint RUN --task TASK [--episodes 20] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
from pathlib import Path

from kstar.evaluate import evaluate

KEYS = ("seed", "success", "decisions", "ik_failures", "arm_contact_decisions", "invalid_decisions")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", required=True, help="a `kstar train` run")
    ap.add_argument("--task", required=True)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=100_000)
    ap.add_argument("--workers", default="1,2", help="worker counts to compare (default 1,2)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        shutil.copytree(args.checkpoint, run, ignore=shutil.ignore_patterns("train_state", "checkpoints", "logs"))
        results = {}
        for w in (int(x) for x in args.workers.split(",")):
            load_before = os.getloadavg()[0]
            s = evaluate(run, args.task, episodes=args.episodes, seed=args.seed, workers=w)
            results[w] = s
            rows.append(
                {
                    "workers": w,
                    "episodes": s["episodes"],
                    "success_rate": s["success_rate"],
                    "wall_seconds": s["wall_seconds"],
                    "episodes_per_minute": s["episodes_per_minute"],
                    "load_before": load_before,
                    "load_after": os.getloadavg()[0],
                }
            )
    first = next(iter(results.values()))
    agree = all(
        [e[k] for k in KEYS] == [f[k] for k in KEYS]
        for r in results.values()
        for e, f in zip(first["per_episode"], r["per_episode"], strict=True)
    )
    out = {"task": args.task, "checkpoint": args.checkpoint, "cpus": os.cpu_count(), "rows": rows, "agree": agree}
    if len(rows) > 1:
        out["speedup"] = rows[-1]["episodes_per_minute"] / rows[0]["episodes_per_minute"]
    if args.json:
        print(json.dumps(out))
        return
    for r in rows:
        print(
            f"{args.task}: {r['workers']} worker(s): {r['episodes_per_minute']:.1f} episodes/min "
            f"({r['episodes']} episodes, {r['wall_seconds']:.0f} s, success {r['success_rate']:.0%}, "
            f"load {r['load_before']:.1f} -> {r['load_after']:.1f})"
        )
    print(f"speed-up {out.get('speedup', 1.0):.2f}x; same episodes with every worker count: {agree}")


if __name__ == "__main__":
    main()
