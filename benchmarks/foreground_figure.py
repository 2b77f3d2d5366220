"""The label-free foreground of three views over one demonstration (``kstar.policy.foreground``): each row a
frame, each view its RGB and, beside it, the foreground in white (neither robot nor table nor outside).

    python benchmarks/foreground_figure.py --store outputs/search/data/handover_item_easy_rgbd96 \
        --out docs/results/search/foreground.png
"""

from __future__ import annotations

import argparse

import imageio.v3 as iio
import numpy as np
import torch

from kstar.data.frames import points_from_depth
from kstar.data.store import EpisodeStore
from kstar.policy.foreground import foreground_mask
from kstar.robots import load_robot


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", required=True)
    ap.add_argument("--episode", type=int, default=0)
    ap.add_argument("--frames", default="0,8,11,20", help="frame indices (of the stored frames)")
    ap.add_argument("--scale", type=int, default=2)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    store = EpisodeStore.open(args.store)
    ep = store.read(store.episode_names()[args.episode])
    robot = load_robot(store.meta["robot"])
    rows = []
    for fi in (int(f) for f in args.frames.split(",")):
        step = int(ep.frame_steps[fi])
        views = [ep.cameras[c] for c in store.meta["cameras"]]
        pts = np.stack([points_from_depth(v["depth"][fi], v["intrinsics"], v["extrinsics"][fi])[0] for v in views])
        mask = foreground_mask(
            torch.tensor(pts.transpose(0, 3, 1, 2)[None], dtype=torch.float32),
            torch.tensor(ep.steps["joint_positions"][step][None]),
            robot,
        )[0].numpy()
        row = []
        for v, m in zip(views, mask, strict=True):
            row += [v["rgb"][fi], np.repeat(m[..., None], 3, axis=2).astype(np.uint8) * 255]
        rows.append(np.concatenate(row, axis=1))
    image = np.concatenate(rows, axis=0)
    image = np.kron(image, np.ones((args.scale, args.scale, 1), dtype=np.uint8))
    iio.imwrite(args.out, image)
    print(f"wrote {args.out} ({image.shape[1]} x {image.shape[0]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
