"""The grasping-task experiments of issue 13: one ``kstar benchmark`` cell per variant and task.

    python benchmarks/hard_tasks.py --out outputs/hard [--variants exact,merge01] [--report-only]

Each variant is a folder ``OUT/VARIANT`` holding a ``kstar benchmark`` of ``lowdim`` KStar on one or
more of handover_item_easy, pick_laptop, sweep_dustpan: 100 demos, the variant's training steps and
checkpoint interval and config fields (:data:`VARIANTS`), each checkpoint validated on 10 episodes,
100 evaluation episodes from seed 100000, ``--ik-seed current``. The episode stores
are shared (``OUT/data``, hard-linked into each variant). Without ``--report-only`` the missing
cells are run (resumable); the rows go to ``REPORT.json`` (task, policy, config, variant, ik_seed,
demos, episodes, success_rate, ci95, phase_rates, ...) and a table to ``REPORT.table.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
from pathlib import Path

from kstar.benchmark import BenchmarkPlan, load_cells, run_benchmark
from kstar.protocol import IK_SEEDS

TASKS = ("handover_item_easy", "pick_laptop", "sweep_dustpan")
KEYS = {"keyframe_merge": 0.01, "keyframe_samples": True}
#: variant name -> (config overrides as kstar benchmark --set gives them, training steps, checkpoint every)
VARIANTS = {
    "exact": ({}, 3000, 1000),  # PerAct2's keyframe heuristic as it is
    "merge01": ({"keyframe_merge": 0.01}, 3000, 1000),  # near-duplicate keyframes (< 1 cm, no gripper change) merged
    "merge01_10k": ({"keyframe_merge": 0.01}, 10000, 2500),  # the same, trained 3.3x longer
    # merged keyframes, samples only at step 0 and the keyframes (where the closed loop decides)
    "merge01_keys": (KEYS, 3000, 1000),
    # the same, on the executor whose IK restarts are fixed per arm (commit 5d3b39e on; they were drawn
    # from a hash of the target), with the handover demos recollected by it (the other experts' demos
    # are bit-identical under both executors)
    "merge01_keys_r2": (KEYS, 3000, 1000),
    # executor as r2; also without the keyframe at step 2 where the arms settle after reset (keyframe_merge_start)
    "merge01_keys_start": ({**KEYS, "keyframe_merge_start": True}, 3000, 1000),
}


def plan_for(task: str, variant: str, args, policy: str = "kstar") -> BenchmarkPlan:
    overrides, steps, every = VARIANTS[variant]
    return BenchmarkPlan(
        tasks=(task,), demos=(100,), policies=(policy,), seeds=1, config="lowdim", steps=steps,
        checkpoint_every=every, validate=10, episodes=args.episodes, workers=1, ik_seed="current",
        overrides=overrides,
    )  # fmt: skip


def share_store(out: Path, variant: str, task: str) -> None:
    """Hard-link ``OUT/data/TASK_lowdim`` into the variant's benchmark folder (one store per task)."""
    src, dst = out / "data" / f"{task}_lowdim", out / variant / "data" / f"{task}_lowdim"
    if src.exists() and not dst.exists():
        dst.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run(["cp", "-al", str(src), str(dst)], check=True)


def rows(args) -> list[dict]:
    keep = ("task", "policy", "demos", "episodes", "success_rate", "ci95", "phase_rates", "decisions_per_episode",
            "ik_failure_rate", "arm_contact_rate", "selected_step", "train_commit", "eval_commit")  # fmt: skip
    out = []
    for variant in args.variants:
        for task, policy in ((t, p) for t in args.tasks for p in args.policies):
            plan = plan_for(task, variant, args, policy)
            for ik_seed in IK_SEEDS:  # KStar's own execution (predicted joints seed the IK) as an extra row
                for cell in load_cells(Path(args.out) / variant, dataclasses.replace(plan, ik_seed=ik_seed)):
                    row = {k: cell.get(k) for k in keep}
                    overrides, steps, _ = VARIANTS[variant]
                    out.append({**row, "config": "lowdim", "variant": variant, "overrides": overrides,
                                "train_steps": steps, "ik_seed": ik_seed})  # fmt: skip
    return out


def write_report(args, table: list[dict]) -> None:
    lines = [
        "| task | policy | variant | IK seed | success [95% CI] | decisions | IK failures | phases reached |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in table:
        lo, hi = r["ci95"]
        phases = ", ".join(f"{k} {100 * v:.0f}%" for k, v in r["phase_rates"].items())
        lines.append(
            f"| {r['task']} | {r['policy']} | {r['variant']} | {r['ik_seed']} | "
            f"{100 * r['success_rate']:.0f}% [{100 * lo:.0f}, {100 * hi:.0f}] | "
            f"{r['decisions_per_episode']:.1f} | {100 * r['ik_failure_rate']:.1f}% | {phases} |"
        )
    report = Path(args.report)
    report.with_suffix(".json").write_text(json.dumps(table, indent=1) + "\n")
    report.with_suffix(".table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="outputs/hard")
    ap.add_argument("--tasks", default=",".join(TASKS))
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--policies", default="kstar,dp-ee", help="DP-EE is trained identically beside KStar")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--report", default="docs/results/hard_tasks")
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args()
    args.tasks = [t for t in args.tasks.split(",") if t]
    args.variants = [v for v in args.variants.split(",") if v]
    args.policies = [p for p in args.policies.split(",") if p]
    if not args.report_only:
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        for variant in args.variants:
            for task, policy in ((t, p) for t in args.tasks for p in args.policies):
                share_store(Path(args.out), variant, task)
                run_benchmark(plan_for(task, variant, args, policy), Path(args.out) / variant, progress=False)
                write_report(args, rows(args))
    write_report(args, rows(args))


if __name__ == "__main__":
    main()
