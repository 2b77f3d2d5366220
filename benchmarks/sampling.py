"""Success against denoising steps: the DDPM head (DDIM sampling) and the flow head (Euler), issue 16.

    python benchmarks/sampling.py --out outputs/sampling [--heads ddpm,flow] [--tasks ...]
        [--steps-list 1,2,5,10] [--train-steps 3000] [--episodes 100] [--report docs/results/sampling]

For each head, one ``kstar benchmark`` per task (``lowdim`` KStar, one training seed, 100 demos or 50 for
gym-aloha's tasks, checkpoint chosen by validation with the config's own steps) under ``OUT/HEAD``,
then the same checkpoint evaluated at every step count on the same evaluation seeds (100000 upward),
``--ik-seed current`` unless ``--ik-seed predicted``, ``--set FIELD=VALUE`` config fields for every cell
(recorded in each row; the first table ran before the keyframe recipe became the default and is
``--set keyframe_merge=0 --set keyframe_samples=false --set keyframe_merge_start=false`` today).
Everything resumes (rerun the same command); ``--report-only`` rebuilds ``REPORT.table.md`` /
``REPORT.json`` from what is done. Rows: task, policy, head, steps, success_rate, ms_per_decision,
episodes. ``--config cpu`` runs the image rows the same way (its stores must hold the ``cpu`` cameras).

Distilled students (``kstar distill``, :mod:`kstar.policy.distill`) join the table as head
``HEAD-distilled`` at their own step count when ``STUDENTS/HEAD/TASK`` (``--students``, default
``outputs/distill``) holds a student and its evaluation on the same seeds (``outputs/distill_run.sh``
runs both: ``kstar distill --teacher OUT/HEAD/runs/TASK/kstar/dD_s0`` then ``kstar eval``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
from pathlib import Path

from kstar.benchmark import BenchmarkPlan, load_cells, run_benchmark
from kstar.policy.config import parse_overrides
from kstar.protocol import EVAL_SEED, eval_file

ALOHA_DEMOS = 50
RECIPE = ("keyframe_merge", "keyframe_merge_start", "keyframe_samples")  # each row records what its run used


def demos_for(task: str) -> int:
    return ALOHA_DEMOS if task.startswith("aloha") else 100


def plan_for(args, task: str, head: str, steps: int) -> BenchmarkPlan:
    return BenchmarkPlan(
        tasks=(task,),
        demos=(demos_for(task),),
        policies=(args.policy,),
        seeds=1,
        config=args.config,
        steps=args.train_steps,
        checkpoint_every=args.checkpoint_every,
        validate=args.validate,
        episodes=args.episodes,
        workers=args.workers,
        denoising_steps=steps,
        ik_seed=args.ik_seed,
        overrides={
            "head": head,
            **({"vit_attention_dropout": 0.1} if args.config == "cpu" else {}),
            **args.overrides,
        },
    )


def head_dir(args, head: str) -> Path:
    out = Path(args.out) / head
    out.mkdir(parents=True, exist_ok=True)
    data = out / "data"
    if not data.exists():  # one episode store per task, shared by the heads
        (Path(args.out) / "data").mkdir(parents=True, exist_ok=True)
        data.symlink_to(Path("..") / "data")
    return out


def rows(args) -> list[dict]:
    """The benchmark's cell rows (:func:`kstar.benchmark.load_cells`) of every task, head and step count."""
    keep = ("success_rate", "ms_per_decision", "decisions_per_episode", "episodes", "demos", "selected_step")
    provenance = ("train_commit", "eval_commit", "config_hash")
    found = []
    for task in args.tasks:
        for head in args.heads:
            for k in args.steps_list:
                for cell in load_cells(Path(args.out) / head, plan_for(args, task, head, k)):
                    trained = json.loads((Path(cell["run"]) / "config.json").read_text())
                    found.append(
                        {"task": task, "policy": args.policy, "config": args.config, "head": head, "steps": k,
                         "ik_seed": args.ik_seed, "overrides": args.set, **{key: cell[key] for key in keep},
                         "keyframes": {f: trained.get(f) for f in RECIPE}, **{key: cell[key] for key in provenance}}
                    )  # fmt: skip
            found += student_rows(args, task, head, keep)
    return found


def student_rows(args, task: str, head: str, keep: tuple[str, ...]) -> list[dict]:
    """The distilled student of ``head`` on ``task``, evaluated like the teacher's cells."""
    run = Path(args.students) / head / task
    results = eval_file(run, task, EVAL_SEED, args.episodes, ik_seed=args.ik_seed)
    if not results.exists():
        return []
    summary = json.loads(results.read_text())
    config = json.loads((run / "config.json").read_text())
    info = json.loads((run / "run.json").read_text())
    values = {**summary, "demos": demos_for(task), "selected_step": info.get("step")}
    return [
        {"task": task, "policy": args.policy, "config": args.config, "head": f"{head}-distilled",
         "steps": config.get("denoising_steps", config.get("inference_steps")),
         "teacher_steps": config["distill_teacher_steps"],
         "ik_seed": args.ik_seed, **{key: values[key] for key in keep}}
    ]  # fmt: skip


def pick_default(table: list[dict]) -> dict | None:
    """Issue 16's rule: the (head, steps) whose success is within 2 points of each task's reference at
    the fewest steps (ties: the higher mean success); None when no setting holds on every task measured.

    The reference is the task's best success at the most steps measured (10: "within 2 points of
    DDIM-10 or better", the issue's floor), not the best at any step count: with one seed, 100 episodes
    carry about 5 points of binomial error, and a 5-step cell 3 points above the 10-step one
    (transfer cube 93 vs 92%) would otherwise rule out a setting the paired test cannot tell apart."""
    tasks = sorted({r["task"] for r in table})
    most = max(r["steps"] for r in table)
    best = {t: max(r["success_rate"] for r in table if r["task"] == t and r["steps"] == most) for t in tasks}
    settings = sorted({(r["head"], r["steps"]) for r in table}, key=lambda hs: hs[1])
    ok = []
    for head, steps in settings:
        cells = {r["task"]: r["success_rate"] for r in table if (r["head"], r["steps"]) == (head, steps)}
        if set(cells) == set(tasks) and all(cells[t] >= best[t] - 0.02 - 1e-9 for t in tasks):
            ok.append((steps, -sum(cells.values()) / len(cells), head))
    if not ok:
        return None
    steps, neg_mean, head = min(ok)
    return {"head": head, "steps": steps, "mean_success": -neg_mean, "tasks": tasks}


def write_report(args, table: list[dict]) -> None:
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    lines = [
        "| task | head | " + " | ".join(f"{k} step{'s' if k > 1 else ''}" for k in args.steps_list) + " |",
        "|---|---" + "|---" * len(args.steps_list) + "|",
    ]
    shown = args.heads + [f"{h}-distilled" for h in args.heads if any(r["head"] == f"{h}-distilled" for r in table)]
    for task in args.tasks:
        for head in shown:
            cells = []
            for k in args.steps_list:
                r = [x for x in table if (x["task"], x["head"], x["steps"]) == (task, head, k)]
                cells.append(f"{100 * r[0]['success_rate']:.0f}% ({r[0]['ms_per_decision']:.1f} ms)" if r else "-")
            lines.append(f"| {task} | {head} | " + " | ".join(cells) + " |")
    report = Path(args.report)
    report.parent.mkdir(parents=True, exist_ok=True)
    choice = pick_default(table)
    lines += ["", f"default by the 2-point rule: {choice}"]
    report.with_suffix(".json").write_text(
        json.dumps({"commit": commit, "rows": table, "default": choice}, indent=1) + "\n"
    )
    report.with_suffix(".table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="outputs/sampling")
    ap.add_argument("--tasks", default="push_box,lift_ball,aloha_transfer_cube,aloha_insertion")
    ap.add_argument("--heads", default="ddpm,flow")
    ap.add_argument("--steps-list", default="1,2,5,10")
    ap.add_argument("--policy", default="kstar")
    ap.add_argument("--config", default="lowdim")
    ap.add_argument("--train-steps", type=int, default=3000)
    ap.add_argument("--checkpoint-every", type=int, default=1000)
    ap.add_argument("--validate", type=int, default=10)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--ik-seed", default="current", choices=("current", "predicted"))
    ap.add_argument("--report", default="docs/results/sampling", help="writes REPORT.json and REPORT.table.md")
    ap.add_argument("--students", default="outputs/distill", help="distilled students: STUDENTS/HEAD/TASK")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="config fields for every cell, as kstar benchmark --set (recorded in each row)",
    )
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args()
    args.tasks = [t for t in args.tasks.split(",") if t]
    args.heads = [h for h in args.heads.split(",") if h]
    args.steps_list = [int(k) for k in args.steps_list.split(",") if k]
    args.overrides = parse_overrides(args.set)
    if not args.report_only:
        for task in args.tasks:
            for head in args.heads:
                out = head_dir(args, head)
                for k in args.steps_list:
                    run_benchmark(plan_for(args, task, head, k), out, progress=False)
                    write_report(args, rows(args))
    write_report(args, rows(args))


if __name__ == "__main__":
    main()
