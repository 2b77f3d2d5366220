"""Policy speed on this machine: training samples/s per configuration and ms per decision.

    python benchmarks/bench_policy.py [--configs lowdim,cpu,paper] [--heads ddpm,flow] [--threads 1] [--json]

Uses inputs of the right shapes (the cost does not depend on their values). ``paper`` is timed
forward-only (its training step does not fit a CPU's memory at batch 64); the others time a full
AdamW step. Inference: ``predict_action`` for one observation with 1, 2, 5, 10 and 100 denoising steps
(median of repeats), per generative head.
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


STEPS = (1, 2, 5, 10, 100)


def median_time(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return sorted(times)[len(times) // 2]


def measure(name: str, robot, norm: Normalizer, head: str = "ddpm") -> dict:
    torch.manual_seed(0)
    cfg = preset(name, "kstar", head=head)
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
    ms = {k: 1000 * median_time(lambda k=k: model.predict_action(one, t1, steps=k), 7) for k in STEPS}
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
    parser.add_argument("--heads", default="ddpm,flow")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (evaluation runs with 1)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    robot = load_robot("panda_pair")
    norm = Normalizer(
        robot.workspace_bounds[0].tolist(),
        robot.workspace_bounds[1].tolist(),
        robot.lower.tolist(),
        robot.upper.tolist(),
        [0.0] * STATE_DIM,
        [1.0] * STATE_DIM,
    )
    out = {
        f"{name}/{head}": measure(name, robot, norm, head)
        for name in args.configs.split(",")
        for head in args.heads.split(",")
    }
    if args.json:
        print(json.dumps(out))
        return
    for name, r in out.items():
        ms = r["ms_per_decision"]
        print(
            f"{name:>12}: {r['samples_per_second']:.0f} samples/s ({r['mode']}, batch {r['batch']}), "
            f"{r['parameters'] / 1e6:.2f} M parameters, ms per decision: "
            + ", ".join(f"{k} step{'s' if k > 1 else ''} {ms[k]:.1f}" for k in STEPS)
        )


if __name__ == "__main__":
    main()
