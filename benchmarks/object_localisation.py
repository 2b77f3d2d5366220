"""Does an image policy locate the object before its first move? Per-decision figures at step 0.

    python benchmarks/object_localisation.py RUN STORE [--episodes 50] [--json]

STORE holds demonstrations the run did not train on (e.g. ``kstar collect --seed 300000``, seeds no
demo, validation or evaluation uses). At step 0 of each episode (the first decision, when the object
still lies where the scene sampler put it) this reports, in cm:

- ``first_decision_error_cm``: the predicted next tool-tip position vs the demonstrated one (per arm;
  10 DDIM steps unless ``--steps``), i.e. whether the first move is aimed at the object;
- ``aux_object_error_cm`` (runs with ``aux_object_state``): the auxiliary head's object x / y vs the
  true ones, i.e. how much of the object's position H_B carries;
- ``keypoint_fit_cm`` (runs with ``vit_keypoints``): the least-squares fit of the object's x / y from
  the single best keypoint's world XYZ (4 parameters fitted on these episodes), i.e. how well one
  keypoint tracks the object; ``object_std_cm`` is the spread of the object's position for scale;
- ``supervised_keypoint_error_cm`` (runs with ``aux_keypoints``): per view, the distance of keypoint 0's
  world XYZ (the one the first object's position supervises) from that object.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import default_collate

from kstar.data.dataset import KeyframeDataset
from kstar.policy import load_policy


def first_decisions(model, store: str, episodes: int) -> dict:
    """The batch of the first decision (step 0) of a store's first ``episodes`` demos, with images."""
    ds = KeyframeDataset(store, model.config.data_spec(), model.robot, normalizer=model.normalizer)
    idx = [i for i, (_, step) in enumerate(ds.index) if step == 0][:episodes]
    items = [ds.item(i) for i in idx]
    batch = default_collate([{k: v for k, v in it.items() if k not in ("instruction", "task")} for it in items])
    batch["instruction"] = [it["instruction"] for it in items]
    batch.update(ds.images(idx))
    return batch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run")
    parser.add_argument("store", help="an episode store of demonstrations the run did not train on")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--steps", type=int, default=10, help="DDIM steps of the first decision")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    torch.manual_seed(0)
    policy = load_policy(Path(args.run))
    model, cfg = policy.model.eval(), policy.model.config
    if cfg.obs_mode != "rgbd":
        raise SystemExit(f"{args.run} is a {cfg.obs_mode} run: this measures image policies")
    batch = first_decisions(model, args.store, args.episodes)
    n = len(batch["instruction"])
    with torch.inference_mode():
        text = policy.text.encode(batch["instruction"])
        cond, _, _ = model.condition(batch, text)
        keypoints = getattr(model.backbone, "last_keypoints", None)  # [B, views, K, 5] of this pass
        pred = model.predict_action(batch, text, steps=args.steps, generator=torch.Generator().manual_seed(0))
    target = model.normalizer.unpositions(batch["target_pos"][:, 0])
    first = (pred["pos"][:, 0] - target).norm(dim=-1).numpy() * 100  # [B, 2] cm
    state = batch["state"].float()
    obj = state[:, -model.object_dim :].numpy()[:, :2] if model.object_dim else None
    out: dict = {
        "run": args.run,
        "store": args.store,
        "episodes": n,
        "first_decision_error_cm": {"mean": float(first.mean()), "per_arm_mean": first.mean(0).tolist()},
    }
    if obj is not None:
        out["object_std_cm"] = (obj.std(0) * 100).tolist()
    if model.aux_head is not None:
        std = torch.as_tensor(model.normalizer.state_std, dtype=torch.float32)[-model.object_dim :][:2]
        mean = torch.as_tensor(model.normalizer.state_mean, dtype=torch.float32)[-model.object_dim :][:2]
        with torch.inference_mode():
            guess = model.aux_head(cond[:, : cfg.backbone_dim])[:, :2] * std + mean
        err = (guess.numpy() - obj) * 100
        out["aux_object_error_cm"] = np.sqrt((err**2).mean(0)).tolist()
    if keypoints is not None and obj is not None:
        kp = keypoints.numpy()
        fits = []
        for d in range(2):
            best = (np.inf, -1, -1)
            for v in range(kp.shape[1]):
                for k in range(kp.shape[2]):
                    x = np.c_[kp[:, v, k, :3], np.ones(n)]
                    coef, *_ = np.linalg.lstsq(x, obj[:, d], rcond=None)
                    rmse = float(np.sqrt(((obj[:, d] - x @ coef) ** 2).mean()))
                    best = min(best, (rmse, v, k))
            fits.append(
                {"rmse_cm": best[0] * 100, "view": cfg.cameras[best[1] % len(cfg.cameras)], "keypoint": best[2]}
            )
        out["keypoint_fit_cm"] = fits
        if getattr(model, "aux_keypoints", 0):  # keypoint 0 of each view, supervised by the first object's position
            xyz = model.normalizer.unpositions(torch.as_tensor(kp[:, :, 0, :3])).numpy()  # [B, views, 3] in m
            truth = state[:, -model.object_dim :].numpy()[:, None, :3]
            err = np.linalg.norm(xyz - truth, axis=-1) * 100
            out["supervised_keypoint_error_cm"] = {
                cfg.cameras[v % len(cfg.cameras)]: float(err[:, v].mean()) for v in range(err.shape[1])
            }
    print(json.dumps(out) if args.json else json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
