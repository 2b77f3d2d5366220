"""A LeRobot policy trained on a ``kstar export``, served on kstar's openpi protocol (``kstar.serve``).

LeRobot's ACT (or any of its policies) trains with LeRobot's own script on a ``kstar export`` of a store;
this server answers kstar's evaluator with that checkpoint, LeRobot's own loader, processors and
``select_action`` (its action queue, or temporal ensembling when the config asks for it), one control
step per request. It runs in LeRobot's environment (``make lerobot-env``), which has no simulator::

    PYTHONPATH=src .venv-lerobot/bin/python -m kstar.baselines.lerobot_server \\
        --checkpoint OUT/checkpoints/last/pretrained_model [--port 8000]

and ``kstar eval --remote ws://127.0.0.1:8000 --task T`` evaluates it. The protocol is kstar's
(``docs/interfaces.md``): metadata on connect, then one observation per request, with these differences
written into the metadata:

- ``"action_space": "joint_trajectory"``: ``actions [1, n + 2]`` float32 is the next control step's joint
  targets and gripper command in LeRobot's per-arm order (``state_names``), as ``kstar export`` writes
  ``action``; ``dof``, ``gripper_range``, ``control_hz`` and ``max_episode_steps`` (1.5x the longest
  training episode) tell the client how to unpack and how long to run.
- the observation is ``observation/state [n + 2]`` (LeRobot's ``observation.state``: joints, then the
  gripper opening / ``gripper_range``) and ``observation/images/CAM/rgb [H, W, 3]`` uint8 per camera.
- ``reset`` clears the policy's queue; ``seed`` seeds its sampling (ACT's VAE samples none at inference).
  The policy keeps one queue, so the server serves one episode at a time.

A bad request gets ``error: ...`` and the server keeps serving. Only numpy, torch, msgpack, websockets and
lerobot are imported here (kstar's simulator is not installed in LeRobot's environment).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import threading
import time
from pathlib import Path

import numpy as np
import torch

from kstar.wire import answer, listen


class RequestError(Exception):
    """A request the server refuses (answered with an error frame)."""


class LeRobotPolicyServer:
    """LeRobot's policy at ``checkpoint`` (a ``pretrained_model`` folder lerobot-train wrote)."""

    def __init__(self, checkpoint: str | Path):
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors

        self.checkpoint = Path(checkpoint)
        if not (self.checkpoint / "config.json").is_file():
            raise SystemExit(f"error: {checkpoint} is not a LeRobot pretrained_model folder (no config.json)")
        cfg = PreTrainedConfig.from_pretrained(self.checkpoint)
        cfg.device = "cpu"
        self.policy = get_policy_class(cfg.type).from_pretrained(self.checkpoint, config=cfg).eval()
        self.pre, self.post = make_pre_post_processors(cfg, pretrained_path=str(self.checkpoint))
        train = json.loads((self.checkpoint / "train_config.json").read_text())["dataset"]
        meta = LeRobotDatasetMetadata(train["repo_id"], root=train["root"])
        self.info = meta.info
        kstar = self.info.get("kstar", {})
        names = self.info["features"]["action"]["names"]
        sides = [n.split("_", 1)[0] for n in names]
        self.dof = [sides.count("left") - 1, sides.count("right") - 1]
        self.gripper_range = float(kstar.get("gripper_range", 1.0))
        self.cameras = [k.removeprefix("observation.images.") for k in cfg.image_features]
        self.image_shape = [list(self.info["features"][f"observation.images.{c}"]["shape"]) for c in self.cameras]
        lengths = np.asarray(meta.episodes["length"])
        self.max_steps = int(math.ceil(1.5 * lengths.max()))
        self.names = names
        self.task = kstar.get("task")
        self._lock = threading.Lock()

    def observation_spec(self) -> dict:
        n = len(self.names)
        spec = {
            "observation/state": {"shape": [n], "dtype": "float32", "names": self.names,
                                  "unit": f"rad; gripper opening / {self.gripper_range} m"},
            "prompt": {"shape": [], "dtype": "str"},
            "reset": {"shape": [], "dtype": "bool", "optional": True},
            "seed": {"shape": [], "dtype": "int", "optional": True},
        }  # fmt: skip
        for cam, shape in zip(self.cameras, self.image_shape, strict=True):
            spec[f"observation/images/{cam}/rgb"] = {"shape": shape, "dtype": "uint8"}
        return spec

    def metadata(self) -> dict:
        return {
            "server": "kstar-lerobot",
            "checkpoint": str(self.checkpoint),
            "policy": self.policy.config.type,
            "tasks": [self.task] if self.task else [],
            "robot": self.info.get("robot_type"),
            "action_space": "joint_trajectory",
            "control_hz": self.info["fps"],
            "dof": self.dof,
            "gripper_range": self.gripper_range,
            "max_episode_steps": self.max_steps,
            "cameras": self.cameras,
            "image_size": self.image_shape[0][0] if self.image_shape else 0,
            "observation_spec": self.observation_spec(),
            "action_spec": {"actions": {"shape": [1, len(self.names)], "dtype": "float32", "names": self.names}},
        }

    def parse(self, obs) -> dict:
        if not isinstance(obs, dict):
            raise RequestError("a request is one observation dict; see the metadata's observation_spec")
        spec = self.observation_spec()
        unknown = sorted(set(obs) - set(spec))
        if unknown:
            raise RequestError(f"unknown keys {', '.join(unknown)}; the metadata's observation_spec lists every key")
        batch = {}
        for key, s in spec.items():
            if s.get("optional") or key == "prompt":
                continue
            if key not in obs:
                raise RequestError(f"missing {key!r} (shape {s['shape']})")
            a = np.asarray(obs[key])
            if list(a.shape) != s["shape"]:
                raise RequestError(f"{key} has shape {list(a.shape)}, not {s['shape']}")
            if a.dtype.kind not in "fiu" or not np.all(np.isfinite(a)):
                raise RequestError(f"{key} must be finite numbers")
            if key == "observation/state":
                batch["observation.state"] = torch.as_tensor(a, dtype=torch.float32)[None]
            else:
                cam = key.split("/")[2]
                img = torch.as_tensor(a.astype(np.float32) / 255.0).permute(2, 0, 1)[None]
                batch[f"observation.images.{cam}"] = img
        batch["task"] = [str(obs.get("prompt", ""))]
        return batch

    def infer(self, obs) -> dict:
        batch = self.parse(obs)
        t0 = time.perf_counter()
        with self._lock:
            if obs.get("reset"):
                self.policy.reset()
                torch.manual_seed(int(obs.get("seed", 0)))
            with torch.inference_mode():
                action = self.post(self.policy.select_action(self.pre(batch)))
        actions = action.reshape(1, -1).float().numpy()
        return {"actions": actions, "server_timing": {"infer_ms": 1000 * (time.perf_counter() - t0)}}

    async def _handler(self, websocket) -> None:
        await answer(websocket, self.metadata(), self.infer, RequestError)

    async def serve(self, host: str = "127.0.0.1", port: int = 8000) -> None:
        def ready(port: int) -> None:
            print(f"serving {self.policy.config.type} from {self.checkpoint} on ws://{host}:{port}", flush=True)

        await listen(self._handler, host, port, ready)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description="Serve a LeRobot policy trained on a kstar export (kstar's protocol).")
    p.add_argument("--checkpoint", required=True, help="lerobot-train's pretrained_model folder")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    a = p.parse_args(argv)
    server = LeRobotPolicyServer(a.checkpoint)
    try:
        asyncio.run(server.serve(a.host, a.port))
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
