"""Open-loop error of a trained policy on held-out demonstrations, and its training curve.

    python benchmarks/open_loop.py RUN [--data STORE] [--steps 1] [--samples 8] [--by-decision]
                                   [--plot docs/results/curve.png] [--json]

For every sample of the demonstrations the run did not train on (``run.json``'s ``train_episodes``),
or of every demonstration in ``--data`` (a store the run never saw, e.g. the expert collected on
evaluation seeds), predicts the next keyframe and reports the distance between the predicted and the
demonstrated tool-tip position (per arm, in cm: mean, median, 90th percentile), the gripper accuracy
and, with the regularizer, the error of the predicted joints. Plots the training loss from
``metrics.jsonl``. ``--trained N`` measures the first N demos the run trained on instead: the fit, to
tell an error the policy makes on what it saw from one it makes on what it did not.

``--samples N`` draws N diffusion samples per state (new noise each): the spread of the head's
distribution at a state (``spread_cm``: RMS distance of the samples from their mean). ``--by-decision``
breaks everything down by decision (0 = the episode's start, k = at its k-th keyframe, where the closed
loop decides): per arm and axis the demonstrated target (mean and std over demonstrations), the signed
error of the samples (mean, std) and their spread, so a decision whose target the demonstrations hold
constant but the policy scatters shows as such.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from kstar.data.dataset import KeyframeDataset
from kstar.data.rotations import rot6d_to_matrix
from kstar.policy import load_policy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run")
    parser.add_argument("--steps", type=int, default=None, help="denoising steps (default: the config's)")
    parser.add_argument("--data", help="evaluate on every demo of these stores (comma-separated) instead")
    parser.add_argument("--trained", type=int, help="evaluate on the first N demos the run trained on (the fit)")
    parser.add_argument("--samples", type=int, default=1, help="diffusion samples per state (default 1)")
    parser.add_argument("--by-decision", action="store_true", help="break the errors down by decision")
    parser.add_argument("--plot", help="write the training curve here (PNG)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    run = Path(args.run)
    policy = load_policy(run)
    info = policy.info
    if args.samples < 1:
        raise SystemExit(f"--samples must be at least 1, got {args.samples}")
    if args.data and args.trained:
        raise SystemExit("--data and --trained measure different demos: pass one of them")
    if args.data:
        stores = [d for d in args.data.split(",") if d]
        seen = {str(Path(d).resolve()) for d in info["data"]}
        if any(str(Path(d).resolve()) in seen for d in stores):
            raise SystemExit("--data names a store the run trained on: collect held-out demos (other seeds)")
        ds = KeyframeDataset(stores, policy.config.data_spec(), policy.robot, normalizer=policy.normalizer)
        held = list(range(len(ds.episodes)))
    else:
        from kstar.data.store import EpisodeStore

        stores = info["data"]
        total = sum(len(EpisodeStore.open(d)) for d in stores)
        trained = set(info.get("train_episodes") or range(total))
        held = [i for i in range(total) if i not in trained]
        if args.trained:
            held = sorted(trained)[: args.trained]
        if not held:
            raise SystemExit(
                "the run trained on every demo: train with --holdout K, or pass --data with demos of other seeds"
            )
        ds = KeyframeDataset(
            stores, policy.config.data_spec(), policy.robot, episodes=held, normalizer=policy.normalizer
        )
    loader = torch.utils.data.DataLoader(ds, batch_size=64, shuffle=False)
    errs, grip_ok, joint_err = [], [], []
    preds, targets, decisions = [], [], []  # [B, S, 2, 3], [B, 2, 3] metres; decision index per sample
    angles = []  # [B, S, 2] degrees between the predicted and the demonstrated tool orientation
    gen = torch.Generator().manual_seed(0)
    for batch in loader:
        feats = policy.text.encode(list(batch["instruction"]))
        target = policy.normalizer.unpositions(batch["target_pos"][:, 0])
        pos, ang = [], []
        target_rot = rot6d_to_matrix(batch["target_rot6d"][:, 0])  # [B, 2, 3, 3]
        for _ in range(args.samples):
            pred = policy.model.predict_action(batch, feats, steps=args.steps, generator=gen)
            pos.append(pred["pos"][:, 0])
            ang.append(rotation_angle_deg(rot6d_to_matrix(pred["rot6d"][:, 0]), target_rot))
            errs.append((pred["pos"][:, 0] - target).norm(dim=-1).numpy() * 100)  # [B, 2] cm
            grip_ok.append((pred["gripper_open"][:, 0] == (batch["target_gripper"][:, 0] > 0.5)).numpy())
            if pred["joints"] is not None:
                tj = policy.normalizer.unjoints(batch["target_joints"][:, 0])
                joint_err.append((pred["joints"][:, 0] - tj).abs().mean(-1).numpy())
        preds.append(torch.stack(pos, 1).numpy())
        angles.append(np.stack(ang, 1))
        targets.append(target.numpy())
        for e_idx, step in zip(batch["episode"].tolist(), batch["step"].tolist(), strict=True):
            decisions.append(decision_index(ds.episodes[e_idx].keyframes, step))
    e = np.concatenate(errs)
    ang = np.concatenate(angles)  # [N, S, 2] degrees
    out = {
        "run": str(run),
        "data": [str(d) for d in stores],
        "held_out_demos": 0 if args.trained else len(held),
        "trained_demos": len(held) if args.trained else 0,
        "denoising_steps": args.steps or policy.config.denoising_steps,
        "samples_per_state": args.samples,
        "states": int(len(e)) // args.samples,
        "samples": int(len(e)),  # states x samples_per_state
        "next_keyframe_position_error_cm": {
            "mean": float(e.mean()),
            "median": float(np.median(e)),
            "p90": float(np.percentile(e, 90)),
            "per_arm_mean": e.mean(axis=0).tolist(),
        },
        "orientation_error_deg": {
            "mean": float(ang.mean()),
            "per_arm_mean": ang.mean(axis=(0, 1)).tolist(),
        },
        "gripper_accuracy": float(np.concatenate(grip_ok).mean()),
        "joint_error_rad": float(np.concatenate(joint_err).mean()) if joint_err else None,
        "train_steps": info.get("step"),
    }
    p, t, d = np.concatenate(preds), np.concatenate(targets), np.asarray(decisions)
    if args.samples > 1:
        out["spread_cm"] = spread_cm(p).mean(axis=0).tolist()  # per arm
    if args.by_decision:
        out["by_decision"] = by_decision(p, t, d, ang)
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


def decision_index(keyframes: np.ndarray, step: int) -> int:
    """The closed loop's decision at ``step``: 0 at the start, k at the k-th keyframe (1-based)."""
    return int(np.sum(np.asarray(keyframes) <= step)) if step > 0 else 0


def spread_cm(pred: np.ndarray) -> np.ndarray:
    """``[B, S, 2, 3]`` samples -> ``[B, 2]``: RMS distance (cm) of each state's samples from their mean."""
    return np.sqrt(((pred - pred.mean(axis=1, keepdims=True)) ** 2).sum(-1).mean(axis=1)) * 100


def rotation_angle_deg(a: torch.Tensor, b: torch.Tensor) -> np.ndarray:
    """Angle (degrees) of the rotation between ``[..., 3, 3]`` matrices ``a`` and ``b``."""
    cos = ((a.transpose(-1, -2) @ b).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    return torch.rad2deg(torch.arccos(cos.clamp(-1, 1))).numpy()


def by_decision(pred: np.ndarray, target: np.ndarray, decision: np.ndarray, angle: np.ndarray) -> list[dict]:
    """Per decision and arm: the demonstrated target, the samples' signed error per axis (cm), their
    orientation error (degrees, ``angle [B, S, 2]``)."""
    rows = []
    for k in sorted(set(decision.tolist())):
        m = decision == k
        p, t = pred[m], target[m]  # [n, S, 2, 3], [n, 2, 3]
        err = (p - t[:, None]) * 100  # [n, S, 2, 3] cm
        row = {"decision": k, "states": int(m.sum()), "arms": []}
        for arm in range(p.shape[2]):
            row["arms"].append(
                {
                    "target_mean_m": t[:, arm].mean(0).round(4).tolist(),
                    "target_std_cm": (t[:, arm].std(0) * 100).round(2).tolist(),
                    "error_mean_cm": err[:, :, arm].reshape(-1, 3).mean(0).round(2).tolist(),
                    "error_std_cm": err[:, :, arm].reshape(-1, 3).std(0).round(2).tolist(),
                    "distance_mean_cm": float(np.linalg.norm(err[:, :, arm], axis=-1).mean().round(2)),
                    "spread_cm": float(spread_cm(p)[:, arm].mean().round(2)) if p.shape[1] > 1 else None,
                    "orientation_error_deg": float(angle[m][:, :, arm].mean().round(2)),
                }
            )
        rows.append(row)
    return rows


if __name__ == "__main__":
    main()
