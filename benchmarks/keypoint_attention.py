"""How sharp are an image policy's spatial-softmax keypoints? Attention statistics at step 0 of a store's demos.

    python benchmarks/keypoint_attention.py RUN STORE [--episodes 50] [--init] [--json]

For each keypoint map of each view (the logits ``kp(tok) + kp_pixels(x)`` of
:meth:`kstar.policy.backbone.VisionBackbone.read_keypoints`) this reports the median over maps of:

- ``logit_std``: the logits' standard deviation over the map's cells;
- ``effective_cells``: ``exp(entropy)`` of the softmax at the run's learned temperature, i.e. how many
  cells a keypoint averages (``cells`` in all: uniform attention);
- ``feature_std``: the keypoint features' standard deviation across the episodes (normalised units).

``--init`` measures a freshly initialised model of the same config instead (seed 0).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from kstar.policy import build_model, load_policy
from object_localisation import first_decisions


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run")
    parser.add_argument("store")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--init", action="store_true", help="a freshly initialised model of the run's config")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    policy = load_policy(Path(args.run))
    model, cfg = policy.model, policy.model.config
    if cfg.obs_mode != "rgbd" or not cfg.vit_keypoints:
        raise SystemExit(f"{args.run} has no keypoint readout (obs_mode {cfg.obs_mode}, vit_keypoints 0)")
    if args.init:
        torch.manual_seed(0)
        model = build_model(cfg, model.robot, model.normalizer, int(policy.info["state_dim"]), policy.text.dim)
    model.eval()
    bb = model.backbone
    batch = first_decisions(model, args.store, args.episodes)
    seen: dict[str, torch.Tensor] = {}
    hooks = [bb.kp.register_forward_hook(lambda m, i, o: seen.update(kp=o))]
    if bb.kp_pixels is not None:
        hooks.append(bb.kp_pixels.register_forward_hook(lambda m, i, o: seen.update(pixels=o)))
    with torch.inference_mode():
        model.condition(batch, policy.text.encode(batch["instruction"]))
    for h in hooks:
        h.remove()
    logits = seen["kp"]
    if bb.kp_size is not None:
        logits = torch.nn.functional.interpolate(logits, size=(bb.kp_size,) * 2, mode="bilinear")
    if "pixels" in seen:
        logits = logits + seen["pixels"]
    flat = logits.flatten(2)  # [B*views, K, cells]
    temperature = float(bb.kp_log_temperature.exp())
    att = torch.softmax(flat / temperature, dim=-1)
    entropy = -(att * att.clamp_min(1e-12).log()).sum(-1)
    out = {
        "run": args.run,
        "store": args.store,
        "episodes": len(batch["instruction"]),
        "init": args.init,
        "temperature": temperature,
        "cells": flat.shape[-1],
        "logit_std": float(flat.std(-1).median()),
        "effective_cells": float(entropy.exp().median()),
        "feature_std": float(bb.last_keypoints.std(0).median()),
    }
    print(json.dumps(out) if args.json else json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
