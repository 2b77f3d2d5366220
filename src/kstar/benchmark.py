"""``kstar benchmark``: collection, training and evaluation over tasks x demos x policies x seeds, and
the report of ``docs/benchmark.md`` (success mean +/- std beside the paper's Table 1, kinematic feasibility,
plots).

Layout of ``OUT`` (every stage skips what an earlier, interrupted run finished, so rerunning the same
command resumes it)::

    OUT/plan.json                               the resolved plan of the last invocation
    OUT/data/TASK_OBS/                          one episode store per task (the most demos asked for;
                                                a cell with fewer demos trains on the first N)
    OUT/runs/TASK/POLICY/dDEMOS_sSEED/          a `kstar train` run (validated checkpoint selection)
        eval_TASK_seedS_nE.json                 its closed-loop evaluation (`kstar eval`)
    OUT/report.md, OUT/report.json, OUT/plots/  the report, rebuilt from whatever cells are done
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from kstar.baselines.act import ACT_CAMERAS, ACT_STEPS, evaluate_act, train_act, trained_act_steps
from kstar.data.collect import collect
from kstar.data.store import EpisodeStore
from kstar.evaluate import evaluate
from kstar.exceptions import BusyError, KStarError
from kstar.locks import DirectoryLock
from kstar.paths import ensure_writable_dir, write_text_atomic
from kstar.policy import preset
from kstar.policy.checkpoint import trained_steps
from kstar.policy.config import PRESETS
from kstar.policy.registry import BUILTIN_ORDER, policy_names
from kstar.protocol import EVAL_SEED, MAX_DECISIONS, VALIDATION_SEED, band_of, check_band, eval_file
from kstar.provenance import config_hash
from kstar.sim.executor import IK_SOLVERS
from kstar.sim.tasks import task_class, task_robot
from kstar.stats import bootstrap_difference, seed_paired_test, sign_test, wilson_interval
from kstar.train import train

# The paper's Table 1 (RLBench2, success %, mean over 3 seeds), for the report's side-by-side columns.
PAPER_TABLE1 = {
    100: {
        "kstar": {"push_box": 83.0, "lift_ball": 98.7, "handover_item_easy": 27.0, "pick_laptop": 43.7,
                  "sweep_dustpan": 89.0, "overall": 68.2},
        "dp-ee": {"push_box": 61.0, "lift_ball": 59.7, "handover_item_easy": 2.0, "pick_laptop": 10.3,
                  "sweep_dustpan": 69.7, "overall": 40.5},
        "dp-j": {"push_box": 62.7, "lift_ball": 43.3, "handover_item_easy": 0.0, "pick_laptop": 1.3,
                 "sweep_dustpan": 0.0, "overall": 21.5},
    },
    20: {
        "kstar": {"push_box": 79.3, "lift_ball": 87.0, "handover_item_easy": 23.7, "pick_laptop": 17.0,
                  "sweep_dustpan": 83.0, "overall": 58.0},
        "dp-ee": {"push_box": 34.7, "lift_ball": 34.3, "handover_item_easy": 0.7, "pick_laptop": 1.3,
                  "sweep_dustpan": 14.0, "overall": 17.0},
        "dp-j": {"push_box": 30.0, "lift_ball": 19.7, "handover_item_easy": 0.0, "pick_laptop": 0.0,
                 "sweep_dustpan": 0.0, "overall": 10.0},
    },
}  # fmt: skip
# Published figures for gym-aloha's tasks: ACT (Zhao et al., RSS 2023, Table I), trained on 50 scripted
# demonstrations with images; the paper under study reports ALOHA only on a real robot.
PUBLISHED_ALOHA = {"aloha_transfer_cube": 90.0, "aloha_insertion": 50.0}
# The paper's ablation on handover_item_easy (Table 4): ST-only 18.3, DP-EE-like 16.3.
PAPER_ABLATION = {"kstar": 27.0, "st-only": 18.3, "dp-ee": 16.3}

COLLECT_POLL_S = 30  # seconds between looks at a store another process is collecting

FEASIBILITY = (
    ("ik_failure_rate", "IK failures / decision", "pct"),
    ("ik_failures_per_episode", "IK failures / episode", "num"),
    ("arm_contact_rate", "arm-arm contacts / decision", "pct"),
    ("arm_contact_episode_rate", "episodes with arm-arm contact", "pct"),
    ("invalid_decision_rate", "invalid (NaN) decisions", "pct"),
    ("mean_min_joint_margin", "mean smallest joint-limit margin (rad)", "num"),
    ("decisions_per_episode", "decisions / episode", "num"),
    ("ms_per_decision", "policy ms / decision", "num"),
)


#: policies trained and run by another project's code (kstar.baselines), evaluated through kstar's server protocol
EXTERNAL_POLICIES = ("act",)


@dataclass
class BenchmarkPlan:
    tasks: tuple[str, ...]
    demos: tuple[int, ...] = (20, 100)
    policies: tuple[str, ...] = BUILTIN_ORDER
    seeds: int = 3
    config: str = "lowdim"
    steps: int | None = None
    checkpoint_every: int | None = None
    validate: int = 10
    episodes: int = 100
    eval_seed: int = EVAL_SEED
    workers: int = 2
    denoising_steps: int | None = None  # evaluate with this many DDIM steps instead of each checkpoint's own
    ik_seed: str = "predicted"  # "current": the IK is not seeded by KStar's predicted joints (kstar.evaluate)
    ik: str = "dls"  # the pose executor's IK, in validation and evaluation ("mink": kstar.sim.mink_ik)
    test_band: bool = False  # evaluate on the sealed test band (kstar.protocol.check_band): the final tables only
    overrides: dict = field(default_factory=dict)  # PolicyConfig fields changed from the preset, for every cell
    act_steps: int = ACT_STEPS  # training steps of an ACT cell (kstar.baselines.act; LeRobot's ALOHA recipe)

    def cells(self) -> list[tuple[str, int, str, int]]:
        """``(task, demos, policy, seed)`` in the order they run: seed by seed, so that a table that is still
        filling holds whole seeds; within a seed, by demo count (as given), task, then policy."""
        return [(t, d, p, s) for s in range(self.seeds) for d in self.demos for t in self.tasks for p in self.policies]


def check_plan(plan: BenchmarkPlan) -> None:

    for t in plan.tasks:
        task_class(t)
    bad = [p for p in plan.policies if p not in policy_names() and p not in EXTERNAL_POLICIES]
    if bad:
        raise KStarError(f"unknown policy {bad[0]!r}; policies: {', '.join([*policy_names(), *EXTERNAL_POLICIES])}")
    if plan.config not in PRESETS:
        raise KStarError(f"unknown config {plan.config!r}; configs: {', '.join(PRESETS)}")
    if not plan.demos or min(plan.demos) < 1 or plan.seeds < 1 or plan.episodes < 1:
        raise KStarError("--demos, --seeds and --episodes must be positive")
    if plan.ik not in IK_SOLVERS:
        raise KStarError(f"unknown --ik {plan.ik!r}; choose one of {', '.join(IK_SOLVERS)}")
    check_band(plan.eval_seed, plan.episodes, plan.test_band)


def _store(out: Path, task: str, config, ik: str = "dls") -> Path:
    """The plan's store of ``task``: its demonstrations driven through the executor's ``ik``, as the
    evaluation drives the policy (a mink plan's stores are ``..._mink``)."""
    obs = "lowdim" if config.obs_mode == "lowdim" else f"rgbd{config.image_size}"
    return out / "data" / (f"{task}_{obs}" + ("" if ik == "dls" else f"_{ik}"))


def _act_store(out: Path, task: str, config) -> Path:
    """ACT's store of ``task``: the same demonstrations (seeds 0 up) with its own camera at every step."""
    return out / "data" / f"{task}_act{config.image_size}"


def cell_dir(out: Path, task: str, demos: int, policy: str, seed: int) -> Path:
    return out / "runs" / task / policy / f"d{demos}_s{seed}"


def _eval_file(run: Path, plan: BenchmarkPlan, task: str) -> Path:
    return eval_file(run, task, plan.eval_seed, plan.episodes, plan.denoising_steps, plan.ik_seed, ik=plan.ik)


def run_benchmark(
    plan: BenchmarkPlan, out: str | Path, progress: bool = True, log: Callable[[str], None] = print
) -> dict:

    check_plan(plan)
    out = ensure_writable_dir(out, "benchmark directory")
    write_text_atomic(out / "plan.json", json.dumps(asdict(plan), indent=1))
    want = max(plan.demos)
    for task in plan.tasks:
        cfg = preset(plan.config, "kstar", **{**plan.overrides, "robot": task_robot(task)})
        if any(p not in EXTERNAL_POLICIES for p in plan.policies):
            _collect_or_wait(task, want, _store(out, task, cfg, plan.ik), cfg, plan.workers, log, plan.ik)
        if "act" in plan.policies:
            act_cfg = cfg.replace(obs_mode="rgbd", cameras=ACT_CAMERAS)
            _collect_or_wait(task, want, _act_store(out, task, cfg), act_cfg, plan.workers, log, frame_stride=1)
    cells = plan.cells()
    for i, (task, demos, policy, seed) in enumerate(cells, 1):
        if policy in EXTERNAL_POLICIES:
            tag = f"[{i}/{len(cells)}] {task} {policy} {demos} demos seed {seed}"
            _act_cell(plan, out, task, demos, seed, tag, log)
            write_report(out, plan)
            continue
        overrides = {**plan.overrides, "tasks": (task,), "robot": task_robot(task)}
        if plan.checkpoint_every:
            overrides["checkpoint_every"] = plan.checkpoint_every
        cfg = preset(plan.config, policy, **overrides)
        steps = plan.steps or cfg.train_steps
        run = cell_dir(out, task, demos, policy, seed)
        tag = f"[{i}/{len(cells)}] {task} {policy} {demos} demos seed {seed}"
        if trained_steps(run) >= steps and _eval_file(run, plan, task).exists():
            continue
        lock = DirectoryLock(run, "run directory")
        if not lock.acquire():  # another process (the same command in another shell) has this cell
            log(f"{tag}: skipped, {lock.holder_text()} has it")
            continue
        try:
            _run_cell(plan, out, cfg, run, task, demos, seed, steps, progress, tag, log)
        finally:
            lock.release()
        write_report(out, plan)
    return write_report(out, plan)


def _act_cell(plan, out: Path, task: str, demos: int, seed: int, tag: str, log: Callable[[str], None]) -> None:
    """Train (or resume) and evaluate one ACT cell (:mod:`kstar.baselines.act`) under the cell's lock."""
    cfg = preset(plan.config, "kstar", **{**plan.overrides, "robot": task_robot(task)})
    run = cell_dir(out, task, demos, "act", seed)
    f = _eval_file(run, plan, task)
    if trained_act_steps(run) >= plan.act_steps and f.exists():
        return
    lock = DirectoryLock(run, "run directory")
    if not lock.acquire():
        log(f"{tag}: skipped, {lock.holder_text()} has it")
        return
    try:
        if trained_act_steps(run) < plan.act_steps:
            log(f"{tag}: training {plan.act_steps} steps in {run}")
            train_act(_act_store(out, task, cfg), run, plan.act_steps, seed=seed, episodes=demos, log=log)
        if not f.exists():
            log(f"{tag}: evaluating {plan.episodes} episodes")
            s = evaluate_act(run, task, f, episodes=plan.episodes, seed=plan.eval_seed, ik_seed=plan.ik_seed,
                             test_band=plan.test_band)  # fmt: skip
            log(f"{tag}: {s['success_rate']:.0%} success")
    finally:
        lock.release()


def _collect_or_wait(
    task: str, want: int, store: Path, cfg, workers: int, log: Callable[[str], None], ik: str = "dls",
    frame_stride: int | None = None,
) -> None:  # fmt: skip
    """Collect the store up to ``want`` demos, or wait while another process collects it (every step's camera
    frames with ``frame_stride=1``: ACT's store, robot-only as a robot records it)."""
    lock = DirectoryLock(store, "episode store")
    while True:
        if lock.holder() is not None:  # another process is collecting it: do not even open it
            log(f"collect {task}: waiting, {lock.holder_text()} is collecting {store}")
            time.sleep(COLLECT_POLL_S)
            continue
        exists = (store / "zarr.json").exists()
        have = len(EpisodeStore.open(store)) if exists else 0
        if have >= want:
            return
        try:
            log(f"collect {task}: {want} demos into {store} (have {have})")
            cams = tuple(cfg.cameras) if cfg.obs_mode == "rgbd" else ()
            # a store collected --robot-only (by hand) is continued as one; the benchmark's own are complete
            robot_only = bool(EpisodeStore.open(store).meta.get("robot_only", False)) if exists else False
            stride = {} if frame_stride is None else {"frame_stride": frame_stride}
            collect(task, want, store, cameras=cams, image_size=cfg.image_size, workers=workers, resume=exists,
                    robot_only=robot_only or frame_stride is not None, ik=ik, **stride)  # fmt: skip
            return
        except BusyError as exc:
            log(f"collect {task}: waiting, {exc}")
            time.sleep(COLLECT_POLL_S)


def _run_cell(plan, out: Path, cfg, run: Path, task: str, demos: int, seed: int, steps: int, progress: bool,
              tag: str, log: Callable[[str], None]) -> None:  # fmt: skip
    """Train (or resume) one cell and evaluate it; the caller holds the cell's lock."""
    if trained_steps(run) < steps:
        log(f"{tag}: training {steps} steps in {run}")
        train(
            cfg,
            _store(out, task, cfg, plan.ik),
            run,
            steps=steps,
            seed=seed,
            resume=(run / "train_state").exists(),
            episodes=range(demos),
            progress=progress,
            validate=plan.validate,
            validate_ik_seed=plan.ik_seed,
            validate_ik=plan.ik,
        )
    if not _eval_file(run, plan, task).exists():
        log(f"{tag}: evaluating {plan.episodes} episodes")
        s = evaluate(
            run,
            task,
            episodes=plan.episodes,
            seed=plan.eval_seed,
            workers=plan.workers,
            denoising_steps=plan.denoising_steps,
            ik_seed=plan.ik_seed,
            test_band=plan.test_band,
            ik=plan.ik,
        )
        log(f"{tag}: {s['success_rate']:.0%} success")


def load_cells(out: Path, plan: BenchmarkPlan) -> list[dict]:
    """One row per evaluated cell of ``plan`` under ``out`` (its eval summary, run and provenance)."""
    rows = []
    for task, demos, policy, seed in plan.cells():
        run = cell_dir(out, task, demos, policy, seed)
        f = _eval_file(run, plan, task)
        if not f.exists():
            continue
        ev = json.loads(f.read_text())
        info = json.loads((run / "run.json").read_text())
        outcomes = {int(e["seed"]): bool(e["success"]) for e in ev.get("per_episode", [])}
        rows.append(
            {
                "task": task,
                "demos": demos,
                "policy": policy,
                "seed": seed,
                "run": str(run),
                "selected_step": info.get("step"),
                "validation": info.get("selected_by", {}).get("validation"),
                "eval_seed": ev["seed"],
                "band": ev.get("band", band_of(int(ev["seed"]))),
                "ci95": wilson_interval(sum(outcomes.values()), len(outcomes)) if outcomes else None,
                "outcomes": outcomes,
                "train_commit": info.get("commit", "unknown"),
                "eval_commit": ev.get("commit", "unknown"),
                "config_hash": config_hash(json.loads((run / "config.json").read_text())),
                **{
                    k: v
                    for k, v in ev.items()
                    if k not in ("per_episode", "videos", "checkpoint", "task", "policy", "seed", "commit")
                },
            }
        )
    return rows


def paired_comparison(rows: list[dict], task: str, demos: int, a: str, b: str) -> dict | None:
    """Policy ``a`` against ``b`` on the same evaluation episodes (matched by training seed and episode
    seed). Primary, with the training seed as the unit (:mod:`kstar.stats`): the per-seed differences,
    their paired t-test and a bootstrap over seeds and scenes. Secondary, pooling seeds x scenes: episodes
    only ``a`` solved, only ``b`` solved, the difference in success and the sign test."""
    cells = {(r["policy"], r["seed"]): r["outcomes"] for r in rows if (r["task"], r["demos"]) == (task, demos)}
    by_seed_a = {s: o for (p, s), o in cells.items() if p == a}
    by_seed_b = {s: o for (p, s), o in cells.items() if p == b}
    only_a = only_b = pairs = 0
    for (policy, seed), out_a in cells.items():
        out_b = cells.get((b, seed)) if policy == a else None
        if out_b is None:
            continue
        for ep in out_a.keys() & out_b.keys():
            pairs += 1
            only_a += out_a[ep] and not out_b[ep]
            only_b += out_b[ep] and not out_a[ep]
    if not pairs:
        return None

    def rates(by_seed: dict) -> dict:
        return {s: float(np.mean(list(o.values()))) for s, o in by_seed.items() if o}

    seeds = seed_paired_test(rates(by_seed_a), rates(by_seed_b))
    boot = bootstrap_difference(by_seed_a, by_seed_b)
    return {
        "task": task, "demos": demos, "a": a, "b": b, "pairs": pairs, "only_a": only_a, "only_b": only_b,
        "difference": (only_a - only_b) / pairs, "p_value": sign_test(only_a, only_b),
        "seed_differences": seeds["differences"], "seed_p_value": seeds["p_value"],
        "bootstrap_ci95": list(boot["ci"]),
    }  # fmt: skip


def _mean_std(values: Sequence[float]) -> tuple[float, float, int]:
    a = np.asarray(values, dtype=float)
    return float(a.mean()), float(a.std(ddof=0)), len(a)


def _fmt(values: Sequence[float], scale: float = 100.0, digits: int = 1) -> str:
    if not values:
        return "-"
    m, s, n = _mean_std(values)
    if n == 1:  # one training seed: no spread to show
        return f"{m * scale:.{digits}f}"
    return f"{m * scale:.{digits}f} ± {s * scale:.{digits}f} (n={n})"


def write_report(out: str | Path, plan: BenchmarkPlan) -> dict:
    out = Path(out)
    rows = load_cells(out, plan)
    summary: dict = {"plan": asdict(plan), "cells": rows, "tables": {}}
    lines = [
        "# kstar benchmark report",
        "",
        f"Config `{plan.config}`; policies {', '.join(plan.policies)}; {plan.seeds} training seed(s) per cell; "
        f"{plan.episodes} evaluation episodes per cell on seeds {plan.eval_seed} upward (the "
        f"{band_of(plan.eval_seed)} band; no demonstration used them), at most {MAX_DECISIONS} decisions each, "
        + (
            f"{plan.denoising_steps} DDIM steps per decision."
            if plan.denoising_steps
            else "each checkpoint's own DDIM steps per decision."
        )
        + (
            " The IK is seeded by KStar's predicted joints first."
            if plan.ik_seed == "predicted"
            else " The IK is seeded by the current joints only, for every policy."
        )
        + f" Checkpoints chosen by closed-loop success on {plan.validate} "
        f"validation seeds ({VALIDATION_SEED} upward) per task. Success in %, mean ± std over training seeds; "
        "the paper's Table 1 (RLBench2, images) in brackets, and for gym-aloha's tasks ACT's published figures "
        "(Zhao et al., 2023). Cells done: "
        f"{len(rows)} of {len(plan.cells())}.",
        "",
    ]
    done = {(r["task"], r["demos"], r["policy"], r["seed"]) for r in rows}
    missing = [c for c in plan.cells() if c not in done]
    if missing:
        lines += [
            "Not yet evaluated (rerun the same `kstar benchmark` command to continue): "
            + ", ".join(f"{t}/{p}/{d} demos/seed {s}" for t, d, p, s in missing)
            + ".",
            "",
        ]
    commits = sorted({r["train_commit"] for r in rows} | {r["eval_commit"] for r in rows})
    summary["commits"] = commits
    if rows:
        lines += [
            f"Code: trained and evaluated at commit{'s' if len(commits) > 1 else ''} {', '.join(commits)}; "
            f"config hashes {', '.join(sorted({r['config_hash'] for r in rows}))} (one per policy and task when "
            "the cells share one configuration). 95% intervals are Wilson intervals over the episodes of a cell.",
            "",
        ]
    lines += _success_lines(plan, rows, summary["tables"])
    lines += _feasibility_lines(plan, rows)
    lines += _phase_lines(plan, rows)
    lines += _paired_lines(plan, rows, summary)
    lines += ["## Cells", "", "| task | demos | policy | seed | success (95% CI) | selected step (validation) | "
              "episodes/min | commit |", "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        v = r["validation"]
        sel = f"{r['selected_step']}" + (f" ({v['success_rate']:.0%} of {v['episodes']})" if v else "")
        ci = f" ({100 * r['ci95'][0]:.0f}-{100 * r['ci95'][1]:.0f})" if r["ci95"] else ""
        lines.append(
            f"| {r['task']} | {r['demos']} | {r['policy']} | {r['seed']} | {r['success_rate']:.0%}{ci} | {sel} | "
            f"{r['episodes_per_minute']:.1f} | {r['train_commit']} |"
        )
    plots = _plots(out, plan, rows)
    if plots:
        lines += ["", "## Plots", ""] + [f"![{p.stem}](plots/{p.name})" for p in plots]
    write_text_atomic(out / "report.md", "\n".join(lines) + "\n")
    write_text_atomic(out / "report.json", json.dumps(summary, indent=1))
    summary["report"] = str(out / "report.md")
    return summary


def _success_lines(plan: BenchmarkPlan, rows: list[dict], tables: dict) -> list[str]:
    """The success table per demo count (mean ± std over seeds, the paper's figures in brackets)."""
    lines: list[str] = []
    for demos in plan.demos:
        lines += [f"## Success rate, {demos} demonstrations", ""]
        lines += ["| policy | " + " | ".join(plan.tasks) + " | overall |", "|---" * (len(plan.tasks) + 2) + "|"]
        table = {}
        for policy in plan.policies:
            cells, per_seed = [], {}
            for task in plan.tasks:
                vals = [
                    r["success_rate"] for r in rows if (r["task"], r["demos"], r["policy"]) == (task, demos, policy)
                ]
                for r in rows:
                    if (r["task"], r["demos"], r["policy"]) == (task, demos, policy):
                        per_seed.setdefault(r["seed"], []).append(r["success_rate"])
                paper = PAPER_TABLE1.get(demos, {}).get(policy, {}).get(task)
                cells.append(_fmt(vals) + (f" [{paper:.1f}]" if paper is not None else ""))
                table[f"{policy}/{task}"] = _mean_std(vals)[:2] if vals else None
            overall = [np.mean(v) for v in per_seed.values() if len(v) == len(plan.tasks)]
            # the paper's overall is over its five tasks: beside ours only when ours covers the same five
            five = set(plan.tasks) == set(PAPER_TABLE1[100]["kstar"]) - {"overall"}
            paper = PAPER_TABLE1.get(demos, {}).get(policy, {}).get("overall") if five else None
            cells.append(_fmt(overall) + (f" [{paper:.1f}]" if paper is not None else ""))
            table[f"{policy}/overall"] = _mean_std(overall)[:2] if overall else None
            lines.append(f"| {policy} | " + " | ".join(cells) + " |")
        if any(t in PUBLISHED_ALOHA for t in plan.tasks):
            act = [f"[{PUBLISHED_ALOHA[t]:.0f}]" if t in PUBLISHED_ALOHA else "-" for t in plan.tasks]
            lines.append("| ACT, published (scripted demos, images) | " + " | ".join(act) + " | - |")
        tables[str(demos)] = table
        lines.append("")
    return lines


def _feasibility_lines(plan: BenchmarkPlan, rows: list[dict]) -> list[str]:
    """The kinematic-feasibility table per demo count (docs/benchmark.md)."""
    lines: list[str] = []
    lines += [
        "## Kinematic feasibility (per decision during evaluation, mean over cells)",
        "",
        "IK failure: a predicted pose unreachable within joint limits (over 1 cm or 0.05 rad after the solver). "
        "Arm-arm contact: any contact between the two robots while executing a decision.",
        "",
    ]
    for demos in plan.demos:
        lines += [f"### {demos} demonstrations", ""]
        lines += ["| policy | task | " + " | ".join(h for _, h, _ in FEASIBILITY) + " |"]
        lines += ["|---|---" + "|---" * len(FEASIBILITY) + "|"]
        for policy in plan.policies:
            for task in [*plan.tasks, "all"]:
                sel = [r for r in rows if r["demos"] == demos and r["policy"] == policy and task in ("all", r["task"])]
                if not sel:
                    continue
                vals = []
                for key, _, kind in FEASIBILITY:
                    v = [r[key] for r in sel if np.isfinite(r.get(key, np.nan))]
                    vals.append(_fmt(v) if kind == "pct" else _fmt(v, scale=1.0, digits=2))
                name = f"**{task}**" if task == "all" else task
                lines.append(f"| {policy} | {name} | " + " | ".join(vals) + " |")
        lines.append("")
    return lines


def _paired_lines(plan: BenchmarkPlan, rows: list[dict], summary: dict) -> list[str]:
    """The first policy of the plan against each other one, task by task, on the same episodes."""
    found = [
        c
        for task in plan.tasks
        for demos in plan.demos
        for other in plan.policies[1:]
        if (c := paired_comparison(rows, task, demos, plan.policies[0], other)) is not None
    ]
    summary["paired"] = found
    if not found:
        return []
    lines = [
        f"## Paired comparisons ({plan.policies[0]} against each other policy, same evaluation episodes)",
        "",
        "The training seed is the unit: per-seed differences in success (points), their paired t-test "
        "(two-sided; `-` with one seed) and a 95% bootstrap interval of the difference resampling seeds, then "
        "scenes within each seed. Secondary, pooling seeds x scenes (the same scenes at every seed, so not "
        "independent): the episodes only one of the two solved and their exact sign test.",
        "",
        "| task | demos | against | per-seed difference | p (seeds, paired t) | bootstrap 95% | pairs | only "
        + plan.policies[0]
        + " | only the other | p (episodes, sign) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in found:
        per_seed = ", ".join(f"{100 * d:+.0f}" for d in c["seed_differences"])
        p_seed = "-" if math.isnan(c["seed_p_value"]) else f"{c['seed_p_value']:.3g}"
        lo, hi = c["bootstrap_ci95"]
        lines.append(
            f"| {c['task']} | {c['demos']} | {c['b']} | {per_seed} | {p_seed} | [{100 * lo:+.1f}, {100 * hi:+.1f}] | "
            f"{c['pairs']} | {c['only_a']} | {c['only_b']} | {c['p_value']:.3g} |"
        )
    return lines + [""]


def _phase_lines(plan: BenchmarkPlan, rows: list[dict]) -> list[str]:
    """Per task, the share of episodes that reached each of its phases (mean over training seeds)."""

    lines = [
        "## Phases reached (% of evaluation episodes whose furthest phase is at least this one)",
        "",
        "Each task's phases are in its docstring (`kstar.sim.tasks`); the last one is success.",
        "",
    ]
    for task in plan.tasks:
        phases = task_class(task).phases
        sel = [r for r in rows if r["task"] == task and r.get("phase_rates")]
        if not sel:
            continue
        lines += [f"### {task}", "", "| policy | demos | " + " | ".join(phases) + " |"]
        lines += ["|---|---" + "|---" * len(phases) + "|"]
        for demos in plan.demos:
            for policy in plan.policies:
                cell = [r for r in sel if (r["demos"], r["policy"]) == (demos, policy)]
                if cell:
                    vals = [_fmt([r["phase_rates"].get(ph, float("nan")) for r in cell]) for ph in phases]
                    lines.append(f"| {policy} | {demos} | " + " | ".join(vals) + " |")
        lines.append("")
    return lines


def _plots(out: Path, plan: BenchmarkPlan, rows: list[dict]) -> list[Path]:
    if not rows:
        return []
    import matplotlib  # plots only: matplotlib is slow to import

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # plots only: matplotlib is slow to import

    (out / "plots").mkdir(exist_ok=True)
    made = []
    if len(plan.demos) > 1:
        fig, axes = plt.subplots(1, len(plan.tasks), figsize=(3.2 * len(plan.tasks), 3), squeeze=False)
        for ax, task in zip(axes[0], plan.tasks, strict=True):
            for policy in plan.policies:
                xs, ms, ss = [], [], []
                for d in plan.demos:
                    v = [r["success_rate"] for r in rows if (r["task"], r["demos"], r["policy"]) == (task, d, policy)]
                    if v:
                        xs.append(d)
                        ms.append(100 * np.mean(v))
                        ss.append(100 * np.std(v))
                if xs:
                    ax.errorbar(xs, ms, yerr=ss, marker="o", capsize=3, label=policy)
            ax.set_title(task, fontsize=9)
            ax.set_xlabel("demonstrations")
            ax.set_ylim(-5, 105)
        axes[0][0].set_ylabel("success %")
        axes[0][-1].legend(fontsize=7)
        fig.tight_layout()
        made.append(out / "plots" / "success_vs_demos.png")
        _savefig_atomic(fig, made[-1])
        plt.close(fig)
    fig, axes = plt.subplots(2, len(plan.tasks), figsize=(3.2 * len(plan.tasks), 5.5), squeeze=False)
    for col, task in enumerate(plan.tasks):
        for r in rows:
            if r["task"] != task or r["demos"] != max(plan.demos):
                continue
            label = f"{r['policy']} s{r['seed']}"
            metrics = Path(r["run"]) / "metrics.jsonl"
            if metrics.exists():
                recs = [json.loads(line) for line in metrics.read_text().splitlines() if line.strip()]
                axes[0][col].semilogy([m["step"] for m in recs], [m["loss"] for m in recs], lw=0.8, label=label)
            val = Path(r["run"]) / "validation.jsonl"
            if val.exists():
                recs = [json.loads(line) for line in val.read_text().splitlines() if line.strip()]
                recs = sorted({m["step"]: m for m in recs}.values(), key=lambda m: m["step"])
                axes[1][col].plot([m["step"] for m in recs], [100 * m["success_rate"] for m in recs], "o-", label=label)
        axes[0][col].set_title(f"{task} ({max(plan.demos)} demos)", fontsize=9)
        axes[1][col].set_xlabel("training step")
        axes[1][col].set_ylim(-5, 105)
    axes[0][0].set_ylabel("training loss")
    axes[1][0].set_ylabel("validation success %")
    axes[0][0].legend(fontsize=6)
    fig.tight_layout()
    made.append(out / "plots" / "training_curves.png")
    _savefig_atomic(fig, made[-1])
    plt.close(fig)
    return made


def _savefig_atomic(fig, path: Path) -> None:
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.png")
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, path)
