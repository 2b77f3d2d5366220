"""Collection figures per task: keyframes per demo (vs TASKS.md), demos per minute per core at a given
image size with all six cameras (wall clock, and per CPU-minute of this process: a per-core figure that
stays honest when other jobs share the machine), store size per demo, and DataLoader samples per second.

    python benchmarks/collection.py [--tasks ...] [--demos 3] [--size 128] [--mesh-ratio R] [--json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from kstar.data.collect import collect
from kstar.data.dataset import DataSpec, KeyframeDataset
from kstar.data.spec import PERACT2_KEYFRAMES
from kstar.data.store import EpisodeStore
from kstar.robots import load_robot
from kstar.sim.cameras import CAMERA_NAMES

EXPECTED = {
    "push_box": "2 per arm",
    "lift_ball": "4",
    "handover_item_easy": "6-8",
    "pick_laptop": "5-7",
    "sweep_dustpan": "6-8",
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default=",".join(EXPECTED))
    parser.add_argument("--demos", type=int, default=3)
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--mesh-ratio", type=float, default=None, help="visual mesh ratio (default: kstar's)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    robot = load_robot("panda_pair")
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for task in args.tasks.split(","):
            out = Path(tmp) / task
            start, cpu0 = time.perf_counter(), time.process_time()
            kw = {} if args.mesh_ratio is None else {"visual_mesh_ratio": args.mesh_ratio}
            collect(task, args.demos, out, image_size=args.size, cameras=CAMERA_NAMES, **kw)
            seconds = time.perf_counter() - start
            cpu_seconds = time.process_time() - cpu0  # all threads of this process (llvmpipe renders in threads)
            store = EpisodeStore.open(out)
            eps = [store.read(n, cameras=False) for n in store.episode_names()]
            kf = [len(e.keyframes) for e in eps]
            spec = DataSpec(**PERACT2_KEYFRAMES, obs_mode="rgbd", cameras=CAMERA_NAMES, image_size=args.size)
            ds = KeyframeDataset(out, spec, robot)
            loader = torch.utils.data.DataLoader(ds, batch_size=16, shuffle=True, num_workers=2)
            t0, n = time.perf_counter(), 0
            for batch in loader:
                n += len(batch["state"])
            rows[task] = {
                "keyframes_per_demo": {"min": min(kf), "mean": float(np.mean(kf)), "max": max(kf)},
                "tasks_md": EXPECTED[task],
                "demos_per_minute_wall": 60 * args.demos / seconds,
                "demos_per_cpu_minute": 60 * args.demos / cpu_seconds,
                "camera_frames_per_demo": float(np.mean([len(e.frame_steps) for e in eps])),
                "mb_per_demo": store.nbytes() / 1e6 / args.demos,
                "dataloader_samples_per_second": n / (time.perf_counter() - t0),
            }
    if args.json:
        print(json.dumps({"size": args.size, "demos": args.demos, "tasks": rows}))
        return
    print(
        f"| task | keyframes min/mean/max | TASKS.md | demos/min (wall) @{args.size}px | demos per CPU-minute | "
        "frames/demo | MB/demo | loader samples/s |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for t, r in rows.items():
        k = r["keyframes_per_demo"]
        print(
            f"| {t} | {k['min']}/{k['mean']:.1f}/{k['max']} | {r['tasks_md']} | {r['demos_per_minute_wall']:.1f} | "
            f"{r['demos_per_cpu_minute']:.1f} | "
            f"{r['camera_frames_per_demo']:.0f} | {r['mb_per_demo']:.1f} | {r['dataloader_samples_per_second']:.0f} |"
        )


if __name__ == "__main__":
    main()
