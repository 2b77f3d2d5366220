"""Which episodes fail: hard scenes, or chance? Over the cells of one task evaluated on the same episodes.

Every cell of a ``kstar benchmark`` report (a policy at a training seed) is evaluated on the same evaluation
episodes, so two cells can be asked whether they fail the *same* episodes more often than chance. If some
scenes are hard for every policy and seed, failures pile up on them and the paired comparisons of the
tables are carried by a few scenes; if the failures fall independently, what fails an episode is the run
(its training seed, its samples), not the scene.

For one task the statistic is the number of failures shared by two cells, summed over every pair of cells.
Under independence (each cell's failures spread over the episodes at random, its failure count kept) its
expectation is ``sum_{i<j} f_i f_j / N``. A cell that never fails, or fails every episode, says nothing about
which scenes are hard (with every episode failed it shares exactly the expected number with every other cell,
and would only pull the ratio towards 1), so it is left out and named. The p-value is that of a permutation
test: each cell's outcomes are shuffled on their own, ``permutations`` times, with a fixed seed. A ratio of
observed to expected well above 1 says that scenes matter, and the episodes most cells fail are then the
scenes to look at first (``kstar eval --seed S --episodes 1 --video``).

    python benchmarks/failure_overlap.py outputs/tables/panda100/report.json [--json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def _shared(fails: np.ndarray) -> np.ndarray:
    """Failures shared by two cells, summed over every pair of rows (cells); ``fails`` ``[..., cells, N]``."""
    per_episode = fails.sum(axis=-2)
    return ((per_episode**2).sum(axis=-1) - per_episode.sum(axis=-1)) // 2


def overlap(outcomes: dict[str, dict[str, bool]], permutations: int = 10000, seed: int = 0) -> dict | None:
    """``outcomes``: cell name -> {episode seed: success}. The shared failures of every pair of cells on their
    common episodes, the expectation under independence, the permutation p-value, and the five episodes most
    cells failed (by at least two) with how many; None with fewer than two cells that fail some episodes and
    solve others (the cells left out, solving or failing every episode, are listed under ``left_out``)."""
    cells = {name: out for name, out in outcomes.items() if any(out.values()) and not all(out.values())}
    left_out = {
        name: sum(not v for v in out.values()) for name, out in outcomes.items() if out and not any(out.values())
    }
    if len(cells) < 2:
        return None
    episodes = sorted(set.intersection(*(set(out) for out in cells.values())), key=int)
    fails = np.array([[not out[ep] for ep in episodes] for out in cells.values()], dtype=np.int64)
    n = len(episodes)
    counts = fails.sum(axis=1)
    observed = int(_shared(fails))
    per_episode = fails.sum(axis=0)
    expected = float((counts.sum() ** 2 - (counts**2).sum()) / 2 / n)
    rng = np.random.default_rng(seed)
    order = np.argsort(rng.random((permutations, *fails.shape)), axis=-1)  # an independent shuffle per cell
    null = _shared(np.take_along_axis(np.broadcast_to(fails, order.shape), order, axis=-1))
    return {
        "cells": list(cells),
        "episodes": n,
        "failures": dict(zip(cells, counts.tolist(), strict=True)),
        "left_out": left_out,  # failing every episode (cells that never fail are not listed)
        "shared": observed,
        "expected": round(expected, 1),
        "ratio": round(observed / expected, 2) if expected else None,
        "p_value": float((1 + (null >= observed).sum()) / (1 + permutations)),
        "most_failed": {
            episodes[e]: int(per_episode[e]) for e in np.argsort(-per_episode, kind="stable")[:5] if per_episode[e] > 1
        },
    }


def by_task(rows: list[dict], permutations: int = 10000) -> dict[str, dict]:
    """:func:`overlap` for every task (and demo count) of a benchmark report's ``cells``, each cell named
    ``policy/sSEED``."""
    found: dict[str, dict] = {}
    for key in sorted({(r["task"], r["demos"]) for r in rows}, key=lambda k: (k[1], k[0])):
        cells = {f"{r['policy']}/s{r['seed']}": r["outcomes"] for r in rows if (r["task"], r["demos"]) == key}
        if (result := overlap(cells, permutations)) is not None:
            found[f"{key[0]}, {key[1]} demos"] = result
    return found


def table(found: dict[str, dict], names: dict[str, str] | None = None) -> list[str]:
    """Markdown rows: per task the cells, the shared failures against independence, the p-value and the
    five episodes most cells fail."""
    names = names or {}
    lines = [
        "| task | cells (failures) | shared failures | expected if independent | ratio | p (permutation) "
        "| the episodes most cells fail |",
        "|---|---|---|---|---|---|---|",
    ]
    for task, r in found.items():
        cells = ", ".join(
            f"{names.get(c.split('/')[0], c.split('/')[0])} {c.split('/')[1]} ({f})" for c, f in r["failures"].items()
        )
        if left := r.get("left_out"):
            cells += "; left out, failing every episode: " + ", ".join(
                f"{names.get(c.split('/')[0], c.split('/')[0])} {c.split('/')[1]} ({f})" for c, f in left.items()
            )
        k = len(r["failures"])
        listed = ", ".join(f"{ep} ({c} of {k})" for ep, c in r["most_failed"].items()) or "-"
        ratio = "-" if r["ratio"] is None else f"{r['ratio']:.2f}"
        pval = "< 0.001" if r["p_value"] < 0.001 else f"{r['p_value']:.2g}"
        lines.append(f"| {task} | {cells} | {r['shared']} | {r['expected']} | {ratio} | {pval} | {listed} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("report", type=Path, help="a `kstar benchmark` report.json (its cells carry per-episode outcomes)")
    ap.add_argument("--permutations", type=int, default=10000)
    ap.add_argument("--json", action="store_true", help="one JSON object instead of the markdown table")
    args = ap.parse_args()
    try:
        rows = json.loads(args.report.read_text())["cells"]
    except (OSError, ValueError, KeyError) as exc:
        raise SystemExit(
            f"error: {args.report} is not a kstar benchmark report.json ({exc}); give OUT/report.json"
        ) from None
    found = by_task(rows, args.permutations)
    print(json.dumps(found) if args.json else "\n".join(table(found)))


if __name__ == "__main__":
    main()
