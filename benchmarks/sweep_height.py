"""sweep_dustpan: the broom head's height at the stroke against success, and the keyframe oracle's tolerance.

    python benchmarks/sweep_height.py TRACE.json [--oracle docs/results/keyframe_oracle] [--demos STORE]
                                      [--plot out.png] [--json]

``TRACE.json`` is ``benchmarks/ik_fallback.py RUN sweep_dustpan --mode stay --trace --json`` (the closed
loop as evaluated, with every object's pose after each decision). Per episode, after the decision that
starts the stroke (the one before the first whose broom target passes y = 0, the middle of the sweep;
policies merge decisions differently, so it is found, not fixed): how far above the table the broom
head's bottom is, where the hand holds the broom (the tool tip's height above the head), and success.
``--demos STORE`` measures the same in demonstrations (keyframes merged as the tables' policies merge
them: 1 cm, the start's dropped). ``--oracle`` adds the keyframe oracle's results
(``benchmarks/keyframe_oracle.py``: the demos' keyframes with noise or offsets) to the JSON and the plot.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from kstar.sim.tasks.sweep_dustpan import HEAD, T


def stroke_start(targets_y: list[float]) -> int | None:
    """The decision before the first whose broom target passes y = 0 (the stroke's end), or None."""
    k = next((i for i, y in enumerate(targets_y) if y > 0), None)
    return k - 1 if k else None


def episodes(trace: dict) -> list[dict]:
    rows = []
    for ep in trace["per_episode"]:
        steps = ep["trace"]
        k = stroke_start([s["target"][0][1] for s in steps])
        if k is None:
            continue  # no stroke
        broom = steps[k]["objects"]["broom"]
        rows.append({
            "seed": ep["seed"], "success": ep["success"], "stroke_decision": k,
            "head_clearance_mm": round((broom[2] - HEAD[2] - T) * 1000, 1),
            "hand_above_head_cm": round((steps[k]["reached"][0][2] - broom[2]) * 100, 2),
            "furthest_phase": steps[-1]["furthest_phase"],
        })  # fmt: skip
    return rows


def demo_reference(store: Path) -> dict:
    """The demos' head clearance (mm) and hand height above the head (cm) at the stroke's start."""
    from keyframe_oracle import decision_keyframes  # benchmarks/, on the path when run as a script
    from kstar.data.store import EpisodeStore
    from kstar.exceptions import KStarError

    try:
        st = EpisodeStore.open(store)
    except KStarError as exc:
        raise SystemExit(str(exc)) from None
    clear, hand = [], []
    for name in st.episode_names():
        ep = st.read(name, cameras=False)
        keys = decision_keyframes(ep, 0.01, True)
        obj, tool = ep.steps["object_state"], ep.steps["tool_poses"]  # the broom's pose comes first
        start = stroke_start([float(tool[i, 0, 1]) for i in keys])
        if start is None:
            continue  # not a sweep demo's shape
        k = keys[start]
        clear.append((obj[k, 2] - HEAD[2] - T) * 1000)
        hand.append((tool[k, 0, 2] - obj[k, 2]) * 100)
    if not clear:
        raise SystemExit(f"{store}: no demo with a stroke; pass a sweep_dustpan store")
    return {"store": str(store), "demos": len(clear), "head_clearance_mm": [round(min(clear), 1), round(max(clear), 1)],
            "hand_above_head_cm": [round(min(hand), 2), round(max(hand), 2)]}  # fmt: skip


def _json_files(folder: Path) -> list[tuple[str, str]]:
    """``(stem, text)`` of the JSON files of a folder, or of a ``.tar.xz`` holding them (the archived results)."""
    if folder.is_file() and folder.name.endswith(".tar.xz"):
        import tarfile

        with tarfile.open(folder, "r:xz") as tar:
            return sorted((Path(m.name).stem, tar.extractfile(m).read().decode()) for m in tar.getmembers()
                          if m.isfile() and m.name.endswith(".json"))  # fmt: skip
    return [(f.stem, f.read_text()) for f in sorted(folder.glob("*.json"))]


def oracle_results(folder: Path) -> dict[str, dict]:
    """``keyframe_oracle.py --json`` files of ``folder`` (or of its ``.tar.xz``): name -> (noise, offset,
    successes, episodes)."""
    out = {}
    for stem, text in _json_files(folder):
        try:
            d = json.loads(text)
        except ValueError:  # not a finished result (one being written)
            continue
        if "levels" not in d or d.get("task") != "sweep_dustpan":  # other tasks' oracle results share the folder
            continue
        for r in d["levels"]:
            key = stem if len(d["levels"]) == 1 else f"{stem}@{r['noise_cm']}"
            out[key] = {"noise_cm": r["noise_cm"], "axes": d.get("noise_axes", "xyz"),
                        "arms": d.get("noise_arms", [0, 1]), "decisions": d.get("noise_decisions", "all"),
                        "offset": d.get("offset"), "bias_from": d.get("bias_from"),
                        "successes": r["successes"], "episodes": r["episodes"]}  # fmt: skip
    return out


def _offset_z_mm(offset: str | None) -> float | None:
    """The stroke's height offset of a ``keyframe_oracle.py --offset`` (``"5,6:0:0,0,0.2"`` -> 2.0 mm): only
    arm 0, z, the stroke's decisions 5 and 6, alone; else None."""
    try:
        decisions, arm, xyz = offset.split(":")
        dx, dy, dz = (float(v) for v in xyz.split(","))
    except (AttributeError, ValueError):
        return None
    return dz * 10 if decisions == "5,6" and arm == "0" and dx == dy == 0 else None


def plot(rows: list[dict], oracle: dict[str, dict], path: Path, demos: dict | None = None, who: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 3.8))
    curve = sorted((v["noise_cm"], v["successes"] / v["episodes"]) for k, v in oracle.items() if "@" in k)
    if curve:
        ax = axes[0]
        ax.plot([c[0] for c in curve], [100 * c[1] for c in curve], "o-", label="all axes, both arms")
        singles = [v for k, v in oracle.items() if "@" not in k and v["noise_cm"] > 0]
        for i, v in enumerate(singles):
            what = (f"{v['axes']} only" if v["axes"] != "xyz" else f"arm {v['arms']}" if v["arms"] != [0, 1]
                    else f"decisions {v['decisions']}")  # fmt: skip
            jitter = 0.06 * (i - (len(singles) - 1) / 2)  # side by side where rates coincide
            rate = 100 * v["successes"] / v["episodes"]
            ax.plot(v["noise_cm"] + jitter, rate, "s", label=f"{v['noise_cm']:g} cm, {what}")
        ax.set_xlabel("Gaussian noise on every keyframe target, cm per axis")
        ax.set_ylabel("keyframe oracle success, %")
        n = max(v["episodes"] for v in oracle.values())
        ax.set_title(f"the demos' keyframes, perturbed ({n} episodes)")
        ax.legend(fontsize=7)
    ax = axes[1]
    lifts = sorted((z, 100 * v["successes"] / v["episodes"]) for v in oracle.values()
                   if v["noise_cm"] == 0 and (z := _offset_z_mm(v["offset"])) is not None)  # fmt: skip
    exact = [v for v in oracle.values() if v["noise_cm"] == 0 and not v["offset"] and not v["bias_from"]]
    if lifts and exact:  # the demos' keyframes as they are: raised by 0 mm
        lifts = sorted([*lifts, (0.0, 100 * exact[0]["successes"] / exact[0]["episodes"])])
    if lifts:
        ax.plot([x for x, _ in lifts], [y for _, y in lifts], "o-")
        ax.set_xlabel("the broom's stroke targets (decisions 5, 6) raised by, mm")
        ax.set_ylabel("keyframe oracle success, %")
        ax.set_title("the demos' keyframes, the stroke raised")
    ax = axes[2]
    for ok, colour in ((True, "tab:green"), (False, "tab:red")):
        pts = [r for r in rows if r["success"] == ok]
        ax.scatter([r["head_clearance_mm"] for r in pts], [r["hand_above_head_cm"] for r in pts], c=colour,
                   label="success" if ok else "failure")  # fmt: skip
    if demos:
        ax.axvline(demos["head_clearance_mm"][0], color="grey", ls="--", lw=1, label="the demos")
        ax.axhline(demos["hand_above_head_cm"][0], color="grey", ls="--", lw=1)
    ax.set_xlabel("broom head above the table at the stroke's start, mm")
    ax.set_ylabel("hand above the head, cm")
    ax.set_title(f"{who or 'the policy'}'s closed loop ({len(rows)} traced episodes)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("trace", type=Path)
    parser.add_argument("--oracle", type=Path, help="a folder (or .tar.xz) of keyframe_oracle.py --json results")
    parser.add_argument("--demos", type=Path, help="a sweep_dustpan demo store: the demos' values beside")
    parser.add_argument("--plot", type=Path)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    try:
        trace = json.loads(args.trace.read_text())
    except (OSError, ValueError) as exc:
        raise SystemExit(f"{args.trace}: not a readable trace ({exc}); make it: ik_fallback.py --trace") from None
    first = (trace.get("per_episode") or [{}])[0].get("trace") or [{}]
    if "objects" not in first[0]:
        raise SystemExit(f"{args.trace}: no object poses per decision; rerun ik_fallback.py with --trace")
    rows = episodes(trace)
    oracle = oracle_results(args.oracle) if args.oracle else {}
    demos = demo_reference(args.demos) if args.demos else None
    if args.plot:
        plot(rows, oracle, args.plot, demos, Path(trace.get("run", "")).parent.name)
    if args.json:
        print(json.dumps({"trace": str(args.trace), "demos": demos, "episodes": rows, "oracle": oracle}))
        return
    if demos:
        print(f"demos ({demos['demos']}): head {demos['head_clearance_mm']} mm above the table at the stroke, "
              f"hand {demos['hand_above_head_cm']} cm above the head")  # fmt: skip
    print("| seed | success | stroke starts at decision | head above the table, mm | hand above the head, cm | "
          "furthest phase |\n|---|---|---|---|---|---|")  # fmt: skip
    for r in sorted(rows, key=lambda r: r["head_clearance_mm"]):
        ok = "yes" if r["success"] else "no"
        print(f"| {r['seed']} | {ok} | {r['stroke_decision']} | {r['head_clearance_mm']} | "
              f"{r['hand_above_head_cm']} | {r['furthest_phase']} |")  # fmt: skip
    for k, v in oracle.items():
        print(f"oracle {k}: {v['successes']}/{v['episodes']}")


if __name__ == "__main__":
    main()
