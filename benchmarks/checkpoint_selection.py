"""Which checkpoint the validation chose, and what the others score on the evaluation episodes.

A cell of ``kstar benchmark --validate 10`` exports, of its four checkpoints (steps 500 ... 2000), the one with
the highest success on 10 validation episodes (seed 50000; ties: fewer decisions per episode, then the later
step: :class:`kstar.evaluate.Validator`). Ten episodes carry about +/-30 points of binomial error, so the
choice is partly chance. This script lists, for every cell under the given roots, the validation record of
each checkpoint, the step chosen, and the evaluation success (100 episodes from seed 100000, the tables'
protocol) of the chosen checkpoint and of any other checkpoint evaluated since with

    kstar eval --checkpoint RUN/checkpoints/step_0002000 --task T --episodes 100 --ik-seed current

(which writes ``RUN/checkpoints/step_N/eval_*.json``; the tables never read those). Where both are there,
the two checkpoints are compared on the same episodes (only one solved, sign test).

    python benchmarks/checkpoint_selection.py outputs/tables docs/results/checkpoint_selection/cells [--json]

``--pending`` prints instead the ``kstar eval`` command of every cell that chose an earlier checkpoint, still has
its last checkpoint's weights under a root, and has no evaluation of it yet: run those before the weights go.

A root is searched for ``runs/TASK/POLICY/dD_sS`` cells; the same cell under two roots (the machine's run and
the committed copy of its extra evaluations) is merged.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from kstar.stats import sign_test, wilson_interval

EVAL = "eval_{task}_seed100000_n100_ikcurrent.json"  # what `kstar eval` writes for PROTOCOL
PROTOCOL = "--episodes 100 --seed 100000 --ik-seed current"  # the tables' evaluation


def _outcomes(path: Path) -> dict[int, bool] | None:
    if not path.exists():
        return None
    return {int(e["seed"]): bool(e["success"]) for e in json.loads(path.read_text())["per_episode"]}


def cells(roots: list[Path]) -> dict[str, dict]:
    """``TASK/POLICY/dD_sS`` -> its validation records, the chosen and last steps, and the evaluation outcomes
    of each checkpoint found (``{step: {episode seed: success}}``), merged over ``roots``."""
    found: dict[str, dict] = {}
    for root in roots:
        for run in sorted(root.glob("**/runs/*/*/d*_s*")):
            task, policy, name = run.parts[-3:]
            cell = found.setdefault(f"{task}/{policy}/{name}", {"task": task, "evals": {}})
            if (run / "run.json").exists():
                cell["chosen"] = json.loads((run / "run.json").read_text()).get("step")
                outcomes = _outcomes(run / EVAL.format(task=task))
                if outcomes is not None and cell["chosen"] is not None:
                    cell["evals"][cell["chosen"]] = outcomes
            if (run / "validation.jsonl").exists():
                lines = (run / "validation.jsonl").read_text().splitlines()
                cell["validation"] = {r["step"]: r for r in map(json.loads, filter(None, lines))}
            for step_dir in sorted(run.glob("checkpoints/step_*")):
                step = int(step_dir.name.removeprefix("step_"))
                if (step_dir / "model.safetensors").exists():
                    cell.setdefault("weights", {})[step] = step_dir
                outcomes = _outcomes(step_dir / EVAL.format(task=task))
                if outcomes is not None:
                    cell["evals"][step] = outcomes
    return {name: c for name, c in found.items() if "validation" in c and c.get("chosen") is not None}


def summarise(name: str, cell: dict) -> dict:
    """One cell: validation success and decisions per checkpoint, the chosen and the last step, the evaluation
    success with its Wilson interval per evaluated step, and the last against the chosen on the same episodes."""
    last = max(cell["validation"])
    evals = {}
    for step, out in sorted(cell["evals"].items()):
        wins = sum(out.values())
        evals[step] = {"success": wins / len(out), "interval": wilson_interval(wins, len(out)), "episodes": len(out)}
    row = {
        "cell": name,
        "validation": {
            s: [r["success_rate"], r["decisions_per_episode"]] for s, r in sorted(cell["validation"].items())
        },
        "chosen": cell["chosen"],
        "last": last,
        "evaluated": evals,
    }
    chosen, final = cell["evals"].get(cell["chosen"]), cell["evals"].get(last)
    if cell["chosen"] != last and chosen is not None and final is not None:
        common = chosen.keys() & final.keys()
        only_last = sum(final[e] and not chosen[e] for e in common)
        only_chosen = sum(chosen[e] and not final[e] for e in common)
        row["last_vs_chosen"] = {"only_last": only_last, "only_chosen": only_chosen,
                                 "p_value": sign_test(only_last, only_chosen)}  # fmt: skip
    return row


def pending(found: dict[str, dict]) -> list[str]:
    """The ``kstar eval`` commands (the tables' protocol) for the last checkpoints still to evaluate: cells that
    chose an earlier step, whose last step's weights are on disk and whose last step has no evaluation."""
    commands = []
    for cell in found.values():
        last = max(cell["validation"])
        step_dir = cell.get("weights", {}).get(last)
        if cell["chosen"] != last and last not in cell["evals"] and step_dir is not None:
            commands.append(f"kstar eval --checkpoint {step_dir} --task {cell['task']} {PROTOCOL}")
    return commands


def _rate(evaluated: dict, step: int) -> str:
    if step not in evaluated:
        return "-"
    lo, hi = evaluated[step]["interval"]
    return f"{100 * evaluated[step]['success']:.0f} [{100 * lo:.0f}, {100 * hi:.0f}]"


def markdown(rows: list[dict]) -> str:
    earlier = [r for r in rows if r["chosen"] != r["last"]]
    lines = [
        f"{len(earlier)} of {len(rows)} cells chose a checkpoint before the last.",
        "",
        "| cell | validation success (decisions) at 500 / 1000 / 1500 / 2000 | chosen | evaluation: chosen | "
        "evaluation: last | only last / only chosen |",
        "|---|---|---|---|---|---|",
    ]
    for r in earlier:
        val = " / ".join(f"{100 * s:.0f} ({d:.1f})" for s, d in r["validation"].values())
        ev = r["evaluated"]

        cmp = r.get("last_vs_chosen")
        paired = f"{cmp['only_last']} / {cmp['only_chosen']}, p = {cmp['p_value']:.2g}" if cmp else "-"
        lines.append(
            f"| {r['cell']} | {val} | {r['chosen']} | {_rate(ev, r['chosen'])} | {_rate(ev, r['last'])} | {paired} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("roots", nargs="+", type=Path, help="folders holding runs/TASK/POLICY/dD_sS cells")
    parser.add_argument("--json", action="store_true", help="one JSON object per cell, then a summary line")
    parser.add_argument(
        "--pending", action="store_true", help="print the kstar eval commands of last checkpoints still to evaluate"
    )
    args = parser.parse_args(argv)
    missing = [str(r) for r in args.roots if not r.is_dir()]
    if missing:
        parser.error(f"no such folder: {', '.join(missing)}")
    found = cells(args.roots)
    if args.pending:
        none = "nothing to evaluate: no cell with an earlier choice has its last weights here"
        print("\n".join(pending(found)) or none)
        return
    rows = [summarise(name, cell) for name, cell in sorted(found.items())]
    if not rows:
        parser.error("no validated cells (runs/TASK/POLICY/dD_sS with run.json and validation.jsonl) under the roots")
    if args.json:
        for row in rows:
            print(json.dumps(row))
        print(json.dumps({"cells": len(rows), "chose_earlier": sum(r["chosen"] != r["last"] for r in rows)}))
    else:
        print(markdown(rows))


if __name__ == "__main__":
    main()
