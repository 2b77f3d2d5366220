"""``kstar quickstart``: the main job on embedded defaults, end to end on a laptop CPU.

Collects a small ``lift_ball`` dataset (low-dim, no rendering), trains KStar Diffuser with the
``lowdim`` configuration for a few minutes, evaluates it in closed loop on unseen seeds with the
kinematic-feasibility figures, records a video of one episode, and writes ``report.md`` + ``report.json``.
Every stage reuses what an earlier (interrupted) run left: the store is resumed, training resumed,
and an evaluation newer than the exported policy (with its video) is read back instead of rerun.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from kstar.paths import ensure_writable_dir
from kstar.protocol import EVAL_SEED, MAX_DECISIONS, VALIDATION_SEED, eval_file

DEFAULTS = {"task": "lift_ball", "demos": 50, "steps": 3000, "episodes": 20, "validate": 20}


def quickstart(
    out: str | Path = "outputs/quickstart",
    demos: int = DEFAULTS["demos"],
    steps: int = DEFAULTS["steps"],
    episodes: int = DEFAULTS["episodes"],
    validate: int = DEFAULTS["validate"],
    progress: bool = True,
    log=print,
) -> dict:
    from kstar.data.collect import collect  # here, so that `kstar --help` loads neither the simulator nor torch
    from kstar.data.store import EpisodeStore
    from kstar.evaluate import evaluate
    from kstar.policy import preset
    from kstar.policy.checkpoint import read_run, trained_steps
    from kstar.train import train

    out = ensure_writable_dir(out, "quickstart folder")
    task = DEFAULTS["task"]
    data, run = out / "data" / task, out / "runs" / f"{task}_kstar_lowdim"
    t0 = time.perf_counter()
    have = len(EpisodeStore.open(data)) if (data / "zarr.json").exists() else 0
    if have < demos:
        log(f"[1/3] collecting {demos} {task} demonstrations into {data}")
        collect(task, demos, data, cameras=(), resume=(data / "zarr.json").exists())
    else:
        log(f"[1/3] {data} already holds {have} demonstrations")
    t1 = time.perf_counter()
    config = preset("lowdim", "kstar", tasks=(task,), checkpoint_every=500)
    done = trained_steps(run)
    if done < steps:
        log(
            f"[2/3] training KStar (lowdim) for {steps} steps into {run}, keeping the checkpoint with the best "
            f"closed-loop success on {validate} validation seeds"
        )
        train(
            config,
            data,
            run,
            steps=steps,
            resume=(run / "train_state").exists(),
            progress=progress,
            validate=validate,
        )
    else:
        log(f"[2/3] {run} is already trained ({done} steps)")
    t2 = time.perf_counter()
    done = eval_file(run, task, EVAL_SEED, episodes)
    summary = json.loads(done.read_text()) if done.exists() and done.stat().st_mtime > trained_at(run) else None
    if summary is not None and all(Path(v).exists() for v in summary["videos"]):
        log(f"[3/3] {run} is already evaluated on {episodes} unseen seeds ({done})")
        summary["results_file"] = str(done)
    else:
        log(f"[3/3] evaluating on {episodes} unseen seeds (from {EVAL_SEED}), with a video")
        summary = evaluate(run, task, episodes=episodes, video_dir=out / "videos", video_episodes=1)
    t3 = time.perf_counter()
    _, info = read_run(run)
    report = {
        "task": task,
        "demos": demos,
        "train_steps": steps,
        "eval_episodes": episodes,
        "success_rate": summary["success_rate"],
        "ik_failure_rate": summary["ik_failure_rate"],
        "arm_contact_rate": summary["arm_contact_rate"],
        "ms_per_decision": summary["ms_per_decision"],
        "decisions_per_episode": summary["decisions_per_episode"],
        "minutes": {
            "collect": (t1 - t0) / 60,
            "train": (t2 - t1) / 60,
            "eval": (t3 - t2) / 60,
            "total": (t3 - t0) / 60,
        },
        "checkpoint": str(run),
        "selected_step": info["step"],
        "validation": info.get("selected_by", {}).get("validation"),
        "video": summary["videos"][0] if summary["videos"] else None,
        "results_file": summary["results_file"],
    }
    (out / "report.json").write_text(json.dumps(report, indent=1))
    _write_markdown(out / "report.md", report, phases=summary["phase_rates"])
    report["report"] = str(out / "report.md")
    return report


def trained_at(run: Path) -> float:
    """When the run's exported policy was written (an evaluation older than that is stale)."""
    weights = run / "model.safetensors"
    return weights.stat().st_mtime if weights.exists() else float("inf")


def _write_markdown(path: Path, report: dict, phases: dict) -> None:
    """The quickstart's ``report.md`` from its ``report.json`` content."""
    lines = [
        f"# kstar quickstart: {report['task']}",
        "",
        f"KStar Diffuser (lowdim config) trained on {report['demos']} scripted demonstrations for "
        f"{report['train_steps']} steps, evaluated in closed loop on {report['eval_episodes']} unseen seeds "
        f"({EVAL_SEED} upward), at most {MAX_DECISIONS} decisions each.",
        f"Checkpoint of step {report['selected_step']}"
        + (
            f", chosen by {report['validation']['success_rate']:.0%} success on {report['validation']['episodes']} "
            f"validation seeds ({VALIDATION_SEED} upward)."
            if report["validation"]
            else " (the last)."
        ),
        "",
        "| metric | value |",
        "|---|---|",
        f"| success rate | {report['success_rate']:.0%} |",
        f"| decisions per episode | {report['decisions_per_episode']:.1f} |",
        f"| IK failures per decision | {report['ik_failure_rate']:.1%} |",
        f"| arm-arm contacts per decision | {report['arm_contact_rate']:.1%} |",
        f"| policy ms per decision | {report['ms_per_decision']:.1f} |",
        f"| minutes: collect / train / eval | {report['minutes']['collect']:.1f} / {report['minutes']['train']:.1f} / "
        f"{report['minutes']['eval']:.1f} |",
        "",
        "Phases reached: " + ", ".join(f"{k} {v:.0%}" for k, v in phases.items()) + ".",
        "",
        f"Checkpoint: `{report['checkpoint']}`. Video: `{report['video']}`. "
        f"Per-episode results: `{report['results_file']}`.",
    ]
    path.write_text("\n".join(lines) + "\n")
