"""The ``kstar`` command line. Every command takes ``--help``; reporting commands take ``--json``
and then print one JSON object on stdout's last line. User errors print one ``error:`` line on
stderr and exit with status 2."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

import numpy as np

from kstar.exceptions import KStarError


def _robot_info(args: argparse.Namespace) -> int:
    from kstar.graph import SpatialTemporalGraph
    from kstar.robots import load_robot

    robot = load_robot(args.name)
    graph = SpatialTemporalGraph(robot, history=args.history, temporal=args.temporal)
    info = {**robot.describe(), **graph.describe()}
    if args.json:
        print(json.dumps(info))
        return 0
    print(f"robot {robot.name}: {robot.n_joints} joints ({robot.dof[0]} + {robot.dof[1]})")
    for arm in info["arms"]:
        print(f"  arm {arm['name']}: {arm['root'] or '(root)'} -> {arm['end']} from {arm['file']}")
    print(f"  {'joint':<28}{'lower':>10}{'upper':>10}")
    for name, lo, hi in zip(info["joints"], info["lower"], info["upper"], strict=True):
        print(f"  {name:<28}{lo:>10.4f}{hi:>10.4f}")
    print(
        f"graph: {info['nodes_per_step']} nodes and {info['spatial_edges']} edges per step; "
        f"T={info['history']}: {info['nodes']} nodes, {info['spatial_temporal_spatial_edges']} spatial + "
        f"{info['temporal_edges']} temporal ({info['temporal_mode']}) edges; node features {info['node_dim']}"
    )
    return 0


def _expert(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from kstar.sim.expert import run_expert_episode
    from kstar.sim.tasks import make_env, task_class

    task_class(args.task)  # unknown task: one line, before building anything
    if args.episodes < 1:
        raise KStarError(f"--episodes must be at least 1, got {args.episodes}")
    env = make_env(args.task, seed=args.seed)
    recorder = None
    if args.video:
        from kstar.sim.video import VideoRecorder

        recorder = VideoRecorder(env)
    results = []
    bar = tqdm(
        range(args.seed, args.seed + args.episodes),
        desc=f"expert {args.task}",
        unit="ep",
        disable=args.quiet,
        file=sys.stderr,
    )
    for i, seed in enumerate(bar):
        hook = recorder.capture if recorder is not None and i < args.video_episodes else None
        results.append(run_expert_episode(env, seed, on_step=hook))
        bar.set_postfix(success=f"{np.mean([r.success for r in results]):.0%}")
    env.close()
    summary = {
        "task": args.task,
        "episodes": len(results),
        "seed": args.seed,
        "success_rate": float(np.mean([r.success for r in results])),
        "seconds_per_episode": float(np.mean([r.wall_seconds for r in results])),
        "sim_seconds_per_episode": float(np.mean([r.sim_seconds for r in results])),
        "decisions_per_episode": float(np.mean([r.decisions for r in results])),
        "ik_failures": int(sum(r.ik_failures for r in results)),
        "arm_contacts": int(sum(r.arm_contact_decisions for r in results)),
        "failures": [{"seed": r.seed, "reason": r.reason} for r in results if not r.success],
    }
    if recorder is not None:
        summary["video"] = str(recorder.save(args.video))
    if args.json:
        summary["per_episode"] = [r.to_dict() for r in results]
        print(json.dumps(summary))
    else:
        print(
            f"{args.task}: {summary['success_rate']:.0%} success over {len(results)} episodes "
            f"(seeds {args.seed}..{args.seed + args.episodes - 1}), "
            f"{summary['seconds_per_episode']:.2f} s per episode, "
            f"{summary['ik_failures']} IK failures, {summary['arm_contacts']} decisions with arm-arm contact"
        )
        for f in summary["failures"]:
            print(f"  seed {f['seed']}: {f['reason']}")
        if recorder is not None:
            print(f"video: {summary['video']}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="kstar", description="KStar Diffuser: bimanual manipulation learning.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    robot = sub.add_parser("robot", help="inspect bimanual robots", description="Inspect bimanual robots.")
    robot_sub = robot.add_subparsers(dest="robot_command", required=True, metavar="SUBCOMMAND")
    info = robot_sub.add_parser(
        "info",
        help="joints, limits and graph sizes of a robot",
        description="Joints, limits, base poses and spatial-temporal graph sizes of a robot.",
    )
    info.add_argument("name", metavar="NAME", help="a built-in robot (panda_pair, aloha) or a .json/.toml description")
    info.add_argument("--history", type=int, default=3, help="graph steps T (current + history; default 3)")
    info.add_argument(
        "--temporal",
        choices=("all_pairs", "consecutive"),
        default="all_pairs",
        help="temporal edges: every pair of steps (paper Eq. 3, default) or consecutive steps",
    )
    info.add_argument("--json", action="store_true", help="print one JSON object")
    info.set_defaults(func=_robot_info)

    expert = sub.add_parser(
        "expert",
        help="run a task's scripted expert",
        description="Run a task's scripted expert on seeds S..S+N-1 and report its success rate.",
    )
    expert.add_argument("--task", required=True, help="push_box, lift_ball, handover_item_easy, ...")
    expert.add_argument("--episodes", type=int, default=10, help="number of episodes (default 10)")
    expert.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    expert.add_argument("--video", metavar="PATH", help="write an MP4 of the first episode(s) here")
    expert.add_argument("--video-episodes", type=int, default=1, help="episodes in the video (default 1)")
    expert.add_argument("--json", action="store_true", help="print one JSON object")
    expert.add_argument("--quiet", action="store_true", help="no progress bar")
    expert.set_defaults(func=_expert)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KStarError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
