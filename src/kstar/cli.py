"""The ``kstar`` command line. Every command takes ``--help``; reporting commands take ``--json``
and then print one JSON object on stdout's last line. User errors print one ``error:`` line on
stderr and exit with status 2."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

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
