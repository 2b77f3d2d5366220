"""The pose executor's two IKs on the same checkpoints: damped least squares (``dls``) against mink's QP
with a collision-avoidance limit between the arms (``mink``), issue 58's before/after.

    python benchmarks/mink_executor.py RUN [RUN ...] [--episodes 100] [--seed 150000] [--out DIR]

For each run (a ``kstar train`` output; its task read from ``run.json``) both IKs evaluate the same
``--episodes`` development-band scenes (``kstar eval``'s results files in the run, reused when present);
``DIR/report.md`` and ``DIR/report.json`` get one row per run and IK: success, IK failures per decision,
blocked decisions per decision (targets reachable only through the other arm, which ``mink`` refuses),
episodes with an arm-arm contact. Resumable: a finished evaluation is read back, not rerun.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from kstar.evaluate import evaluate
from kstar.protocol import eval_file
from kstar.stats import wilson_interval


def _task(run: Path) -> str:
    info = json.loads((run / "run.json").read_text())
    tasks = info.get("tasks") or json.loads((run / "config.json").read_text())["tasks"]
    return tasks[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=150000)
    ap.add_argument("--ik-seed", default="predicted", choices=("predicted", "current"))
    ap.add_argument("--out", type=Path, default=Path("docs/results/mink_executor"))
    args = ap.parse_args()
    rows = []
    for run in args.runs:
        task = _task(run)
        for ik in ("dls", "mink"):
            path = eval_file(run, task, args.seed, args.episodes, None, args.ik_seed, ik=ik)
            if path.is_file():
                s = json.loads(path.read_text())
            else:
                s = evaluate(run, task, episodes=args.episodes, seed=args.seed, ik_seed=args.ik_seed, ik=ik)
            eps = s["per_episode"]
            decisions = max(sum(e["decisions"] for e in eps), 1)
            wins = sum(e["success"] for e in eps)
            lo, hi = wilson_interval(wins, len(eps))
            rows.append(
                {
                    "run": str(run),
                    "task": task,
                    "policy": s["policy"],
                    "ik": ik,
                    "episodes": len(eps),
                    "success": wins / len(eps),
                    "ci": [lo, hi],
                    "ik_failures_per_decision": sum(e["ik_failure_decisions"] for e in eps) / decisions,
                    "blocked_per_decision": sum(e.get("blocked_decisions", 0) for e in eps) / decisions,
                    "contact_episodes": sum(e["arm_contact_decisions"] > 0 for e in eps) / len(eps),
                    "commit": s.get("commit"),
                }
            )
            print(json.dumps(rows[-1]), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "report.json").write_text(json.dumps(rows, indent=1))
    lines = [
        "# The executor's IK: damped least squares against mink with a collision limit",
        "",
        f"`python benchmarks/mink_executor.py RUN ...` ({args.episodes} episodes from seed {args.seed}, the "
        f"development band, IK seeded `{args.ik_seed}`); the same checkpoints, the same scenes, only `--ik` differs.",
        "",
        "| task | policy | IK | success (95% CI) | IK failures / decision | blocked / decision | contact episodes |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['task']} | {r['policy']} | {r['ik']} | {r['success']:.0%} [{r['ci'][0]:.0%}, {r['ci'][1]:.0%}] | "
            f"{r['ik_failures_per_decision']:.3f} | {r['blocked_per_decision']:.3f} | {r['contact_episodes']:.0%} |"
        )
    (args.out / "report.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
