"""The keyframe oracle: each demonstration's own keyframes executed by the evaluation's executor, exact or
perturbed. How precisely must a decision place its target for the task to succeed?

    python benchmarks/keyframe_oracle.py STORE [--run RUN] [--noise 0,1,2,4] [--bias-from OPEN_LOOP.json] [--json]

For every episode of ``STORE`` (its seed, so the scene is the demonstration's), resets the task and
executes the demonstration's commanded keyframe targets (tool-tip pose and gripper of both arms, in
order) through :class:`kstar.sim.executor.PoseExecutor` with the evaluation's IK seed (``current``),
as the closed loop executes a policy's decisions. Exact, this is the success a perfect next-best-pose
policy gets (the keyframe abstraction's ceiling, with the executor's motion between keyframes instead
of the expert's). The keyframes are PerAct2's, or with ``--run`` the ones that run's policy was trained
to decide at (its config's ``keyframe_merge``: close keyframes merged), so that decision k here is decision
k of the closed loop and of ``open_loop.py --by-decision``. Perturbed:

- ``--noise S``: every target position moved by independent Gaussian noise of ``S`` cm per axis
  (a comma list gives a curve; the noise draw is seeded by the episode seed and ``S``); ``--axes``
  (e.g. ``z``), ``--arms`` and ``--decisions`` (e.g. ``5,6``) restrict it, to find what is sensitive;
- ``--bias-from J``: every target moved by a policy's mean signed error per decision and arm, from
  ``benchmarks/open_loop.py --by-decision --json`` on held-out demos (``J``): does the policy's
  systematic error alone make the task fail?
- ``--offset D:A:dx,dy,dz``: a fixed offset (cm) of arm ``A``'s targets at decisions ``D`` (``5,6:0:0,0,0.2``
  raises the broom by 2 mm for the stroke), added to the bias; repeat it for several.

``--query`` (with ``--run``): before each decision, the run's policy is also asked what it would do at
the state the oracle reached (rendered and observed as the closed loop does, its sampler generator
seeded by the episode seed); ``query`` reports per decision and arm the signed error (cm) of its
prediction from the demonstration's target. Beside ``open_loop.py --by-decision`` (the same policy on
the demonstration's own recorded states) this separates an error the policy makes on the expert's
states from one it makes on the states the evaluation's executor reaches for the same targets.

Without ``--query`` no camera is rendered: a few seconds per episode on one core.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from kstar.data.keyframes import drop_start_keyframes, merge_close_keyframes
from kstar.data.store import Episode, EpisodeStore
from kstar.exceptions import KStarError
from kstar.policy.agent import observation
from kstar.policy.config import PolicyConfig
from kstar.sim.executor import ArmCommand, PoseExecutor
from kstar.sim.mujoco_task import MujocoTask
from kstar.sim.tasks import make_env
from kstar.stats import wilson_interval


def load_demos(path: Path, episodes: int | None = None) -> tuple[list[Episode], str, MujocoTask]:
    """The first ``episodes`` complete demonstrations of the store at ``path`` (no camera frames), its task,
    and that task's environment to replay them in; a bad store or count exits with a one-line message."""
    if episodes is not None and episodes < 1:
        raise SystemExit(f"--episodes must be at least 1, got {episodes}")
    try:
        store = EpisodeStore.open(path)
    except KStarError as exc:
        raise SystemExit(str(exc)) from None
    names = store.episode_names()[:episodes]
    if not names:
        raise SystemExit(f"{path}: no complete episode; collect demos first (kstar collect)")
    demos = [store.read(n, cameras=False) for n in names]
    task = store.meta["task"]
    return demos, task, make_env(task, seed=demos[0].seed, image_size=int(store.meta.get("image_size", 96)))


def load_bias(path: Path) -> dict[int, np.ndarray]:
    """Decision -> ``[2, 3]`` mean signed error (m) from an ``open_loop.py --by-decision --json`` file."""
    try:
        rows = json.loads(path.read_text()).get("by_decision")
    except (OSError, ValueError) as exc:
        raise SystemExit(f"--bias-from {path}: not a readable JSON file ({exc})") from None
    if not rows:
        raise SystemExit(f"{path}: no by_decision rows; run benchmarks/open_loop.py with --by-decision --json")
    return {r["decision"]: np.asarray([a["error_mean_cm"] for a in r["arms"]]) / 100 for r in rows}


def decision_keyframes(demo: Episode, merge: float = 0.0, merge_start: bool = False) -> np.ndarray:
    """The demo's keyframes, merged as a policy config's ``keyframe_merge`` (m) and ``keyframe_merge_start`` ask."""
    keys = demo.keyframes
    if merge > 0:
        tips, grips = demo.steps["tool_poses"][..., :3], demo.steps["gripper_open"]
        keys = merge_close_keyframes(keys, tips, grips, merge)
        if merge_start:
            keys = drop_start_keyframes(keys, tips, grips, merge)
    return np.asarray(keys, dtype=np.int64)


def parse_offset(text: str) -> dict[int, np.ndarray]:
    """``"5,6:0:0,0,0.2"`` -> decision -> ``[2, 3]`` offset (m): arm 0 raised 2 mm at decisions 5 and 6."""
    try:
        decisions, arm, xyz = text.split(":")
        if arm not in ("0", "1"):
            raise ValueError(arm)
        d = np.zeros((2, 3))
        d[int(arm)] = [float(v) / 100 for v in xyz.split(",")]
        keys = [int(k) for k in decisions.split(",")]
        if min(keys) < 0:
            raise ValueError(decisions)
        return {k: d for k in keys}
    except (ValueError, IndexError):
        raise SystemExit(f"--offset takes DECISIONS:ARM:dx,dy,dz in cm (e.g. 5,6:0:0,0,0.2), got {text!r}") from None


def episode(
    env,
    demo: Episode,
    keys: np.ndarray,
    noise_cm: float = 0.0,
    bias: dict | None = None,
    policy=None,
    mask: np.ndarray | None = None,
    decisions_noised: set[int] | None = None,
) -> dict:
    """Execute ``demo``'s keyframes ``keys`` on ``env`` reset to its seed: success, decisions, IK failures;
    with ``policy``, its prediction's error at each decision (``query_error_cm [decisions, 2, 3]``).
    ``mask [2, 3]`` (arms, axes) and ``decisions_noised`` restrict the noise."""
    mask = np.ones((2, 3)) if mask is None else mask
    env.reset(demo.seed)
    history: list[np.ndarray] = []
    frames: list = []
    query = []
    if policy is not None:
        text = policy.text.encode([env.instruction])
        gen = torch.Generator().manual_seed(demo.seed)
    executor = PoseExecutor(env)
    rng = np.random.default_rng([demo.seed, int(round(noise_cm * 1000))])
    poses, grip = demo.steps["commanded_tool_poses"], demo.steps["gripper_open"]
    failed = decisions = 0
    for k, step in enumerate(keys):
        if policy is not None:
            with torch.inference_mode():
                pred = policy.model.predict_action(observation(policy, env, history, frames), text, generator=gen)
            history.append(env.joint_positions().astype(np.float32))
            query.append(((pred["pos"][0, 0].double().numpy() - poses[step][:, :3]) * 100).round(2).tolist())
        noise = rng.normal(0.0, noise_cm / 100, size=(2, 3)) * mask
        if decisions_noised is not None and k not in decisions_noised:
            noise = 0.0
        pos = poses[step][:, :3].astype(float) + noise
        if bias is not None:
            pos = pos + bias.get(k, 0.0)
        commands = [ArmCommand(pos[a], poses[step][a, 3:] / np.linalg.norm(poses[step][a, 3:]), bool(grip[step][a]))
                    for a in range(2)]  # fmt: skip
        report = executor.execute(commands)
        decisions += 1
        failed += int(report.ik_failures > 0)
        if env.succeeded:
            break
    out = {
        "seed": demo.seed,
        "success": bool(env.succeeded),
        "decisions": decisions,
        "ik_failure_decisions": failed,
        "furthest_phase": env.furthest_phase,
    }
    if policy is not None:
        out["query_error_cm"] = query
    return out


def query_summary(eps: list[dict]) -> list[dict]:
    """Per decision and arm: the mean and std over episodes of the policy's signed error (cm) at the
    oracle's states, and the mean distance."""
    rows = []
    for k in range(max(len(e["query_error_cm"]) for e in eps)):
        err = np.asarray([e["query_error_cm"][k] for e in eps if len(e["query_error_cm"]) > k])  # [n, 2, 3]
        arms = [
            {
                "error_mean_cm": err[:, a].mean(0).round(2).tolist(),
                "error_std_cm": err[:, a].std(0).round(2).tolist(),
                "distance_mean_cm": float(np.linalg.norm(err[:, a], axis=-1).mean().round(2)),
            }
            for a in range(2)
        ]
        rows.append({"decision": k, "states": len(err), "arms": arms})
    return rows


def summary(eps: list[dict]) -> dict:
    n, k = len(eps), sum(e["success"] for e in eps)
    extra = {"query": query_summary(eps)} if "query_error_cm" in eps[0] else {}
    return {
        **extra,
        "episodes": n,
        "successes": k,
        "success_rate": k / n,
        "ci95": [round(x, 3) for x in wilson_interval(k, n)],
        "ik_failure_decisions": sum(e["ik_failure_decisions"] for e in eps),
        "failed_seeds": [e["seed"] for e in eps if not e["success"]],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("store", type=Path, help="a demonstration store (kstar collect)")
    parser.add_argument("--run", type=Path, help="decide at the keyframes this trained run's config merges")
    parser.add_argument("--noise", default="0", help="comma-separated Gaussian noise per axis, cm (default 0)")
    parser.add_argument("--axes", default="xyz", help="the axes --noise moves (default xyz)")
    parser.add_argument("--arms", default="0,1", help="the arms --noise moves (default 0,1)")
    parser.add_argument("--decisions", help="comma-separated decisions --noise moves (default all)")
    parser.add_argument("--bias-from", type=Path, help="open_loop.py --by-decision --json output: add its bias")
    parser.add_argument("--query", action="store_true", help="ask --run's policy at every decision too")
    parser.add_argument(
        "--offset", action="append", default=[], help="DECISIONS:ARM:dx,dy,dz (cm) added there, e.g. 5,6:0:0,0,0.2"
    )
    parser.add_argument("--episodes", type=int, default=None, help="only the store's first N episodes")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    try:
        levels = [float(x) for x in args.noise.split(",") if x.strip()]
    except ValueError:
        raise SystemExit(f"--noise takes comma-separated numbers (cm), got {args.noise!r}") from None
    if not levels or min(levels) < 0:
        raise SystemExit(f"--noise takes numbers >= 0 (cm), got {args.noise!r}")
    if not args.axes or set(args.axes) - set("xyz"):
        raise SystemExit(f"--axes takes letters of xyz, got {args.axes!r}")
    try:
        arms = {int(a) for a in args.arms.split(",")}
        noised = {int(k) for k in args.decisions.split(",")} if args.decisions else None
    except ValueError:
        raise SystemExit("--arms and --decisions take comma-separated integers") from None
    if arms - {0, 1}:
        raise SystemExit(f"--arms takes 0 and/or 1, got {args.arms!r}")
    mask = np.asarray([[float(a in arms and c in args.axes) for c in "xyz"] for a in range(2)])
    if args.bias_from and not args.run:
        raise SystemExit("--bias-from counts a policy's decisions: pass that policy's run with --run")
    demos, task, env = load_demos(args.store, args.episodes)
    bias = load_bias(args.bias_from) if args.bias_from else None
    for text in args.offset:
        offset = parse_offset(text)
        bias = {k: (bias or {}).get(k, 0.0) + offset.get(k, 0.0) for k in set(bias or {}) | set(offset)}
    merge, merge_start = 0.0, False
    if args.run:
        try:
            cfg = json.loads((args.run / "config.json").read_text())
        except (OSError, ValueError) as exc:
            raise SystemExit(f"{args.run}: no readable config.json ({exc}); pass a trained run directory") from None
        defaults = PolicyConfig()  # a config written before these keys existed: the defaults it ran with
        merge = float(cfg.get("keyframe_merge", defaults.keyframe_merge))
        merge_start = bool(cfg.get("keyframe_merge_start", defaults.keyframe_merge_start))
    keys = [decision_keyframes(d, merge, merge_start) for d in demos]
    policy = None
    if args.query:
        if not args.run:
            raise SystemExit("--query asks a trained policy: pass its run directory with --run")
        from kstar.policy import load_policy

        policy = load_policy(args.run)
        policy.model.eval()
    rows = []
    for s in levels:
        eps = []
        for i, demo in enumerate(demos):
            eps.append(episode(env, demo, keys[i], s, bias, policy, mask, noised))
            if not args.json:
                e = eps[-1]
                print(f"noise {s} cm [{i + 1}/{len(demos)}] seed {demo.seed}: "
                      f"{'success' if e['success'] else 'failure'} in {e['decisions']}", flush=True)  # fmt: skip
        rows.append({"noise_cm": s, **summary(eps), "per_episode": eps})
    env.close()
    out = {
        "store": str(args.store),
        "task": task,
        "run": str(args.run) if args.run else None,
        "keyframe_merge": merge,
        "decisions_per_demo": [len(k) for k in keys],
        "noise_axes": args.axes,
        "noise_arms": sorted(arms),
        "noise_decisions": sorted(noised) if noised is not None else "all",
        "bias_from": str(args.bias_from) if args.bias_from else None,
        "offset": ";".join(args.offset) or None,
        "levels": rows,
    }
    if args.json:
        print(json.dumps(out))
        return
    for r in rows:
        lo, hi = r["ci95"]
        print(f"noise {r['noise_cm']} cm{' + bias' if bias else ''}: success {r['successes']}/{r['episodes']} "
              f"[{lo:.0%}, {hi:.0%}], IK-failure decisions {r['ik_failure_decisions']}")  # fmt: skip


if __name__ == "__main__":
    main()
