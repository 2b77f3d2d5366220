"""Joint-limit margins: how near each policy's arms come to their joint limits, and how near the expert's do.

Every evaluation records, per episode, the smallest distance of any joint from its limit over the whole
episode (``min_joint_margin``, in rad; negative when a joint is past its limit, which MuJoCo's soft joint
limits allow a little under a target at or beyond one). This script gathers the figures of the archived
cells of issue 17's tables per table, task and policy (the worst episode of every seed, and each seed's mean
over episodes); splits each policy's episodes into those that pressed a joint past its limit (:data:`PAST`)
and the others, with their success and arm-arm contacts; and measures the same margin on the demonstrations
the cells were trained on, with the joint that comes nearest its limit: a policy that copies an expert which
drives a wrist to its stop sits there too.

    python benchmarks/tables.py restore  # the archived cells as folders in outputs/tables
    python benchmarks/joint_margins.py [--cells outputs/tables] [--data outputs/tables] [--json]

The demonstration stores are read from ``DATA/*/data/TASK_*`` (one a task) where the machine still has them
(``outputs/`` does not always outlive a session); a task without one is reported from its cells only.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from collections.abc import Iterator
from math import comb
from pathlib import Path

import numpy as np

from kstar.data.store import EpisodeStore
from kstar.robots import load_robot
from kstar.robots.limits import joint_limit_margins


def evaluations(cells: Path) -> Iterator[tuple[tuple[str, str, str], dict]]:
    """``((table, task, policy), evaluation)`` for every cell's evaluation with the IK seeded by the current
    joints (``TABLE/runs/TASK/POLICY/dD_sS``), seed by seed."""
    for path in sorted(cells.glob("*/runs/*/*/d*_s*/eval_*_ikcurrent.json")):
        table, _, task, policy = path.relative_to(cells).parts[:4]
        yield (table, task, policy), json.loads(path.read_text())


Evaluations = list[tuple[tuple[str, str, str], dict]]


def cell_margins(evs: Evaluations) -> dict[tuple[str, str, str], list[tuple[float, float]]]:
    """``(table, task, policy)`` -> ``(worst episode's margin, mean of the episodes' margins)`` per seed, from
    :func:`evaluations`."""
    found: dict[tuple[str, str, str], list[tuple[float, float]]] = defaultdict(list)
    for key, ev in evs:
        found[key].append((ev["min_joint_margin"], ev["mean_min_joint_margin"]))
    return dict(found)


#: an episode whose smallest margin is below this (rad) pressed a joint past its limit: beyond the fraction of a
#: milliradian by which the expert's own demonstrations sit on a stop (handover, push, pick; the table below)
PAST = -0.001


def fisher_exact(a: int, b: int, c: int, d: int) -> float:
    """Two-sided Fisher exact test of the 2x2 table ``[[a, b], [c, d]]`` (the tables with the margins kept that
    are at most as probable as the one observed)."""
    row, col, n = a + b, a + c, a + b + c + d

    def prob(x: int) -> float:
        return comb(col, x) * comb(n - col, row - x) / comb(n, row)

    observed = prob(a)
    return min(
        1.0, sum(p for x in range(max(0, row + col - n), min(row, col) + 1) if (p := prob(x)) <= observed * (1 + 1e-9))
    )


def past_limit(evs: Evaluations) -> dict[tuple[str, str, str], dict[str, int | float]]:
    """``(table, task, policy)`` -> (from :func:`evaluations`) the episodes (of every seed) that pressed a joint
    past its limit (:data:`PAST`), how many of them succeeded and how many had an arm-arm contact, the same for
    the other episodes, and the Fisher test of the difference in success; only the policies with such an episode."""
    counts: dict[tuple[str, str, str], list[int]] = defaultdict(lambda: [0] * 6)
    for key, ev in evs:
        for ep in ev["per_episode"]:
            i, found = (0 if ep["min_joint_margin"] < PAST else 3), counts[key]
            found[i] += 1
            found[i + 1] += int(ep["success"])
            found[i + 2] += int(ep["arm_contact_steps"] > 0)
    return {
        key: {
            "past": n, "past_success": k, "past_contact": c, "rest": m, "rest_success": j, "rest_contact": d,
            "p_value": fisher_exact(k, n - k, j, m - j),
        }
        for key, (n, k, c, m, j, d) in sorted(counts.items())
        if n
    }  # fmt: skip


def demo_margins(store: Path) -> dict | None:
    """Each demonstration's smallest joint-limit margin over its steps: the worst, the mean, and the joint
    that comes nearest its limit in most demonstrations (None for a store with no complete episode)."""
    s = EpisodeStore.open(store)
    episodes = [s.read(name, cameras=False) for name in s.episode_names()]
    if not episodes:
        return None
    robot = load_robot(episodes[0].robot)
    lo, hi = np.asarray(robot.lower), np.asarray(robot.upper)
    per_joint = np.array([joint_limit_margins(e.steps["joint_positions"], lo, hi).min(0) for e in episodes])
    nearest = np.bincount(per_joint.argmin(1), minlength=len(lo))
    return {
        "demos": len(episodes),
        "worst": float(per_joint.min()),
        "mean": float(per_joint.min(1).mean()),
        "joint": robot.joint_names[int(nearest.argmax())],
        "demos_nearest_there": int(nearest.max()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cells", type=Path, default=Path("outputs/tables"))
    ap.add_argument("--data", type=Path, default=Path("outputs/tables"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    evs = list(evaluations(args.cells))  # each evaluation file read once, for both tables
    cells, past = cell_margins(evs), past_limit(evs)
    demos = {}
    for task in sorted({k for _, k, _ in cells}):  # one store a task: panda20's cells train on its first 20
        stores = sorted(args.data.glob(f"*/data/{task}_*"))
        if stores and (found := demo_margins(stores[0])) is not None:
            demos[task] = found
    if args.json:
        out = {"/".join(k): [{"worst": w, "mean": m} for w, m in v] for k, v in cells.items()}
        print(json.dumps({"cells": out, "past_limit": {"/".join(k): v for k, v in past.items()}, "demos": demos}))
        return
    print("| table | task | policy | seeds | worst episode (rad) | mean over episodes, seed by seed (rad) |")
    print("|---|---|---|---|---|---|")
    for (table, task, policy), v in sorted(cells.items()):
        means = ", ".join(f"{m:.4f}" for _, m in v)
        print(f"| {table} | {task} | {policy} | {len(v)} | {min(w for w, _ in v):.4f} | {means} |")
    print(f"\n| table | task | policy | episodes past a limit (margin < {PAST} rad) | they succeed | with arm-arm "
          "contact | the others | they succeed | with contact | p (Fisher, success) |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    for (table, task, policy), c in past.items():
        cols = [c["past"], *(f"{100 * c[f'past_{k}'] / c['past']:.0f}%" for k in ("success", "contact")), c["rest"]]
        cols += [f"{100 * c[f'rest_{k}'] / c['rest']:.0f}%" if c["rest"] else "-" for k in ("success", "contact")]
        print(f"| {table} | {task} | {policy} | " + " | ".join(map(str, cols)) + f" | {c['p_value']:.2g} |")
    print("\n| task | demonstrations | worst (rad) | mean (rad) | nearest joint (in how many demos) |")
    print("|---|---|---|---|---|")
    for name, d in demos.items():
        print(f"| {name} | {d['demos']} | {d['worst']:.4f} | {d['mean']:.4f} | {d['joint']} "
              f"({d['demos_nearest_there']}) |")  # fmt: skip


if __name__ == "__main__":
    main()
