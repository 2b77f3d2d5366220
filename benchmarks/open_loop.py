"""Open-loop error of a trained policy on held-out demonstrations, and its training curve.

    python benchmarks/open_loop.py RUN [--steps 1] [--plot docs/results/curve.png] [--json]

For every step of the demonstrations the run did not train on (``run.json``'s ``train_episodes``),
predicts the next keyframe and reports the distance between the predicted and the demonstrated
tool-tip position (per arm, in cm: mean, median, 90th percentile), the gripper accuracy and, with the
regularizer, the error of the predicted joints. Plots the training loss from ``metrics.jsonl``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from kstar.data.dataset import KeyframeDataset
from kstar.policy import load_policy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run")
    parser.add_argument("--steps", type=int, default=None, help="denoising steps (default: the config's)")
    parser.add_argument("--plot", help="write the training curve here (PNG)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    run = Path(args.run)
    policy = load_policy(run)
    info = policy.info
    from kstar.data.store import EpisodeStore

    total = sum(len(EpisodeStore.open(d)) for d in info["data"])
    trained = set(info.get("train_episodes") or range(total))
    held = [i for i in range(total) if i not in trained]
    if not held:
        raise SystemExit("the run trained on every demo: train with --holdout K to measure open-loop error")
    ds = KeyframeDataset(
        info["data"], policy.config.data_spec(), policy.robot, episodes=held, normalizer=policy.normalizer
    )
    loader = torch.utils.data.DataLoader(ds, batch_size=256, shuffle=False)
    errs, grip_ok, joint_err = [], [], []
    gen = torch.Generator().manual_seed(0)
    for batch in loader:
        feats = policy.text.encode(list(batch["instruction"]))
        pred = policy.model.predict_action(batch, feats, steps=args.steps, generator=gen)
        target = policy.normalizer.unpositions(batch["target_pos"][:, 0])
        errs.append((pred["pos"][:, 0] - target).norm(dim=-1).numpy() * 100)  # [B, 2] cm
        grip_ok.append((pred["gripper_open"][:, 0] == (batch["target_gripper"][:, 0] > 0.5)).numpy())
        if pred["joints"] is not None:
            tj = policy.normalizer.unjoints(batch["target_joints"][:, 0])
            joint_err.append((pred["joints"][:, 0] - tj).abs().mean(-1).numpy())
    e = np.concatenate(errs)
    out = {
        "run": str(run),
        "held_out_demos": len(held),
        "samples": int(len(e)),
        "next_keyframe_position_error_cm": {
            "mean": float(e.mean()),
            "median": float(np.median(e)),
            "p90": float(np.percentile(e, 90)),
            "per_arm_mean": e.mean(axis=0).tolist(),
        },
        "gripper_accuracy": float(np.concatenate(grip_ok).mean()),
        "joint_error_rad": float(np.concatenate(joint_err).mean()) if joint_err else None,
        "train_steps": info.get("step"),
    }
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]
        steps = [r["step"] for r in rows]
        fig, ax = plt.subplots(figsize=(6, 3.5))
        for key in ("loss", "loss_ee", "loss_joint"):
            ax.plot(steps, [r[key] for r in rows], label=key)
        ax.set_yscale("log")
        ax.set_xlabel("training step")
        ax.set_ylabel("loss")
        ax.set_title(f"{policy.config.policy} on {', '.join(policy.tasks)}: held-out error {e.mean():.2f} cm")
        ax.legend()
        fig.tight_layout()
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.plot, dpi=120)
        out["plot"] = args.plot
    print(json.dumps(out) if args.json else json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
