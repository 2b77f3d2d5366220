"""What an IK failure should do: the evaluation's rule against two alternatives, on the same episodes.

    python benchmarks/ik_fallback.py RUN TASK --mode stay|resample|best-effort [--episodes 100] [--trace] [--json]

``docs/results/ik_stuck/`` found that KStar's sweep failures are all IK-stuck: the policy asks for a broom
pose a few cm out of reach, the executor keeps the arm where it is (RLBench2's rule, which
:class:`kstar.sim.executor.PoseExecutor` follows), the next observation is the same, and so is the next
decision, until the 25 decisions are spent. This replays the closed loop of
``kstar.rollout.rollout`` (same observation, sampler generator, executor and IK seed
``current``) under one of three rules for a decision whose IK fails for some arm:

- ``stay``: the evaluation's rule (the arm stays; a check that the replay matches the evaluation);
- ``resample``: draw up to ``--samples`` decisions from the diffusion head (the generator goes on, so each
  is a new noise sample) and execute the first whose targets both arms reach; if none does, the first;
- ``best-effort``: move a failing arm to the executor's best IK solution when it ends within
  ``--tolerance`` m of the target (the nearest pose the arm reaches), else stay.

The rules other than ``stay`` are not what the tables evaluate (``kstar.sim`` is frozen at the tables' tag
while they fill); this measures whether one of them is worth making the executor's. One core; about as
long as the evaluation of those episodes.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from kstar.policy import load_policy
from kstar.policy.agent import observation
from kstar.protocol import MAX_DECISIONS
from kstar.robots.transforms import quat_to_matrix
from kstar.sim.executor import ArmCommand, PoseExecutor
from kstar.sim.tasks import make_env
from kstar.stats import wilson_interval


class BestEffortExecutor(PoseExecutor):
    """:class:`PoseExecutor`, except that an arm whose IK fails moves to the best solution found when that
    ends within ``tolerance`` m of the target (still counted as an IK failure)."""

    tolerance = 0.10  # m; set per instance by :func:`episode`

    def plan(self, arm, qpos, cur, cmd, joint_seed=None):
        path, failed = super().plan(arm, qpos, cur, cmd, joint_seed)
        if failed:
            best = self.iks[arm].solve(qpos, np.asarray(cmd.pos, float), quat_to_matrix(cmd.quat),
                                       self._seeds(arm, cur, joint_seed))  # fmt: skip
            if best.pos_error < self.tolerance:
                path = np.asarray([cur, best.q])
        return path, failed


def _commands(pred: dict) -> list[ArmCommand]:
    pos, quat = pred["pos"][0, 0].double().numpy(), pred["quat"][0, 0].double().numpy()
    return [
        ArmCommand(pos[a], quat[a] / np.linalg.norm(quat[a]), bool(pred["gripper_open"][0, 0, a])) for a in range(2)
    ]


def _reachable(executor: PoseExecutor, commands: list[ArmCommand]) -> bool:
    env = executor.env
    q0, qpos = env.q_target.copy(), env.mj_data.qpos.copy()
    return not any(executor.plan(a, qpos, q0[env.arm_slice(a)], c)[1] for a, c in enumerate(commands))


def episode(policy, env, seed: int, mode: str, samples: int, trace: bool = False, tolerance: float = 0.10) -> dict:
    """One episode under ``mode`` (module docstring): success, decisions, decisions with an IK failure, and
    how many extra samples ``resample`` drew; ``trace``: per decision, the targets, the tool-tip positions
    reached, whether each arm's IK failed, the task's furthest phase so far, and every object's pose
    (position, wxyz quaternion) after the decision."""
    start = time.perf_counter()
    env.reset(seed)
    executor = BestEffortExecutor(env) if mode == "best-effort" else PoseExecutor(env)
    executor.tolerance = tolerance  # best-effort only
    text = policy.text.encode([env.instruction])
    gen = torch.Generator().manual_seed(seed)
    history: list[np.ndarray] = []
    frames: list = []
    decisions = failed = extra = 0
    steps: list[dict] = []
    for _ in range(MAX_DECISIONS):
        batch = observation(policy, env, history, frames)
        with torch.inference_mode():
            commands = _commands(policy.model.predict_action(batch, text, generator=gen))
            if mode == "resample" and not _reachable(executor, commands):
                for _ in range(samples - 1):
                    extra += 1
                    other = _commands(policy.model.predict_action(batch, text, generator=gen))
                    if _reachable(executor, other):
                        commands = other
                        break
        history.append(env.joint_positions().astype(np.float32))
        decisions += 1
        report = executor.execute(commands)
        failed += int(report.ik_failures > 0)
        if trace:
            steps.append({
                "target": [[round(float(x), 3) for x in c.pos] for c in commands],
                "reached": [[round(float(x), 3) for x in p[:3]] for p in env.tool_poses()],
                "ik_failed": [a.ik_failed for a in report.arms], "furthest_phase": env.furthest_phase,
                "objects": {n: [round(float(x), 4) for x in v] for n, v in env.object_poses().items()},
            })  # fmt: skip
        if env.succeeded:
            break
    return {"seed": seed, "success": bool(env.succeeded), "decisions": decisions, "ik_failure_decisions": failed,
            "extra_samples": extra, "wall_seconds": round(time.perf_counter() - start, 2),
            **({"trace": steps} if trace else {})}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a trained run directory (its exported weights are loaded)")
    parser.add_argument("task")
    parser.add_argument("--mode", choices=("stay", "resample", "best-effort"), required=True)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=100000, help="the first evaluation episode seed")
    parser.add_argument("--seeds", help="comma-separated episode seeds instead of --episodes/--seed")
    parser.add_argument("--samples", type=int, default=8, help="resample: most decisions drawn per step")
    parser.add_argument("--tolerance", type=float, default=0.10, help="best-effort: farthest move target (m)")
    parser.add_argument("--trace", action="store_true", help="per decision: targets, poses reached, phase, objects")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")] if args.seeds else range(args.seed, args.seed + args.episodes)
    policy = load_policy(args.run)
    policy.model.eval()
    env = make_env(args.task, image_size=policy.config.image_size)
    eps = []
    for i, s in enumerate(seeds):
        eps.append(episode(policy, env, s, args.mode, args.samples, args.trace, args.tolerance))
        if not args.json:
            e = eps[-1]
            print(f"[{i + 1}/{len(seeds)}] seed {s}: {'success' if e['success'] else 'failure'}, "
                  f"{e['decisions']} decisions, {e['ik_failure_decisions']} with IK failures", flush=True)  # fmt: skip
    env.close()
    n, k = len(eps), sum(e["success"] for e in eps)
    decisions = sum(e["decisions"] for e in eps)
    summary = {
        "run": str(args.run), "task": args.task, "mode": args.mode, "samples": args.samples,
        "tolerance": args.tolerance, "episodes": n, "success_rate": k / n,
        "ci95": [round(x, 3) for x in wilson_interval(k, n)],
        "ik_failure_rate": sum(e["ik_failure_decisions"] for e in eps) / max(decisions, 1),
        "decisions_per_episode": decisions / n, "per_episode": eps,
    }  # fmt: skip
    if args.json:
        print(json.dumps(summary))
        return
    print(f"{args.mode}: success {k}/{n} [{summary['ci95'][0]:.0%}, {summary['ci95'][1]:.0%}], "
          f"IK failures {summary['ik_failure_rate']:.1%} of decisions, {summary['decisions_per_episode']:.1f} "
          "decisions/episode")  # fmt: skip


if __name__ == "__main__":
    main()
