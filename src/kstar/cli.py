"""The ``kstar`` command line. Every command takes ``--help``; reporting commands take ``--json``
and then print one JSON object on stdout's last line. User errors print one ``error:`` line on
stderr and exit with status 2.

Each command's handler imports the modules it runs (the simulator and robosuite, training with
accelerate, the benchmark), so that a command loads only what it needs; those are the local imports
below."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from kstar.exceptions import KStarError
from kstar.paths import ensure_writable_dir
from kstar.protocol import EVAL_SEED, IK_SEEDS, MAX_DECISIONS, TEST_SEED, VALIDATION_SEED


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
    for name, lo, hi, cont in zip(info["joints"], info["lower"], info["upper"], info["continuous"], strict=True):
        print(f"  {name:<28}{lo:>10.4f}{hi:>10.4f}" + ("  continuous (angle wrapped into [-pi, pi))" if cont else ""))
    print(
        f"graph: {info['nodes_per_step']} nodes and {info['spatial_edges']} edges per step; "
        f"T={info['history']}: {info['nodes']} nodes, {info['spatial_temporal_spatial_edges']} spatial + "
        f"{info['temporal_edges']} temporal ({info['temporal_mode']}) edges; node features {info['node_dim']}"
    )
    return 0


def _expert(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from kstar.protocol import summarize
    from kstar.sim.expert import run_expert_episode
    from kstar.sim.tasks import make_env, task_class

    task_class(args.task)  # unknown task: one line, before building anything
    if args.episodes < 1:
        raise KStarError(f"--episodes must be at least 1, got {args.episodes}")
    if args.video:
        ensure_writable_dir(Path(args.video).parent, "video folder")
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
        results.append(run_expert_episode(env, seed, on_step=hook, ik=args.ik))
        bar.set_postfix(success=f"{np.mean([r.success for r in results]):.0%}")
    env.close()
    phases = task_class(args.task).phases
    summary = summarize(args.task, results, sum(r.wall_seconds for r in results), workers=1, phases=phases)
    del summary["ms_per_decision"]  # no policy
    summary |= {
        "seed": args.seed,
        "seconds_per_episode": float(np.mean([r.wall_seconds for r in results])),
        "sim_seconds_per_episode": float(np.mean([r.sim_seconds for r in results])),
        "ik_failures": int(sum(r.ik_failures for r in results)),
        "arm_contacts": int(sum(r.arm_contact_decisions for r in results)),
        "ik": args.ik,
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
        print("  phases reached: " + ", ".join(f"{k} {v:.0%}" for k, v in summary["phase_rates"].items()))
        for f in summary["failures"]:
            print(f"  seed {f['seed']}: {f['reason']}")
        if recorder is not None:
            print(f"video: {summary['video']}")
    return 0


def _collect(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from kstar.data.collect import collect

    cameras = tuple(c for c in args.cameras.split(",") if c) if args.cameras else ()
    bar = tqdm(total=args.demos, desc=f"collect {args.task}", unit="demo", disable=args.quiet, file=sys.stderr)

    def progress(have: int, total: int) -> None:
        bar.n = have
        bar.refresh()

    report = collect(
        args.task,
        args.demos,
        args.out,
        seed=args.seed,
        image_size=args.image_size,
        cameras=cameras,
        frame_stride=args.frame_stride,
        workers=args.workers,
        resume=args.resume,
        on_progress=progress,
        robot_only=args.robot_only,
        ik=args.ik,
    )
    bar.close()
    out = report.to_dict()
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"{args.task}: {out['demos']} demos in {args.out} ({out['new_demos']} new, {out['failures']} expert "
            f"failures skipped), {out['demos_per_minute']:.1f} demos/min with {args.workers} worker(s)"
        )
        if out["dropped_incomplete"] or out["dropped_damaged"]:
            damaged = "; ".join(f"{d['episode']} ({d['problem'].split(': ', 1)[-1]})" for d in out["dropped_damaged"])
            print(
                f"repaired: removed {len(out['dropped_incomplete'])} half-written and {len(out['dropped_damaged'])} "
                f"damaged episode(s){': ' + damaged if damaged else ''}; recollected {len(out['recollected'])} "
                "of them under their own names"
            )
        for q in out["quarantined"]:
            print(f"quarantined: {q['message']}; moved to {q['to']}")
        if out["rebuilt_metadata"]:
            print(f"rebuilt the store's lost metadata from its {out['demos']} episodes")
    return 0


class _EpisodeBar:
    """A progress bar over episodes, shown from the first episode done (so an early error stands alone)."""

    def __init__(self, desc: str, quiet: bool):
        self.desc, self.quiet, self.bar = desc, quiet, None

    def __call__(self, done: int, total: int) -> None:
        from tqdm import tqdm

        if self.bar is None:
            self.bar = tqdm(desc=self.desc, total=total, unit="episode", disable=self.quiet, file=sys.stderr)
        self.bar.n = done
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _export(args: argparse.Namespace) -> int:
    from kstar.interop.export import export_store

    bar = _EpisodeBar(f"export {args.store}", args.quiet)
    report = export_store(args.store, args.out, args.format, fps=args.fps, codec=args.codec, crf=args.crf,
                          on_episode=bar)  # fmt: skip
    bar.close()
    out = report.to_dict()
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"exported {out['episodes']} episodes ({out['frames']} frames at {out['fps']} Hz, cameras "
            f"{', '.join(out['cameras']) or 'none'}) as a LeRobotDataset {out['format']} in {out['out']} "
            f"({out['bytes'] / 2**20:.1f} MB); read it with LeRobotDataset(REPO_ID, root={out['out']!r})"
        )
    return 0


def _import(args: argparse.Namespace) -> int:
    from kstar.interop.importer import import_dataset

    bar = _EpisodeBar(f"import {args.source}", args.quiet)
    report = import_dataset(
        args.source,
        args.out,
        args.robot,
        task=args.task,
        cameras=args.cameras,
        fps=args.fps,
        frame_stride=args.frame_stride,
        instruction=args.instruction,
        on_episode=bar,
    )
    bar.close()
    out = report.to_dict()
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"imported {out['episodes']} episodes ({out['frames']} frames at {out['fps']} Hz, {out['format']}) of "
            f"robot {out['robot']} as task {out['task']!r} into {out['out']} (cameras "
            f"{', '.join(out['cameras']) or 'none'}); check it with `kstar dataset info {out['out']} --verify`"
        )
    return 0


def _dataset_info(args: argparse.Namespace) -> int:
    from kstar.data.audit import audit
    from kstar.data.store import EpisodeStore

    store = EpisodeStore.open(args.dir)
    names = store.episode_names()
    if args.verify:  # one verdict: every fault training would refuse, one line each
        faults = audit(store, full=True)
        if faults:
            for f in faults:
                print(json.dumps(f.to_dict()) if args.json else f"fault: {f.message}")
            more = f" (and {len(faults) - 1} more fault(s) above)" if len(faults) > 1 else ""
            raise KStarError(
                f"{faults[0].message}{more}; `kstar collect --resume` with the store's settings recollects damaged "
                "episodes and moves the others to quarantine/"
            )
    eps = [store.read(n, cameras=False) for n in names]  # cheap checks + digests of the step arrays
    kf = [len(e.keyframes) for e in eps] or [0]
    info = {
        "path": str(store.path),
        "task": store.meta["task"],
        "robot": store.meta["robot"],
        "demos": len(eps),
        "frames": int(sum(e.length for e in eps)),
        "camera_frames": int(sum(len(e.frame_steps) for e in eps)),
        "keyframes_per_demo": {"min": int(min(kf)), "mean": float(np.mean(kf)), "max": int(max(kf))},
        "cameras": store.meta["cameras"],
        "image_size": store.meta["image_size"],
        "frame_stride": store.meta["frame_stride"],
        "bytes": store.nbytes(),
        "schema_version": store.meta["schema_version"],
        "seeds": [e.seed for e in eps],
        "incomplete_episodes": len(store.episode_names(complete_only=False)) - len(names),
        "episodes_with_digests": sum("digests" in store.episode_attrs(n) for n in names),
        # episodes with the simulator's object state (lowdim and cpu-privileged need it; cpu and paper never read it)
        "episodes_with_object_state": sum("object_state" in e.steps for e in eps),
        "verified": "full" if args.verify else "cheap",
    }
    if args.json:
        print(json.dumps(info))
    else:
        k = info["keyframes_per_demo"]
        print(
            f"{info['path']}: {info['demos']} {info['task']} demos ({info['robot']}), {info['frames']} steps, "
            f"{info['camera_frames']} camera frames of {len(info['cameras'])} cameras at {info['image_size']} px, "
            f"keyframes per demo {k['min']}/{k['mean']:.1f}/{k['max']} (min/mean/max), "
            f"{info['bytes'] / 1e6:.1f} MB, schema {info['schema_version']}, "
            + (
                "with the simulator's object state; "
                if info["episodes_with_object_state"] == info["demos"]
                else f"object state in {info['episodes_with_object_state']} of {info['demos']} (robot-only); "
            )
            + ("every array read and checked" if args.verify else "all chunks present (--verify reads every array)")
        )
        legacy = info["demos"] - info["episodes_with_digests"]
        if legacy:
            print(f"{legacy} episode(s) predate digests (schema 1): checked for arrays and lengths only")
    return 0


def _train(args: argparse.Namespace) -> int:
    from kstar.exceptions import UnknownTaskError
    from kstar.policy import preset
    from kstar.policy.config import parse_overrides
    from kstar.sim.tasks import tasks_robot
    from kstar.train import train

    tasks = [t for t in args.task.split(",") if t]
    data = [d for d in args.data.split(",") if d]
    if len(data) != len(tasks):
        raise KStarError(f"give one --data store per task: {len(tasks)} task(s), {len(data)} store(s)")
    try:
        robot = tasks_robot(tasks)  # the robot follows from the task
    except UnknownTaskError:  # an imported task kstar cannot simulate: the stores say the robot
        from kstar.data.store import EpisodeStore

        robots = sorted({EpisodeStore.open(d).meta["robot"] for d in data})
        if len(robots) != 1 or args.validate:
            raise
        robot = robots[0]
    overrides = {"robot": robot}
    if args.batch_size:
        overrides["batch_size"] = args.batch_size
    overrides |= parse_overrides(args.set)
    config = preset(args.config, args.policy, tasks=tuple(sorted(tasks)), **overrides)
    from kstar.data.store import EpisodeStore

    for t, d in zip(tasks, data, strict=True):
        EpisodeStore.open(d, task=t, robot=config.robot)
    episodes = None
    if args.holdout:
        total = sum(len(EpisodeStore.open(d)) for d in data)
        if args.holdout >= total:
            raise KStarError(f"--holdout {args.holdout} leaves no training demos out of {total}")
        episodes = list(range(total - args.holdout))
    report = train(
        config,
        data,
        args.out,
        steps=args.steps,
        seed=args.seed,
        resume=args.resume,
        episodes=episodes,
        progress=not args.quiet,
        validate=args.validate,
        threads=args.threads,
        validate_ik_seed=args.validate_ik_seed,
    )
    return _print_trained(report.to_dict(), f"trained {args.policy} ({args.config})", args)


def _print_trained(out: dict, what: str, args: argparse.Namespace) -> int:
    if args.json:
        print(json.dumps(out))
        return 0
    print(
        f"{what} for {out['steps']} steps, final loss {out['final_loss']:.4f}, "
        f"{out['samples_per_second']:.0f} samples/s ({out['data_wait_fraction']:.0%} waiting for data); "
        f"checkpoint in {args.out}"
    )
    if out["selected_step"] is not None:
        print(
            f"selected step {out['selected_step']}: {out['validation_success']:.0%} validation success "
            f"on {args.validate} seed(s) per task"
        )
    return 0


def _distill(args: argparse.Namespace) -> int:
    from kstar.policy.distill import student_config, teacher_data
    from kstar.train import train

    overrides = {k: v for k, v in (("train_steps", args.steps), ("lr", args.lr)) if v is not None}
    config = student_config(args.teacher, args.student_steps, args.teacher_steps, **overrides)
    data, episodes = teacher_data(args.teacher)
    report = train(
        config, data, args.out, seed=args.seed, resume=args.resume, episodes=episodes,
        progress=not args.quiet, validate=args.validate, threads=args.threads,
        validate_ik_seed=args.validate_ik_seed,
    )  # fmt: skip
    what = f"distilled {config.policy} ({args.teacher_steps} -> {args.student_steps} steps)"
    return _print_trained(report.to_dict(), what, args)


def _eval(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from kstar.evaluate import evaluate
    from kstar.protocol import check_band

    check_band(args.seed, args.episodes, args.test_band)  # before the progress bar: the refusal is one line
    bar = tqdm(total=args.episodes, desc=f"eval {args.task}", unit="ep", disable=args.quiet, file=sys.stderr)
    wins = []

    def tick(result) -> None:
        wins.append(result.success)
        bar.update(1)
        bar.set_postfix(success=f"{np.mean(wins):.0%}")

    if args.remote:
        from kstar.evaluate import evaluate_remote

        summary = evaluate_remote(
            args.remote, args.task, episodes=args.episodes, seed=args.seed, on_episode=tick, ik_seed=args.ik_seed,
            max_decisions=args.max_decisions, test_band=args.test_band, out=args.out,
        )  # fmt: skip
        bar.close()
        return _print_eval(summary, args)
    if not args.checkpoint:
        raise KStarError("give --checkpoint RUN (or --remote ws://HOST:PORT to ask a `kstar serve` server)")
    summary = evaluate(
        args.checkpoint,
        args.task,
        episodes=args.episodes,
        seed=args.seed,
        workers=args.workers,
        video_dir=args.video,
        on_episode=tick,
        denoising_steps=args.denoising_steps,
        ik_seed=args.ik_seed,
        max_decisions=args.max_decisions,
        test_band=args.test_band,
        ik=args.ik,
    )
    bar.close()
    return _print_eval(summary, args)


def _print_eval(summary: dict, args: argparse.Namespace) -> int:
    if args.json:
        print(json.dumps({k: v for k, v in summary.items() if k != "per_episode"}))
    else:
        print(
            f"{args.task}: {summary['success_rate']:.0%} success over {summary['episodes']} episodes, "
            f"{summary['decisions_per_episode']:.1f} decisions/episode, IK failures {summary['ik_failure_rate']:.1%} "
            f"of decisions, arm contacts {summary['arm_contact_rate']:.1%} of decisions, "
            f"{summary['ms_per_decision']:.1f} ms per decision; results in {summary['results_file']}"
        )
        print("  phases reached: " + ", ".join(f"{k} {v:.0%}" for k, v in summary["phase_rates"].items()))
        for v in summary["videos"]:
            print(f"video: {v}")
    return 0


def _csv(text: str) -> tuple[str, ...]:
    return tuple(t.strip() for t in text.split(",") if t.strip())


def _benchmark(args: argparse.Namespace) -> int:
    from kstar.benchmark import BenchmarkPlan, run_benchmark
    from kstar.policy.config import parse_overrides

    try:
        demos = tuple(int(d) for d in _csv(args.demos))
    except ValueError:
        raise KStarError(f"--demos takes comma-separated integers such as 20,100, got {args.demos!r}") from None
    plan = BenchmarkPlan(
        tasks=_csv(args.tasks),
        demos=demos,
        policies=_csv(args.policies),
        seeds=args.seeds,
        config=args.config,
        steps=args.steps,
        checkpoint_every=args.checkpoint_every,
        validate=args.validate,
        episodes=args.episodes,
        eval_seed=args.seed,
        workers=args.workers,
        denoising_steps=args.denoising_steps,
        overrides=parse_overrides(args.set),
        ik_seed=args.ik_seed,
        ik=args.ik,
        test_band=args.test_band,
        act_steps=args.act_steps,
    )
    summary = run_benchmark(plan, args.out, progress=not args.quiet, log=(lambda m: None) if args.json else print)
    if args.json:
        print(json.dumps({"report": summary["report"], "cells": len(summary["cells"]), "tables": summary["tables"]}))
    else:
        print(f"report: {summary['report']} ({len(summary['cells'])} cells)")
    return 0


def _quickstart(args: argparse.Namespace) -> int:
    from kstar.quickstart import quickstart

    report = quickstart(
        args.out,
        demos=args.demos,
        steps=args.steps,
        episodes=args.episodes,
        validate=args.validate,
        progress=not args.quiet,
        log=(lambda m: None) if args.json else print,
    )
    if args.json:
        print(json.dumps(report))
    else:
        print(
            f"\nsuccess rate {report['success_rate']:.0%} over {report['eval_episodes']} episodes "
            f"({report['minutes']['total']:.1f} min in all)"
        )
        print(f"report: {report['report']}")
        print(f"video:  {report['video']}")
    return 0


class OneLineParser(argparse.ArgumentParser):
    """Argument errors as one ``error:`` line (exit 2), without argparse's usage block (``--help`` has it)."""

    def error(self, message: str):
        self.exit(2, f"error: {self.prog}: {message} (see '{self.prog} --help')\n")


def _add_robot(sub) -> None:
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


def _add_expert(sub) -> None:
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
    _add_ik(expert)
    expert.add_argument("--json", action="store_true", help="print one JSON object")
    expert.add_argument("--quiet", action="store_true", help="no progress bar")
    expert.set_defaults(func=_expert)


def _add_collect(sub) -> None:
    from kstar.policy.config import PRESETS
    from kstar.scene import CAMERA_NAMES

    col = sub.add_parser(
        "collect",
        help="collect expert demonstrations into an episode store",
        description="Run the expert on seeds from --seed upward, keep successes, store them (zarr).",
    )
    col.add_argument("--task", required=True)
    col.add_argument("--demos", type=int, required=True, help="number of successful demos wanted")
    col.add_argument("--out", required=True, help="store directory")
    col.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    col.add_argument(
        "--image-size",
        type=int,
        default=PRESETS["cpu"].image_size,
        help=f"camera resolution (default {PRESETS['cpu'].image_size}, the cpu preset's: its images train as stored)",
    )
    col.add_argument(
        "--cameras",
        default=",".join(CAMERA_NAMES),
        help="comma-separated cameras to render ('' for none; default all six)",
    )
    col.add_argument("--frame-stride", type=int, default=10, help="render every k-th step too (default 10)")
    col.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    col.add_argument("--resume", action="store_true", help="continue an interrupted collection")
    col.add_argument(
        "--robot-only",
        action="store_true",
        help="store only what a real robot records (no object state, no simulator state), as an import would",
    )
    _add_ik(col)  # the expert drives the executor a policy will be evaluated with (recorded in the store)
    col.add_argument("--json", action="store_true")
    col.add_argument("--quiet", action="store_true")
    col.set_defaults(func=_collect)


def _add_interop(sub) -> None:
    from kstar.interop.export import FORMATS
    from kstar.interop.importer import DEFAULT_FRAME_STRIDE
    from kstar.interop.video import DEFAULT_CODEC, DEFAULT_CRF

    ex = sub.add_parser(
        "export",
        help="write an episode store as a LeRobotDataset (v3.0 or v2.1)",
        description="Write an episode store as a LeRobotDataset: joints, actions, videos, and depth and "
        "calibration as extra features (docs/interop.md).",
    )
    ex.add_argument("store", metavar="STORE")
    ex.add_argument("--out", required=True, help="dataset directory (new)")
    ex.add_argument("--format", choices=FORMATS, default=FORMATS[0], help="default lerobot-v3 (LeRobot 0.4)")
    ex.add_argument("--fps", type=int, help="control rate in Hz (default: the robot's, 20 Panda, 50 ALOHA)")
    ex.add_argument("--codec", default=DEFAULT_CODEC, help=f"FFmpeg video encoder (default {DEFAULT_CODEC}, AV1)")
    ex.add_argument(
        "--crf", type=int, default=DEFAULT_CRF, help=f"video quality, lower is better (default {DEFAULT_CRF})"
    )
    ex.add_argument("--json", action="store_true")
    ex.add_argument("--quiet", action="store_true")
    ex.set_defaults(func=_export)

    im = sub.add_parser(
        "import",
        help="read a LeRobotDataset (v3.0, v2.1) or ACT HDF5 into an episode store",
        description="Read a LeRobotDataset (v3.0, v2.1) or ACT/ALOHA HDF5 episodes into an episode store for "
        "a robot; what the store needs and the recording lacks is derived (docs/interop.md).",
    )
    im.add_argument("source", metavar="SRC", help="a LeRobotDataset folder, an ACT .hdf5 file or a folder of them")
    im.add_argument("--out", required=True, help="store directory (new)")
    im.add_argument("--robot", required=True, help="robot name (kstar robot info) or a robot description file")
    im.add_argument("--task", help="task name for the store (default: the export's, else 'imported')")
    im.add_argument(
        "--cameras",
        help="cameras to keep, SRC[=NAME],... (renamed to NAME), or 'none' for joints only (default: all)",
    )
    im.add_argument("--fps", type=int, help="control rate in Hz when the source does not say (ACT HDF5)")
    im.add_argument(
        "--frame-stride",
        type=int,
        default=DEFAULT_FRAME_STRIDE,
        help=f"keep camera frames at keyframes and every k-th step (default {DEFAULT_FRAME_STRIDE}, as collect)",
    )
    im.add_argument("--instruction", help="language instruction for every episode (default: the dataset's task)")
    im.add_argument("--json", action="store_true")
    im.add_argument("--quiet", action="store_true")
    im.set_defaults(func=_import)


def _add_dataset(sub) -> None:
    ds = sub.add_parser("dataset", help="inspect episode stores", description="Inspect episode stores.")
    ds_sub = ds.add_subparsers(dest="dataset_command", required=True, metavar="SUBCOMMAND")
    dsi = ds_sub.add_parser("info", help="summary of an episode store", description="Summary of an episode store.")
    dsi.add_argument("dir", metavar="DIR")
    dsi.add_argument("--verify", action="store_true", help="read every array and check it against its digest")
    dsi.add_argument("--json", action="store_true")
    dsi.set_defaults(func=_dataset_info)


def _policy_name(name: str) -> str:
    """argparse type of ``--policy``: a registered policy (looked up only when the command runs)."""
    from kstar.policy.registry import policy_names

    if name not in policy_names():
        raise argparse.ArgumentTypeError(f"unknown policy {name!r} (choose from {', '.join(policy_names())})")
    return name


def _add_train(sub) -> None:
    from kstar.policy.config import PRESETS
    from kstar.policy.registry import BUILTIN_ORDER

    tr = sub.add_parser("train", help="train a policy", description="Train KStar Diffuser or a baseline.")
    tr.add_argument("--task", required=True, help="task, or comma-separated tasks for multi-task training")
    tr.add_argument("--data", required=True, help="episode store(s), one per task, comma-separated")
    tr.add_argument("--config", choices=tuple(PRESETS), default="lowdim")
    tr.add_argument(
        "--policy", type=_policy_name, default="kstar", help=f"{', '.join(BUILTIN_ORDER)} or a registered policy"
    )
    tr.add_argument("--out", required=True, help="run directory")
    tr.add_argument("--steps", type=int, help="training steps (default: the config's)")
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--batch-size", type=int)
    tr.add_argument("--threads", type=int, help="torch threads (default: OMP_NUM_THREADS or every core)")
    tr.add_argument(
        "--set",
        action="append",
        metavar="FIELD=VALUE",
        help="override a config field, e.g. --set augment_shift=0 --set image_history=2 (repeatable)",
    )
    tr.add_argument("--resume", action="store_true", help="continue the run in --out exactly")
    tr.add_argument("--holdout", type=int, default=0, help="keep the last K demos out of training")
    tr.add_argument(
        "--validate",
        type=int,
        default=0,
        metavar="K",
        help=f"roll out every checkpoint on K validation seeds ({VALIDATION_SEED} upward) and export the best "
        "(default 0: the last)",
    )
    _add_validate_ik_seed(tr)
    tr.add_argument("--json", action="store_true")
    tr.add_argument("--quiet", action="store_true")
    tr.set_defaults(func=_train)


def _add_ik(parser) -> None:
    parser.add_argument(
        "--ik",
        choices=("dls", "mink"),
        default="dls",
        help="the pose executor's IK: damped least squares per arm (default), or mink's QP over both arms "
        "with a collision-avoidance limit between them (a target reachable only through the other arm is refused)",
    )


def _add_validate_ik_seed(parser) -> None:
    parser.add_argument(
        "--validate-ik-seed",
        choices=IK_SEEDS,
        default="predicted",
        help="how validation rollouts seed the IK, as `kstar eval --ik-seed` (default predicted)",
    )


def _add_distill(sub) -> None:
    from kstar.policy.distill import DISTILL_DEFAULTS

    di = sub.add_parser(
        "distill",
        help="distil a trained policy into a 1- or 2-step sampler",
        description="Train a student that reproduces a trained run's K-step sampler in 1 or 2 steps from the "
        "same noise (knowledge distillation), on the teacher's demos and statistics.",
    )
    di.add_argument("--teacher", required=True, help="run directory written by `kstar train`")
    di.add_argument("--out", required=True, help="the student's run directory")
    di.add_argument("--student-steps", type=int, default=1, help="the student's sampling steps (default 1)")
    di.add_argument("--teacher-steps", type=int, default=10, help="the teacher's sampling steps (default 10)")
    di.add_argument("--steps", type=int, help=f"training steps (default {DISTILL_DEFAULTS['train_steps']})")
    di.add_argument("--lr", type=float, help=f"peak learning rate (default {DISTILL_DEFAULTS['lr']})")
    di.add_argument("--seed", type=int, default=0)
    di.add_argument("--threads", type=int, help="torch threads (default: OMP_NUM_THREADS or every core)")
    di.add_argument("--validate", type=int, default=0, metavar="K", help="as for `kstar train`")
    _add_validate_ik_seed(di)
    di.add_argument("--resume", action="store_true", help="continue the run in --out exactly")
    di.add_argument("--json", action="store_true")
    di.add_argument("--quiet", action="store_true")
    di.set_defaults(func=_distill)


def _add_eval(sub) -> None:
    ev = sub.add_parser(
        "eval",
        help="evaluate a checkpoint in closed loop",
        description="Closed-loop evaluation with the kinematic-feasibility figures.",
    )
    ev.add_argument("--checkpoint", help="run directory written by `kstar train`")
    ev.add_argument(
        "--remote", metavar="ws://HOST:PORT", help="ask a policy server (`kstar serve`) instead of a local checkpoint"
    )
    ev.add_argument("--out", metavar="FILE", help="with --remote: write the summary here")
    ev.add_argument("--task", required=True)
    ev.add_argument("--episodes", type=int, default=100)
    _add_band_args(ev)
    ev.add_argument("--workers", type=int, default=1)
    ev.add_argument(
        "--max-decisions", type=int, default=MAX_DECISIONS, help=f"decisions per episode (default {MAX_DECISIONS})"
    )
    ev.add_argument("--video", metavar="DIR", help="write videos of the first episodes here")
    ev.add_argument(
        "--denoising-steps", type=int, metavar="K", help="DDIM steps per decision (default: the checkpoint's)"
    )
    ev.add_argument(
        "--ik-seed",
        choices=("predicted", "current"),
        default="predicted",
        help="what seeds the IK: the policy's predicted joints first (default), or the current joints only",
    )
    _add_ik(ev)
    ev.add_argument("--json", action="store_true")
    ev.add_argument("--quiet", action="store_true")
    ev.set_defaults(func=_eval)


def _serve(args: argparse.Namespace) -> int:
    import asyncio

    from kstar.policy import load_policy
    from kstar.serve import PolicyServer

    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    server = PolicyServer(load_policy(args.checkpoint, args.denoising_steps), args.checkpoint)
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"warning: serving on {args.host}: anyone who can reach this port can drive the policy", file=sys.stderr)

    def ready(port: int) -> None:
        meta = server.metadata()
        print(
            f"serving {meta['policy']} ({args.checkpoint}) on ws://{args.host}:{port} "
            f"(health: http://{args.host}:{port}/healthz); Ctrl-C stops",
            flush=True,
        )

    try:
        asyncio.run(server.serve(args.host, args.port, ready=ready))
    except KeyboardInterrupt:
        pass
    return 0


def _add_serve(sub) -> None:
    sv = sub.add_parser(
        "serve",
        help="serve a policy over openpi's websocket protocol",
        description="Serve a trained keyframe-pose policy to openpi's websocket client (kstar.serve documents the "
        "observation and action keys; the metadata sent on connect lists them with shapes and dtypes).",
    )
    sv.add_argument("--checkpoint", required=True, help="run directory written by `kstar train`")
    sv.add_argument("--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1: this machine only)")
    sv.add_argument("--port", type=int, default=8000, help="port (default 8000; 0 picks a free one)")
    sv.add_argument(
        "--denoising-steps", type=int, metavar="K", help="DDIM steps per decision (default: the checkpoint's)"
    )
    sv.add_argument("--threads", type=int, help="torch threads (default: torch's)")
    sv.set_defaults(func=_serve)


def _add_band_args(parser) -> None:
    """``--seed`` (the first evaluation seed) and ``--test-band`` (kstar.protocol's seed bands)."""
    parser.add_argument(
        "--seed", type=int, default=EVAL_SEED, help=f"first evaluation seed (default {EVAL_SEED}: the development band)"
    )
    parser.add_argument(
        "--test-band",
        action="store_true",
        help=f"allow the sealed test band (seeds from {TEST_SEED}): the final tables only, once the recipe is frozen",
    )


def _add_benchmark(sub) -> None:
    from kstar.policy.config import PRESETS
    from kstar.policy.registry import BUILTIN_ORDER
    from kstar.sim.tasks import RLBENCH2_TASKS

    bm = sub.add_parser(
        "benchmark",
        help="collect, train and evaluate over tasks, demos, policies and seeds, then report",
        description="The benchmark protocol (docs/benchmark.md): resumable; rerun the same command to continue it.",
    )
    bm.add_argument(
        "--tasks", default=",".join(RLBENCH2_TASKS), help="comma-separated tasks (default: the five RLBench2 tasks)"
    )
    bm.add_argument("--demos", default="20,100", help="demonstration counts (default 20,100)")
    bm.add_argument(
        "--policies",
        default=",".join(BUILTIN_ORDER),
        help=f"comma-separated, of {', '.join(BUILTIN_ORDER)}, a registered policy, or act (LeRobot's ACT: "
        "make lerobot-env)",
    )
    bm.add_argument("--seeds", type=int, default=3, help="training seeds per cell (default 3)")
    bm.add_argument("--config", choices=tuple(PRESETS), default="lowdim")
    bm.add_argument("--steps", type=int, help="training steps per cell (default: the config's)")
    bm.add_argument("--checkpoint-every", type=int, help="steps between (validated) checkpoints")
    bm.add_argument("--act-steps", type=int, default=100_000, help="training steps of an ACT cell (default 100000)")
    bm.add_argument("--validate", type=int, default=10, help="validation episodes per checkpoint (default 10)")
    bm.add_argument("--episodes", type=int, default=100, help="evaluation episodes per cell (default 100)")
    _add_band_args(bm)
    bm.add_argument("--workers", type=int, default=2, help="worker processes for collection and evaluation")
    bm.add_argument(
        "--denoising-steps", type=int, metavar="K", help="DDIM steps per decision in evaluation (default: each run's)"
    )
    bm.add_argument("--ik-seed", choices=("predicted", "current"), default="predicted", help="as for kstar eval")
    _add_ik(bm)
    bm.add_argument(
        "--set", action="append", metavar="FIELD=VALUE", help="override a config field in every cell (repeatable)"
    )
    bm.add_argument("--out", required=True, help="benchmark directory")
    bm.add_argument("--json", action="store_true")
    bm.add_argument("--quiet", action="store_true")
    bm.set_defaults(func=_benchmark)


def _add_quickstart(sub) -> None:
    from kstar.quickstart import DEFAULTS

    qs = sub.add_parser(
        "quickstart",
        help="collect, train, evaluate and report on lift_ball",
        description="The main job on embedded defaults: demos -> train -> evaluate -> report.",
    )
    qs.add_argument("--out", default="outputs/quickstart")
    qs.add_argument("--demos", type=int, default=DEFAULTS["demos"])
    qs.add_argument("--steps", type=int, default=DEFAULTS["steps"])
    qs.add_argument("--episodes", type=int, default=DEFAULTS["episodes"], help="evaluation episodes")
    qs.add_argument(
        "--validate", type=int, default=DEFAULTS["validate"], help="validation episodes per checkpoint (0: the last)"
    )
    qs.add_argument("--json", action="store_true")
    qs.add_argument("--quiet", action="store_true")
    qs.set_defaults(func=_quickstart)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="kstar", description="KStar Diffuser: bimanual manipulation learning.")
    parser.add_argument(
        "--verbose", action="store_true", help="also print library messages (e.g. the URDF parser's warnings)"
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_robot(sub)
    _add_expert(sub)
    _add_collect(sub)
    _add_dataset(sub)
    _add_interop(sub)
    _add_train(sub)
    _add_distill(sub)
    _add_eval(sub)
    _add_serve(sub)
    _add_benchmark(sub)
    _add_quickstart(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.verbose:
        logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
        logging.getLogger("kstar").setLevel(logging.DEBUG)
    try:
        return args.func(args)
    except KStarError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
