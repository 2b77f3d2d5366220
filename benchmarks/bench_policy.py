"""Policy speed on this machine: training samples/s per configuration and ms per decision.

    python benchmarks/bench_policy.py [--configs lowdim,cpu,paper] [--json]

Uses inputs of the right shapes (the cost does not depend on their values). ``paper`` is timed
forward-only (its training step does not fit a CPU's memory at batch 64); the others time a full
AdamW step. Inference: ``predict_action`` for one observation with 1, 10 and 100 denoising steps.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from kstar.data.normalize import Normalizer
from kstar.policy import KStarPolicy, preset
from kstar.robots import load_robot

STATE_DIM, TEXT_DIM = 41, 384


def fake_batch(cfg, robot, b: int) -> dict:
    m, j = cfg.chunk, robot.n_joints
    batch = {
        "state": torch.randn(b, STATE_DIM),
        "joint_history": torch.as_tensor(robot.start_joints, dtype=torch.float32).expand(b, cfg.history + 1, j).clone(),
        "target_pos": torch.rand(b, m, 2, 3) * 2 - 1,
        "target_rot6d": torch.randn(b, m, 2, 6).clamp(-1, 1),
        "target_gripper": torch.ones(b, m, 2),
        "target_joints": torch.zeros(b, m, j),
    }
    if cfg.obs_mode == "rgbd":
        c, s = len(cfg.cameras), cfg.image_size
        batch["rgb"] = torch.rand(b, c, 3, s, s)
        batch["points"] = torch.rand(b, c, 3, s, s) * 2 - 1
    return batch


def timed(fn, repeats: int) -> float:
    fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats


def measure(name: str, robot, norm: Normalizer) -> dict:
    torch.manual_seed(0)
    cfg = preset(name, "kstar")
    model = KStarPolicy(cfg, robot, norm, STATE_DIM, TEXT_DIM)
    b = cfg.batch_size if name != "paper" else 8
    batch, text = fake_batch(cfg, robot, b), torch.randn(b, TEXT_DIM)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)

    def step() -> None:
        loss = model.loss(batch, text)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()

    if name == "paper":
        with torch.no_grad():
            sec, mode = timed(lambda: model.loss(batch, text), 2), "forward"
    else:
        sec, mode = timed(step, 5), "train step"
    one, t1 = fake_batch(cfg, robot, 1), torch.randn(1, TEXT_DIM)
    model.eval()
    ms = {k: 1000 * timed(lambda k=k: model.predict_action(one, t1, steps=k), 3) for k in (1, 10, 100)}
    return {
        "batch": b,
        "mode": mode,
        "seconds_per_step": sec,
        "samples_per_second": b / sec,
        "ms_per_decision": ms,
        "parameters": sum(p.numel() for p in model.parameters()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", default="lowdim,cpu,paper")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    robot = load_robot("panda_pair")
    norm = Normalizer(
        robot.workspace_bounds[0].tolist(),
        robot.workspace_bounds[1].tolist(),
        robot.lower.tolist(),
        robot.upper.tolist(),
        [0.0] * STATE_DIM,
        [1.0] * STATE_DIM,
    )
    out = {name: measure(name, robot, norm) for name in args.configs.split(",")}
    if args.json:
        print(json.dumps(out))
        return
    for name, r in out.items():
        ms = r["ms_per_decision"]
        print(
            f"{name:>7}: {r['samples_per_second']:.0f} samples/s ({r['mode']}, batch {r['batch']}), "
            f"{r['parameters'] / 1e6:.2f} M parameters, ms per decision: 1 step {ms[1]:.1f}, "
            f"10 steps {ms[10]:.1f}, 100 steps {ms[100]:.1f}"
        )


if __name__ == "__main__":
    main()
