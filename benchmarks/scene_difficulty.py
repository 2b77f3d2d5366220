"""Which scenes are hard, and is it a matter of coverage? Failures per evaluation scene against the scene.

For one task of a ``kstar benchmark`` report, every evaluation scene gets its number of failures over the
report's cells (policies x training seeds, the same episodes; ``--cells`` keeps some, e.g. one cell's
``kstar/s2``). Each scene, and each training demonstration's scene (the seeds of the store the cells trained
on), is described by the initial pose of every object the task samples: x, y and yaw per object, and where
the task places its whole layout in a task frame (push_box, pick_laptop) that frame's shift and yaw first
(``frame.x``, ``frame.y``, ``frame.yaw``; m and rad, the table's axes). Features the task never varies are
dropped. Three questions:

- **the workspace**: does the failure count rise with one feature (Spearman's rho per feature)?
- **coverage**: does it rise with the distance from the scene to its nearest training scene (features
  standardised by the training scenes)? If it does, more demonstrations of the same distribution should fill
  the gaps; if it does not, the hard scenes are hard within the distribution.
- **the failures' range**: per feature, the range the failing scenes span, and how many evaluation scenes
  (failing or not) and training scenes lie in it. A failure confined to one edge of a feature that the
  demonstrations cover there too is not a gap in the data.

p-values come from a permutation test of the failure counts (fixed seed), one per feature: with several
features, read them with that many tests in mind. Resets only (no rendering, no policy): seconds per task.

    python benchmarks/scene_difficulty.py docs/results/tables/panda100/report.json --task handover_item_easy \
        --store outputs/tables/panda100/data/handover_item_easy_rgbd96 [--json]
    python benchmarks/scene_difficulty.py docs/results/tables/aloha/report.json --task aloha_insertion \
        --train-seeds 0-49
    python benchmarks/scene_difficulty.py docs/results/tables/panda100/report.json --task push_box \
        --cells kstar/s2 --train-seeds 0-99       # one cell: which scenes its failures share
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from kstar.data.store import EpisodeStore
from kstar.exceptions import KStarError
from kstar.sim.tasks import make_env


def _ranks(x: np.ndarray) -> np.ndarray:
    """Ranks with ties averaged (as Spearman's rho needs)."""
    order = np.argsort(x, kind="stable")
    ranks = np.empty(len(x))
    ranks[order] = np.arange(len(x), dtype=float)
    for value in np.unique(x):
        tied = x == value
        ranks[tied] = ranks[tied].mean()
    return ranks


def spearman(x: np.ndarray, y: np.ndarray, permutations: int = 10000, seed: int = 0) -> tuple[float, float]:
    """Spearman's rho of ``x`` and ``y`` and its two-sided permutation p-value (``y`` shuffled)."""
    rx, ry = _ranks(np.asarray(x, float)), _ranks(np.asarray(y, float))
    rx, ry = rx - rx.mean(), ry - ry.mean()
    norm = np.sqrt((rx**2).sum() * (ry**2).sum())
    if norm == 0:
        return float("nan"), float("nan")
    rho = float((rx * ry).sum() / norm)
    rng = np.random.default_rng(seed)
    null = np.array([(rx * rng.permutation(ry)).sum() for _ in range(permutations)]) / norm
    return rho, float((1 + (np.abs(null) >= abs(rho) - 1e-12).sum()) / (1 + permutations))


def scene_features(task: str, seeds: list[int]) -> tuple[list[str], np.ndarray]:
    """Per seed the task frame's x, y and yaw where the task has one, then the x, y and yaw of every object of
    ``task`` after its reset; the names of the features."""
    env = make_env(task, seed=seeds[0], image_size=32)
    rows = []
    for seed in seeds:
        env.reset(seed)
        frame = getattr(env, "frame", None)  # the task frame, where the task places its layout in one
        feats = [] if frame is None else [frame.shift[0], frame.shift[1], frame.yaw]
        for pose in (env.object_poses()[n] for n in env.object_names):
            w, x, y, z = pose[3:7]
            feats += [pose[0], pose[1], np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))]
        rows.append(feats)
    names = [f"{n}.{axis}" for n in env.object_names for axis in ("x", "y", "yaw")]
    if getattr(env, "frame", None) is not None:
        names = ["frame.x", "frame.y", "frame.yaw", *names]
    return names, np.array(rows)


def _in_range(vals: np.ndarray, lost: np.ndarray) -> np.ndarray:
    return (vals >= lost.min() - 1e-12) & (vals <= lost.max() + 1e-12)


def difficulty(
    report: dict, task: str, train_seeds: list[int], permutations: int = 10000, cells: list[str] | None = None
) -> dict:
    """The failures per evaluation scene of ``task`` in ``report`` (of its ``cells``, ``policy/sSEED``, when
    given) against its scene features, its distance to the nearest training scene, and each feature's range
    of failing scenes (module docstring)."""
    found = [r for r in report["cells"] if r["task"] == task]
    if not found:
        raise KStarError(f"the report has no cell of {task!r}; tasks: {sorted({r['task'] for r in report['cells']})}")
    labels = {f"{c['policy']}/s{c['seed']}": c for c in found}
    if cells is not None:
        missing = [c for c in cells if c not in labels]
        if missing:
            raise KStarError(f"the report has no {task} cell {', '.join(missing)}; its cells: {', '.join(labels)}")
        found = [labels[c] for c in cells]
    cells = found
    episodes = sorted(set.intersection(*(set(c["outcomes"]) for c in cells)), key=int)
    fails = np.array([sum(not c["outcomes"][ep] for c in cells) for ep in episodes])
    names, scenes = scene_features(task, [int(ep) for ep in episodes] + list(train_seeds))  # one environment
    evals, train = scenes[: len(episodes)], scenes[len(episodes) :]
    varied = train.std(axis=0) > 1e-6
    names, evals, train = [n for n, v in zip(names, varied, strict=True) if v], evals[:, varied], train[:, varied]
    z = lambda x: (x - train.mean(axis=0)) / train.std(axis=0)  # noqa: E731
    nearest = np.sqrt(((z(evals)[:, None, :] - z(train)[None, :, :]) ** 2).sum(-1)).min(axis=1)
    features = {}
    for i, name in enumerate(names):
        rho, p = spearman(evals[:, i], fails, permutations)
        features[name] = {"rho": round(rho, 3), "p_value": p, "eval_range": [round(float(v), 3) for v in
                          (evals[:, i].min(), evals[:, i].max())]}  # fmt: skip
        lost = evals[fails > 0, i]
        if len(lost):
            features[name]["failures_range"] = [round(float(v), 4) for v in (lost.min(), lost.max())]
            features[name]["in_failures_range"] = {
                "eval_scenes": int(_in_range(evals[:, i], lost).sum()),
                "failing_scenes": len(lost),
                "training_scenes": int(_in_range(train[:, i], lost).sum()),
            }
    rho, p = spearman(nearest, fails, permutations)
    hardest = np.argsort(-fails, kind="stable")[:5]
    return {
        "task": task,
        "cells": [f"{c['policy']}/s{c['seed']}" for c in cells],
        "episodes": len(episodes),
        "training_scenes": len(train_seeds),
        "failures_per_scene": round(float(fails.mean()), 2),
        "features": features,
        "nearest_training_scene": {
            "rho": round(rho, 3),
            "p_value": p,
            "median_distance": round(float(np.median(nearest)), 2),
        },  # fmt: skip
        "hardest": [
            {
                "seed": int(episodes[i]),
                "failures": int(fails[i]),
                "nearest": round(float(nearest[i]), 2),
                **{n: round(float(evals[i, k]), 3) for k, n in enumerate(names)},
            }
            for i in hardest
        ],  # fmt: skip
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("report", type=Path, help="a `kstar benchmark` report.json (per-episode outcomes per cell)")
    ap.add_argument("--task", required=True)
    train = ap.add_mutually_exclusive_group(required=True)
    train.add_argument("--store", type=Path, help="the episode store the cells trained on (its seeds)")
    train.add_argument(
        "--train-seeds", help="A-B: the training scenes' seeds, where the store is not on this machine (an expert "
        "that never fails collects N demos from seeds 0 to N-1)",
    )  # fmt: skip
    ap.add_argument("--cells", help="comma-separated POLICY/sSEED: only these cells of the task (default: all)")
    ap.add_argument("--permutations", type=int, default=10000)
    ap.add_argument("--json", action="store_true", help="one JSON object on the last line")
    args = ap.parse_args()
    try:
        report = json.loads(args.report.read_text())
        if args.store is not None:
            seeds = EpisodeStore.open(args.store).seeds()
        else:
            first, last = (int(s) for s in args.train_seeds.split("-"))
            seeds = list(range(first, last + 1))
        cells = args.cells.split(",") if args.cells else None
        found = difficulty(report, args.task, seeds, args.permutations, cells)
    except (OSError, ValueError, KeyError) as exc:
        raise SystemExit(f"error: {exc}; give a benchmark report.json and the task's episode store") from None
    except KStarError as exc:
        raise SystemExit(f"error: {exc}") from None
    if args.json:
        print(json.dumps(found))
        return
    print(f"{args.task}: {found['failures_per_scene']} failures per scene over {len(found['cells'])} cells")
    for name, f in found["features"].items():
        print(f"  {name:14s} rho {f['rho']:+.3f}  p {f['p_value']:.3g}  range {f['eval_range']}", end="")
        if "in_failures_range" in f:
            n = f["in_failures_range"]
            print(f"  failures in {f['failures_range']}: {n['failing_scenes']} of the {n['eval_scenes']} scenes "
                  f"there ({n['training_scenes']} training scenes)", end="")  # fmt: skip
        print()
    nn = found["nearest_training_scene"]
    print(f"  nearest training scene: rho {nn['rho']:+.3f}  p {nn['p_value']:.3g}  median {nn['median_distance']}")
    for h in found["hardest"]:
        print(f"  seed {h['seed']}: {h['failures']} failures, nearest training scene {h['nearest']}")


if __name__ == "__main__":
    main()
