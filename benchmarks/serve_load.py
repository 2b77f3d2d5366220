"""Serving latency and a load test of ``kstar serve`` through openpi's own client (issue 62).

1. **Latency**: one client, ``--requests`` decisions of a real episode's observations (the simulator's
   cameras at the policy's size), over loopback; p50 / p99 of the client's round trip, beside the
   server's own inference time and the in-process ``predict_action`` on the same inputs.
2. **Load**: ``--clients`` connections at once, ``--requests`` each (a reset every 5 requests, each
   connection its own seeds and joints); every reply is checked against the one the same sequence gives
   on its own (computed in process, no network), so a dropped or crossed reply fails the run.

    python benchmarks/serve_load.py --checkpoint RUN --task handover_item_easy [--out docs/results/serving]
"""

from __future__ import annotations

import argparse
import json
import os
import threading
import time
from pathlib import Path

import numpy as np
import torch

from kstar.policy import load_policy
from kstar.provenance import code_commit
from kstar.serve import BackgroundServer, PolicyServer, Session, connect, snapshot_request
from kstar.sim.tasks import make_env


def percentiles(ms: list[float]) -> dict:
    a = np.asarray(ms)
    return {"p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)), "mean_ms": float(a.mean())}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--task", required=True)
    ap.add_argument("--requests", type=int, default=200)
    ap.add_argument("--clients", type=int, default=4)
    ap.add_argument("--seed", type=int, default=150000, help="the scene the observations come from (development band)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default="docs/results/serving")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    policy = load_policy(args.checkpoint)
    server = PolicyServer(policy, args.checkpoint)
    meta = server.metadata()
    env = make_env(args.task, seed=args.seed, image_size=meta["image_size"] or 128)
    requests = []
    for k in range(args.requests):  # a real scene's observations; the arms moved a little between them
        env.reset(args.seed + k // 25)
        requests.append(snapshot_request(env, meta, reset=k % 25 == 0, seed=args.seed + k // 25))
    env.close()

    # in process: the same inputs, no network
    local, session = [], Session()
    for r in requests:
        t0 = time.perf_counter()
        server.infer(r, session)
        local.append(1000 * (time.perf_counter() - t0))

    with BackgroundServer(server) as bg:
        client = connect(bg.uri)
        rtt, infer = [], []
        for r in requests:
            t0 = time.perf_counter()
            reply = client.infer(r)
            rtt.append(1000 * (time.perf_counter() - t0))
            infer.append(reply["server_timing"]["infer_ms"])

        def sequence(c: int) -> list[dict]:
            out = []
            for k, r in enumerate(requests):
                q = {**r, "observation/joint_positions": r["observation/joint_positions"] + 0.01 * (c + 1)}
                q.pop("reset", None), q.pop("seed", None)
                if k % 5 == 0:
                    q.update(reset=True, seed=1000 * c + k)
                out.append(q)
            return out

        expected = {}
        for c in range(args.clients):
            s = Session()
            expected[c] = [server.infer(q, s)["actions"] for q in sequence(c)]
        got: dict[int, list] = {}
        lat: dict[int, list] = {}
        errors: list[str] = []

        def run_client(c: int) -> None:
            try:
                cl = connect(bg.uri)
                got[c], lat[c] = [], []
                for q in sequence(c):
                    t0 = time.perf_counter()
                    got[c].append(cl.infer(q)["actions"])
                    lat[c].append(1000 * (time.perf_counter() - t0))
            except Exception as exc:  # reported in the results
                errors.append(f"client {c}: {type(exc).__name__}: {exc}")

        t0 = time.perf_counter()
        threads = [threading.Thread(target=run_client, args=(c,)) for c in range(args.clients)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(600)
        wall = time.perf_counter() - t0
    dropped = sum(args.requests - len(got.get(c, [])) for c in range(args.clients))
    crossed = sum(not np.array_equal(a, b) for c in got for a, b in zip(got[c], expected[c], strict=False))
    result = {
        "checkpoint": args.checkpoint,
        "task": args.task,
        "policy": meta["policy"],
        "cameras": meta["cameras"],
        "image_size": meta["image_size"],
        "torch_threads": args.threads,
        "cpus": os.cpu_count(),
        "commit": code_commit(),
        "single_client": {
            "requests": args.requests,
            "round_trip": percentiles(rtt),
            "server_infer": percentiles(infer),
            "in_process": percentiles(local),
        },
        "load": {
            "clients": args.clients,
            "requests_each": args.requests,
            "wall_seconds": wall,
            "replies_per_second": sum(len(v) for v in got.values()) / wall,
            "round_trip": percentiles([x for v in lat.values() for x in v]) if lat else {},
            "dropped": dropped,
            "crossed": crossed,
            "errors": errors,
        },
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "serving.json").write_text(json.dumps(result, indent=1))
    print(json.dumps(result, indent=1))
    return 0 if not (dropped or crossed or errors) else 1


if __name__ == "__main__":
    raise SystemExit(main())
