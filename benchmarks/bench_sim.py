"""Simulator speed here: simulated seconds per wall second of an expert episode (no rendering), and
milliseconds per camera frame (RGB + depth) at a given size.

    python benchmarks/bench_sim.py [--tasks lift_ball,push_box] [--episodes 5] [--size 128] [--json]
"""

from __future__ import annotations

import argparse
import json
import time

from kstar.sim.expert import run_expert_episode
from kstar.sim.tasks import make_env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="push_box,lift_ball,handover_item_easy")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    out = {"size": args.size, "tasks": {}}
    for task in args.tasks.split(","):
        env = make_env(task)
        results = [run_expert_episode(env, 100000 + i) for i in range(args.episodes)]
        sim = sum(r.sim_seconds for r in results)
        wall = sum(r.wall_seconds for r in results)
        env.render(size=args.size)  # warm-up: renderer and textures
        start = time.perf_counter()
        repeats = 5
        for _ in range(repeats):
            frames = env.render(size=args.size)
        ms_per_frame = (time.perf_counter() - start) * 1e3 / (repeats * len(frames))
        out["tasks"][task] = {
            "sim_seconds_per_wall_second": sim / wall,
            "seconds_per_episode": wall / len(results),
            "success_rate": sum(r.success for r in results) / len(results),
            "ms_per_camera_frame": ms_per_frame,
        }
        env.close()
    if args.json:
        print(json.dumps(out))
    else:
        for task, r in out["tasks"].items():
            print(
                f"{task:>20}: {r['sim_seconds_per_wall_second']:.1f} sim s / wall s, {r['seconds_per_episode']:.2f} s "
                f"per expert episode, {r['ms_per_camera_frame']:.1f} ms per {args.size}px RGB-D frame"
            )


if __name__ == "__main__":
    main()
