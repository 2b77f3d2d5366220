"""Does the diffusion head generalise from the training scenes? Per-decision errors of heads on one encoder.

    python benchmarks/head_generalisation.py RUN TRAIN_STORE HELDOUT_STORE [--refit-steps 3000]
        [--augment 4] [--json]

RUN is a trained image run (its chosen checkpoint's weights), TRAIN_STORE the store it trained on,
HELDOUT_STORE demonstrations of the same task it never saw (e.g. ``kstar collect --seed 300000``: a
development-band seed range no demonstration, validation or evaluation uses). On one frozen encoder
(eval mode, the conditioning the closed loop computes) it compares the heads:

- ``joint``: the run's own denoiser, trained jointly with the encoder (Eq. 9);
- ``refit``: a fresh denoiser fitted on the cached conditioning of the training samples
  (:func:`kstar.policy.refit.fit_denoiser`, what ``head_refit_steps`` does);
- ``refit_aug`` (``--augment K``): the same fitted on K extra copies of every training sample's
  conditioning with the training's image shift and state noise (dropout and batch-norm statistics stay
  in eval mode).

For each head and store: the first predicted keyframe's tool-tip position error per arm (cm, 10 sampling
steps, one draw per sample) per decision index of the episode, and its gripper agreement.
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
from kstar.policy.refit import _condition, fit_denoiser

BATCH = 50


@torch.no_grad()
def conditions(model, ds, text, augment: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """``(C, a_0)`` of every sample of ``ds``; ``augment``: the training's shift and state noise on."""
    model.eval()
    model.training = augment  # the top module's flag gates the augmentation; its children stay in eval mode
    conds, actions = [], []
    try:
        for start in range(0, len(ds), BATCH):
            idx = list(range(start, min(len(ds), start + BATCH)))
            batch = default_collate([ds.item(i) for i in idx])
            batch.update(ds.images(idx))
            feats = text.encode(list(batch["instruction"]))
            conds.append(_condition(model, batch, feats).float())
            actions.append(model._target_action(batch).float())
    finally:
        model.eval()
    return torch.cat(conds), torch.cat(actions)


@torch.no_grad()
def errors(model, denoiser, cond, actions, steps_of, seed: int = 0) -> dict:
    """Per decision index: the first keyframe's position error per arm (cm) and gripper agreement."""
    g = torch.Generator().manual_seed(seed)
    x = model.head.sample(denoiser, cond, model.action_dim, 10, g).clamp(-1, 1)
    b, chunk = x.shape[0], model.config.chunk
    pred = x.reshape(b, chunk, 2, -1)[:, 0]
    true = actions.reshape(b, chunk, 2, -1)[:, 0]
    err = (model.normalizer.unpositions(pred[..., :3]) - model.normalizer.unpositions(true[..., :3])).norm(dim=-1)
    grip = (pred[..., 9] > 0) == (true[..., 9] > 0)
    out = {"all": {"pos_cm": (err.mean(0) * 100).tolist(), "gripper": grip.float().mean(0).tolist(), "n": b}}
    for k in sorted(set(steps_of)):
        m = torch.as_tensor([s == k for s in steps_of])
        out[str(k)] = {"pos_cm": (err[m].mean(0) * 100).tolist(), "gripper": grip[m].float().mean(0).tolist()}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run")
    parser.add_argument("train_store")
    parser.add_argument("heldout_store")
    parser.add_argument("--refit-steps", type=int, default=3000)
    parser.add_argument("--augment", type=int, default=0, help="augmented copies per training sample (0: none)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    torch.manual_seed(0)
    policy = load_policy(Path(args.run))
    model, cfg = policy.model.eval(), policy.model.config
    if cfg.obs_mode != "rgbd":
        raise SystemExit(f"error: {args.run} is a {cfg.obs_mode} run: this measures image policies")
    sets = {}
    for name, store in (("train", args.train_store), ("heldout", args.heldout_store)):
        ds = KeyframeDataset(store, cfg.data_spec(), model.robot, normalizer=model.normalizer)
        cond, act = conditions(model, ds, policy.text, augment=False)
        sets[name] = (ds, cond, act, [step for _, step in ds.index])
    heads = {"joint": model.denoiser}
    _, c_tr, a_tr, _ = sets["train"]
    heads["refit"], _ = fit_denoiser(model, c_tr, a_tr, args.refit_steps, cfg.head_refit_batch, cfg.lr, 0)
    if args.augment:
        torch.manual_seed(1)
        extra = [conditions(model, sets["train"][0], policy.text, augment=True) for _ in range(args.augment)]
        c_aug = torch.cat([c_tr] + [c for c, _ in extra])
        a_aug = torch.cat([a_tr] + [a for _, a in extra])
        heads["refit_aug"], _ = fit_denoiser(model, c_aug, a_aug, args.refit_steps, cfg.head_refit_batch, cfg.lr, 0)
    out = {"run": args.run, "refit_steps": args.refit_steps, "augment": args.augment, "heads": {}}
    for head, den in heads.items():
        out["heads"][head] = {name: errors(model, den, c, a, steps) for name, (_, c, a, steps) in sets.items()}
    if args.json:
        print(json.dumps(out))
        return
    for head, res in out["heads"].items():
        for name, r in res.items():
            rows = " ".join(
                f"{k}:{np.mean(v['pos_cm']):.1f}/{np.mean(v['gripper']):.2f}" for k, v in r.items() if k != "all"
            )
            print(f"{head:9s} {name:7s} all {np.mean(r['all']['pos_cm']):5.2f} cm  per decision (cm/grip) {rows}")


if __name__ == "__main__":
    main()
