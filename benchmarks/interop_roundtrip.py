"""Store -> LeRobotDataset -> store on a full-size store: time, size, and what the video codec costs (issue 62).

Exports ``--store`` (every episode) in each format, imports each export back, checks every non-RGB array
bit for bit (joints, velocities, grippers, tool poses, actions, keyframes, frame steps, depth,
calibration) and measures the RGB error the codec leaves: mean, p99 and max absolute difference in
levels of 255, per camera, over every stored frame. Writes ``--out``.json and ``--out``.md.

    python benchmarks/interop_roundtrip.py --store outputs/search/data/handover_item_easy_rgbd96 \
        --work /tmp/interop --out docs/results/interop
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np

from kstar.data.store import EpisodeStore
from kstar.interop.export import FORMATS, export_store
from kstar.interop.importer import import_dataset
from kstar.interop.video import DEFAULT_CODEC, DEFAULT_CRF
from kstar.provenance import code_commit


def compare(a: Path, b: Path) -> dict:
    """Non-RGB mismatches (names) and the RGB error per camera of store ``b`` against ``a``."""
    sa, sb = EpisodeStore.open(a), EpisodeStore.open(b)
    mismatched: set[str] = set()
    hist: dict[str, np.ndarray] = {c: np.zeros(256, dtype=np.int64) for c in sa.meta["cameras"]}
    for na, nb in zip(sa.episode_names(), sb.episode_names(), strict=True):
        ea, eb = sa.read(na), sb.read(nb)
        for k in ea.steps:
            if not np.array_equal(ea.steps[k], eb.steps[k]):
                mismatched.add(k)
        for k in ("keyframes", "frame_steps"):
            if not np.array_equal(getattr(ea, k), getattr(eb, k)):
                mismatched.add(k)
        if (ea.seed, ea.instruction) != (eb.seed, eb.instruction):
            mismatched.add("seed/instruction")
        for cam in hist:
            for k in ("depth", "extrinsics", "intrinsics"):
                if not np.array_equal(ea.cameras[cam][k], eb.cameras[cam][k]):
                    mismatched.add(f"{cam}/{k}")
            err = np.abs(ea.cameras[cam]["rgb"].astype(np.int16) - eb.cameras[cam]["rgb"].astype(np.int16))
            hist[cam] += np.bincount(err.ravel(), minlength=256)
    rgb = {}
    for cam, h in hist.items():
        cdf = np.cumsum(h) / h.sum()
        rgb[cam] = {
            "mean": float((np.arange(256) * h).sum() / h.sum()),
            "p99": int(np.searchsorted(cdf, 0.99)),
            "max": int(np.flatnonzero(h)[-1]),
            "exact_fraction": float(h[0] / h.sum()),
        }
    return {"mismatched": sorted(mismatched), "rgb_error": rgb}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", required=True)
    ap.add_argument("--work", required=True, help="scratch folder for the exports and imports (emptied)")
    ap.add_argument("--out", default="docs/results/interop", help="results, without suffix")
    args = ap.parse_args()
    work = Path(args.work)
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    store = EpisodeStore.open(args.store)
    rows = []
    for fmt in FORMATS:
        t = time.perf_counter()
        ex = export_store(args.store, work / fmt, fmt)
        t_export = time.perf_counter() - t
        t = time.perf_counter()
        im = import_dataset(work / fmt, work / f"{fmt}_back", store.meta["robot"])
        t_import = time.perf_counter() - t
        row = {
            "format": fmt,
            "episodes": ex.episodes,
            "frames": ex.frames,
            "export_s": round(t_export, 1),
            "import_s": round(t_import, 1),
            "dataset_mb": round(ex.bytes / 2**20, 1),
            "store_mb": round(store.nbytes() / 2**20, 1),
            **compare(Path(args.store), work / f"{fmt}_back"),
        }
        assert im.frames == ex.frames
        rows.append(row)
        print(json.dumps(row))
    result = {
        "store": args.store,
        "task": store.meta["task"],
        "cameras": store.meta["cameras"],
        "image_size": store.meta["image_size"],
        "codec": DEFAULT_CODEC,
        "crf": DEFAULT_CRF,
        "commit": code_commit(),
        "command": f"python benchmarks/interop_roundtrip.py --store {args.store} --work {args.work} --out {args.out}",
        "results": rows,
    }
    Path(args.out).with_suffix(".json").write_text(json.dumps(result, indent=2))
    lines = [
        "# LeRobotDataset round trip (store -> export -> import)",
        "",
        f"`{result['command']}` at commit {result['commit']}: {store.meta['task']}, {rows[0]['episodes']} episodes, "
        f"{rows[0]['frames']} control steps, cameras {', '.join(store.meta['cameras'])} at {store.meta['image_size']} "
        f"px, video {DEFAULT_CODEC} crf {DEFAULT_CRF}, one core shared with a training job.",
        "",
        "| format | export (s) | import (s) | dataset MB | store MB | arrays not bit-exact "
        "| RGB error mean / p99 / max "
        "(levels of 255), per camera |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        err = "; ".join(f"{c} {e['mean']:.2f} / {e['p99']} / {e['max']}" for c, e in r["rgb_error"].items())
        lines.append(
            f"| {r['format']} | {r['export_s']} | {r['import_s']} | {r['dataset_mb']} | {r['store_mb']} | "
            f"{', '.join(r['mismatched']) or 'none'} | {err} |"
        )
    Path(args.out).with_suffix(".md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
