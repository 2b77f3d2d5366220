"""Image data path vs training step: loader-alone samples/s against the training step's samples/s.

For a store and a config, this builds the training dataset (timing the frame cache), then times
(1) the loader alone: the batches `kstar train` draws (non-image fields collated once, images gathered
from the frame cache and turned into policy input), and (2) full training steps of that config's KStar
(forward, backward, AdamW, EMA excluded) on those batches. The loader should be many times faster
than the step, so that training never waits for data. Usage::

    python benchmarks/bench_loader.py --data outputs/bench_rgbd/data/lift_ball_rgbd96 --config cpu
    python benchmarks/bench_loader.py --data data/lift6x128 --config cpu \\
        --set cameras=front,overhead,over_shoulder_left,over_shoulder_right,wrist_left,wrist_right --set image_size=128

Prints one JSON object (``--json``) or a line per figure.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from kstar.data.store import EpisodeStore
from kstar.policy import make_dataset, preset
from kstar.policy.config import parse_overrides
from kstar.policy.text import TextEncoder
from kstar.robots import load_robot
from kstar.sim.tasks import task_robot
from kstar.train import EpochSampler, InMemoryLoader, build_policy


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="an rgbd episode store")
    ap.add_argument("--config", default="cpu")
    ap.add_argument("--policy", default="kstar")
    ap.add_argument("--set", action="append", metavar="FIELD=VALUE")
    ap.add_argument("--batches", type=int, default=50, help="loader batches to time")
    ap.add_argument("--steps", type=int, default=10, help="training steps to time (after 2 warm-up steps)")
    ap.add_argument("--threads", type=int)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    task = EpisodeStore.open(args.data).meta["task"]
    cfg = preset(args.config, args.policy, robot=task_robot(task), **parse_overrides(args.set))
    robot = load_robot(cfg.robot)
    t0 = time.perf_counter()
    ds = make_dataset(cfg, args.data, robot)
    build = time.perf_counter() - t0
    sampler = EpochSampler(len(ds), cfg.batch_size, seed=0)
    t0 = time.perf_counter()
    loader = InMemoryLoader(ds, sampler, cfg.batch_size)
    collate = time.perf_counter() - t0
    batches, n = [], 0
    t0 = time.perf_counter()
    while n < args.batches:
        for b in loader:
            if len(batches) < 3:
                batches.append(b)
            n += 1
            if n >= args.batches:
                break
        sampler.epoch += 1
    loader_sps = n * cfg.batch_size / (time.perf_counter() - t0)

    text = TextEncoder(cfg.text_encoder)
    model = build_policy(cfg, ds, text.dim).train()
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, foreach=True)
    feats = text.encode(list(batches[0]["instruction"]))

    def step(batch) -> None:
        loss = model(batch, feats)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()

    for i in range(2):
        step(batches[i % len(batches)])
    t0 = time.perf_counter()
    for i in range(args.steps):
        step(batches[i % len(batches)])
    train_sps = args.steps * cfg.batch_size / (time.perf_counter() - t0)
    out = {
        "store": args.data,
        "task": task,
        "config": args.config,
        "cameras": list(cfg.cameras),
        "image_size": cfg.image_size,
        "image_history": cfg.image_history,
        "batch_size": cfg.batch_size,
        "threads": torch.get_num_threads(),
        "samples": len(ds),
        "frame_cache_mb": round(sum(c.nbytes for c in ds.caches) / 2**20, 1),
        "frame_cache_location": ds.caches[0].location if ds.caches else None,
        "dataset_build_seconds": round(build, 2),
        "collate_seconds": round(collate, 2),
        "loader_samples_per_second": round(loader_sps, 1),
        "train_samples_per_second": round(train_sps, 1),
        "loader_over_train": round(loader_sps / train_sps, 1),
    }
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k}: {v}")


if __name__ == "__main__":
    main()
