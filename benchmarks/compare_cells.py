"""Two evaluations of the same episodes, side by side: what the prose of ``docs/results/claims.md`` quotes.

A cell of the tables is evaluated on 100 episodes from seed 100000, every cell on the same ones, so any two
cells (two policies, two training seeds, 20 against 100 demonstrations, two checkpoints of one run) can be
compared episode by episode. For each of the two this prints the success rate with its 95% Wilson
interval, the rate of every phase of the task (issue 9), decisions per episode, the share of decisions
whose IK failed and how many failed episodes had an IK failure or ran every decision; then, on the episodes
both ran, how many only the first solved, how many only the second, and the two-sided sign test
(:func:`kstar.stats.sign_test`).

    python benchmarks/tables.py restore  # the archived cells of the tables as folders in outputs/tables
    python benchmarks/compare_cells.py outputs/tables/panda20/runs/pick_laptop/kstar/d20_s1 \\
        outputs/tables/panda100/runs/pick_laptop/kstar/d100_s1 [--ik-seed current] [--json]

A cell is a run folder (its ``eval_*_ik<SEED>.json``) or an evaluation file itself.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from kstar.benchmark import paired_comparison
from kstar.stats import wilson_interval


class CellError(ValueError):
    """A cell that cannot be compared; the message says what to pass instead."""


def eval_file(cell: Path, ik_seed: str = "current") -> Path:
    """The evaluation file of ``cell``: the file itself, or the run folder's one ``eval_*_ik{ik_seed}.json``."""
    if cell.is_file():
        return cell
    if not cell.is_dir():
        raise CellError(f"{cell} does not exist: pass a run folder of the tables or an eval_*.json file")
    found = sorted(cell.glob(f"eval_*_ik{ik_seed}.json"))
    if len(found) != 1:
        what = "no" if not found else f"{len(found)}"
        raise CellError(f"{cell} has {what} eval_*_ik{ik_seed}.json files: pass the evaluation file itself")
    return found[0]


def summary(path: Path) -> dict:
    """One evaluation: its rate and interval, phases, decisions, IK failures, and its outcome per episode."""
    try:
        ev = json.loads(path.read_text())
        episodes = ev["per_episode"]
        outcomes = {int(e["seed"]): bool(e["success"]) for e in episodes}
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise CellError(f"{path} is not an evaluation written by `kstar eval` ({e}): evaluate the cell again") from e
    if not outcomes:
        raise CellError(f"{path} has no episodes: evaluate the cell again")
    failed = [e for e in episodes if not e["success"]]
    solved = sum(outcomes.values())
    return {
        "file": str(path), "episodes": len(outcomes), "success_rate": solved / len(outcomes),
        "ci95": list(wilson_interval(solved, len(outcomes))), "phase_rates": ev.get("phase_rates", {}),
        "decisions_per_episode": ev.get("decisions_per_episode"), "ik_failure_rate": ev.get("ik_failure_rate"),
        "failed": len(failed), "failed_with_ik_failures": sum(e.get("ik_failures", 0) > 0 for e in failed),
        "failed_running_every_decision": sum(e.get("decisions") == ev.get("max_decisions") for e in failed),
        "outcomes": outcomes,
    }  # fmt: skip


def compare(a: dict, b: dict) -> dict:
    """``a`` against ``b`` (two :func:`summary`) on the episodes both ran: only ``a`` solved, only ``b``, the sign
    test (:func:`kstar.benchmark.paired_comparison`). Refuses two evaluations that share no episode (different
    seeds: nothing to pair)."""
    rows = [
        {"task": "", "demos": 0, "policy": name, "seed": 0, "outcomes": s["outcomes"]}
        for name, s in (("a", a), ("b", b))
    ]
    found = paired_comparison(rows, "", 0, "a", "b")
    if found is None:
        raise CellError(f"{a['file']} and {b['file']} share no episode seed: evaluate both from the same --seed")
    return {k: found[k] for k in ("pairs", "only_a", "only_b", "p_value")}


def _lines(name: str, s: dict) -> list[str]:
    lo, hi = s["ci95"]
    phases = ", ".join(f"{k} {100 * v:.0f}" for k, v in s["phase_rates"].items())
    ik = "-" if s["ik_failure_rate"] is None else f"{100 * s['ik_failure_rate']:.1f}%"
    return [
        f"{name}: {s['file']}",
        f"  success {100 * s['success_rate']:.0f}% [{100 * lo:.0f}, {100 * hi:.0f}] over {s['episodes']} episodes;"
        f" phases (%): {phases or '-'}",
        f"  decisions per episode {s['decisions_per_episode']}; IK failures {ik} of decisions; of its {s['failed']}"
        f" failures {s['failed_with_ik_failures']} had an IK failure and {s['failed_running_every_decision']} ran"
        " every decision",
    ]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("a", type=Path, help="the first cell: a run folder or its eval_*.json")
    ap.add_argument("b", type=Path, help="the second cell, evaluated on the same episodes")
    ap.add_argument("--ik-seed", default="current", choices=("current", "predicted"), help="which evaluation of a run")
    ap.add_argument("--json", action="store_true", help="print JSON (without the per-episode outcomes)")
    args = ap.parse_args(argv)
    try:
        a, b = (summary(eval_file(c, args.ik_seed)) for c in (args.a, args.b))
        paired = compare(a, b)
    except CellError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.json:
        slim = [{k: v for k, v in s.items() if k != "outcomes"} for s in (a, b)]
        print(json.dumps({"a": slim[0], "b": slim[1], "paired": paired}, indent=1))
        return 0
    print("\n".join(_lines("a", a) + _lines("b", b)))
    print(f"same episodes: {paired['pairs']}; only a {paired['only_a']}, only b {paired['only_b']}, "
          f"p = {paired['p_value']:.2g} (two-sided sign test)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
