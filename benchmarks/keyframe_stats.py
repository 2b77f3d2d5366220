"""Keyframes per demo: PerAct2's heuristic against the merged variant, beside the expert's decisions.

    python benchmarks/keyframe_stats.py outputs/hard/data/*_lowdim --merge 0.01,0.02,0.04 [--json]

For each store: the mean (min-max) number of keyframes per demo found by :func:`keyframe_discovery`
(as stored) and after :func:`merge_close_keyframes` at each threshold (metres), and the number of
decisions the scripted expert made (``info["decisions"]``). The policy is evaluated with a budget of
25 decisions (RLBench2's), so a demo whose keyframes outnumber that cannot be imitated within it.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from kstar.data.keyframes import merge_close_keyframes
from kstar.data.store import EpisodeStore


def store_stats(path: str, merges: list[float]) -> dict:
    store = EpisodeStore.open(path)
    counts: dict[str, list[int]] = {"exact": [], "expert_decisions": []} | {f"merge_{m:g}": [] for m in merges}
    task = store.meta.get("task", path)
    for name in store.episode_names():
        ep = store.read(name, cameras=False)
        counts["exact"].append(len(ep.keyframes))
        counts["expert_decisions"].append(int(ep.info.get("decisions", 0)))
        for m in merges:
            keys = merge_close_keyframes(ep.keyframes, ep.steps["tool_poses"][..., :3], ep.steps["gripper_open"], m)
            counts[f"merge_{m:g}"].append(len(keys))
    summary = {k: {"mean": float(np.mean(v)), "min": int(min(v)), "max": int(max(v))} for k, v in counts.items()}
    return {"store": path, "task": task, "demos": len(counts["exact"]), **summary}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("stores", nargs="+")
    parser.add_argument("--merge", default="0.01,0.02,0.04", help="thresholds in metres, comma-separated")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    merges = [float(m) for m in args.merge.split(",") if m]
    rows = [store_stats(p, merges) for p in args.stores]
    if args.json:
        print(json.dumps(rows))
        return
    cols = ["exact", *[f"merge_{m:g}" for m in merges], "expert_decisions"]
    print("| task | demos | " + " | ".join(cols) + " |")
    print("|---|---|" + "---|" * len(cols))
    for r in rows:
        cells = [f"{r[c]['mean']:.1f} ({r[c]['min']}-{r[c]['max']})" for c in cols]
        print(f"| {r['task']} | {r['demos']} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
