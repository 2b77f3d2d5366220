"""Speed of the robot-structure branch on this machine: FK, graph construction and the GCN forward.

    python benchmarks/bench_graph.py [--robot panda_pair] [--batch 64] [--history 3] [--json]

Reports milliseconds per call (median of repeats, after warm-up) for a batch of joint histories
``[B, T, n]``: batched FK, node features, the 4-layer GCN, and the whole ``RobotGraphEncoder``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import numpy as np
import torch

from kstar.graph import RobotGraphEncoder, SpatialTemporalGraph
from kstar.robots import load_robot


def _ms(fn, repeats: int) -> float:
    for _ in range(5):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="panda_pair")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--history", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    torch.manual_seed(0)
    robot = load_robot(args.robot)
    graph = SpatialTemporalGraph(robot, history=args.history)
    encoder = RobotGraphEncoder(graph).eval()
    q = robot.sample_joints(args.batch * args.history, np.random.default_rng(0))
    q = torch.as_tensor(q, dtype=torch.float32).reshape(args.batch, args.history, robot.n_joints)
    with torch.no_grad():
        positions = robot.forward_kinematics(q).joint_positions
        feats = graph.node_features(positions)
        adj = graph.batch_adjacency(args.batch)
        result = {
            "robot": args.robot,
            "batch": args.batch,
            "history": args.history,
            "nodes": graph.num_nodes,
            "edges": graph.num_edges,
            "fk_ms": _ms(lambda: robot.forward_kinematics(q), args.repeats),
            "node_features_ms": _ms(lambda: graph.node_features(positions), args.repeats),
            "gcn_ms": _ms(lambda: encoder.gcn(feats, adj), args.repeats),
            "graph_and_gcn_ms": _ms(lambda: encoder(q), args.repeats),
        }
    q.requires_grad_(True)
    result["graph_and_gcn_fwd_bwd_ms"] = _ms(lambda: encoder(q).sum().backward(), args.repeats)
    result["threads"] = torch.get_num_threads()
    result["machine"] = platform.processor() or platform.machine()
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:>26}: {value:.2f}" if isinstance(value, float) else f"{key:>26}: {value}")


if __name__ == "__main__":
    main()
