"""LeRobot's own code on our datasets: run by tests/test_lerobot_client.py with the LeRobot environment's
Python (``make lerobot-env``), never imported by the suite itself (kstar is not installed there).

    python tests/lerobot_client.py read ROOT OUT.npz      LeRobotDataset(root=ROOT), hub offline: every frame
    python tests/lerobot_client.py convert BASE/ORG/NAME  lerobot's v2.1 -> v3.0 converter, in place, no hub
    python tests/lerobot_client.py write IN.npz ROOT      LeRobotDataset.create + add_frame + save_episode
    python tests/lerobot_client.py act ROOT OUT           lerobot-train (ACT, a tiny one) on ROOT, then its
                                                          ACTPolicy.from_pretrained + processors on frame 0
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

os.environ["HF_HUB_OFFLINE"] = "1"

import numpy as np  # noqa: E402

REPO_ID = "local/kstar"


def read(root: str, out: str) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(REPO_ID, root=root)
    cams = ds.meta.video_keys
    rows = [ds[i] for i in range(len(ds))]
    arrays = {
        "state": np.stack([r["observation.state"].numpy() for r in rows]),
        "action": np.stack([r["action"].numpy() for r in rows]),
        "episode_index": np.array([int(r["episode_index"]) for r in rows]),
        "frame_index": np.array([int(r["frame_index"]) for r in rows]),
        "timestamp": np.array([float(r["timestamp"]) for r in rows]),
    }
    for key in cams:  # LeRobot serves frames as float [3, H, W] on [0, 1]
        arrays[key] = np.stack([(r[key].numpy().transpose(1, 2, 0) * 255).round().astype(np.uint8) for r in rows])
    for key in ds.meta.features:
        if key.startswith("observation.depth."):
            arrays[key] = np.stack([r[key].numpy() for r in rows])
    np.savez(out, **arrays)
    print(json.dumps({
        "frames": len(ds), "episodes": ds.num_episodes, "fps": ds.fps, "version": ds.meta.info["codebase_version"],
        "tasks": sorted({r["task"] for r in rows}), "cameras": cams, "robot_type": ds.meta.robot_type,
        "state_names": ds.meta.features["observation.state"]["names"],
    }))  # fmt: skip


def convert(root: str) -> None:
    from lerobot.datasets.v30.convert_dataset_v21_to_v30 import convert_dataset

    path = Path(root)
    convert_dataset(f"{path.parent.name}/{path.name}", root=str(path.parent.parent), push_to_hub=False)
    print(
        json.dumps(
            {"converted": str(path), "version": json.loads((path / "meta/info.json").read_text())["codebase_version"]}
        )
    )


def write(source: str, root: str) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    data = np.load(source, allow_pickle=False)
    meta = json.loads(str(data["meta"]))
    n, cams, size = meta["state_dim"], meta["cameras"], meta["size"]
    features = {
        "observation.state": {"dtype": "float32", "shape": (n,), "names": meta["names"]},
        "action": {"dtype": "float32", "shape": (n,), "names": meta["names"]},
        "observation.velocity": {"dtype": "float32", "shape": (meta["joints"],), "names": None},
    }
    for cam in cams:
        features[f"observation.images.{cam}"] = {"dtype": "video", "shape": (size, size, 3),
                                                  "names": ["height", "width", "channels"]}  # fmt: skip
        features[f"observation.depth.{cam}"] = {"dtype": "float16", "shape": (size, size), "names": None}
        features[f"observation.extrinsics.{cam}"] = {"dtype": "float32", "shape": (4, 4), "names": None}
        features[f"observation.intrinsics.{cam}"] = {"dtype": "float64", "shape": (3, 3), "names": None}
    ds = LeRobotDataset.create(REPO_ID, fps=meta["fps"], root=root, robot_type=meta["robot"], features=features,
                               use_videos=True)  # fmt: skip
    for e in range(meta["episodes"]):
        p = f"ep{e}_"
        for t in range(len(data[p + "state"])):
            frame = {
                "observation.state": data[p + "state"][t],
                "action": data[p + "action"][t],
                "observation.velocity": data[p + "velocity"][t],
                "task": meta["instruction"],
            }
            for cam in cams:
                frame[f"observation.images.{cam}"] = data[p + cam + "_rgb"][t]
                frame[f"observation.depth.{cam}"] = data[p + cam + "_depth"][t]
                frame[f"observation.extrinsics.{cam}"] = data[p + cam + "_extrinsics"][t]
                frame[f"observation.intrinsics.{cam}"] = data[p + cam + "_intrinsics"]
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    print(json.dumps({"frames": ds.num_frames, "episodes": ds.num_episodes}))


def act(root: str, out: str) -> None:
    """LeRobot's own training script trains its ACT on ROOT (no pretrained backbone: no downloads), then its
    own loader and processors answer frame 0; the losses it logged and that action are printed."""
    import re
    import subprocess

    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    args = [f"--dataset.repo_id={REPO_ID}", f"--dataset.root={root}", "--policy.type=act", "--policy.device=cpu",
            "--policy.push_to_hub=false", "--policy.pretrained_backbone_weights=null", "--policy.dim_model=32",
            "--policy.dim_feedforward=64", "--policy.n_encoder_layers=1", "--policy.n_vae_encoder_layers=1",
            "--policy.chunk_size=5", "--policy.n_action_steps=5", "--policy.optimizer_lr=1e-3", f"--output_dir={out}",
            "--steps=8", "--batch_size=4", "--log_freq=1", "--save_freq=8", "--num_workers=0", "--wandb.enable=false",
            "--seed=0"]  # fmt: skip
    run = subprocess.run([sys.executable, "-m", "lerobot.scripts.lerobot_train", *args], capture_output=True, text=True)
    if run.returncode:
        raise SystemExit(run.stderr[-3000:])
    losses = [float(x) for x in re.findall(r"step:\d+ .*?loss:([0-9.]+)", run.stdout + run.stderr)]
    model_dir = Path(out) / "checkpoints" / "000008" / "pretrained_model"
    policy = ACTPolicy.from_pretrained(model_dir).eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(model_dir))
    frame = LeRobotDataset(REPO_ID, root=root)[0]
    batch = {k: (v.unsqueeze(0) if torch.is_tensor(v) else v) for k, v in frame.items()}
    with torch.no_grad():
        action = post(policy.select_action(pre(batch)))
    print(
        json.dumps(
            {
                "losses": losses,
                "action": action.squeeze(0).tolist(),
                "inputs": sorted(policy.config.input_features),
                "files": sorted(os.listdir(model_dir)),
            }
        )
    )


if __name__ == "__main__":
    command, *args = sys.argv[1:]
    {"read": read, "convert": convert, "write": write, "act": act}[command](*args)
