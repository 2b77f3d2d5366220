"""Closed-loop evaluation of a trained policy, with the kinematic-feasibility figures (docs/benchmark.md).

Each episode resets the task to an evaluation seed (the development band from 150000 upward by
default, the sealed test band from 1000000 only with ``test_band``; :mod:`kstar.protocol`), then
asks the policy for at most 25 decisions. A decision is the first element of the predicted chunk:
a tool-tip pose and gripper command per arm, executed by the pose executor (IK seeded by the
policy's predicted joints when the kinematics regularizer is on). Per decision we record IK failures
(an arm's target unreachable within limits: position error over 1 cm or orientation error over
0.05 rad), arm-arm contacts during its execution, the smallest joint-limit margin along the path,
and the policy's own time. A prediction with NaN is an invalid decision (the
arms stay), not a crash. W worker processes (this one and W - 1 spawned ones, taking episodes from a shared
counter) evaluate the same seeds to the same results as one.
Every episode is :func:`kstar.rollout.rollout` (the one episode loop) with the agent the policy
registered: the policy answers ``select_action``, the loop executes it with its action space's executor.

DP-J (joint trajectories) decides in receding horizon instead: each decision predicts ``pred_horizon``
joint targets and executes the first ``action_horizon`` at the control rate. Its budget is in control
steps, not decisions: 1.5x the longest training demonstration (recorded in ``run.json``), so it gets
at least the time the expert needed; it has no IK, so its IK-failure figures are 0 by construction.

:class:`Validator` is the same rollout on the validation seeds (50000 upward), which `kstar train
--validate K` runs on every checkpoint to export the best.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import queue
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from kstar.exceptions import CheckpointError, KStarError
from kstar.paths import ensure_writable_dir
from kstar.policy import load_policy
from kstar.policy.checkpoint import read_run
from kstar.policy.registry import spec_for
from kstar.protocol import (
    EVAL_SEED,
    MAX_DECISIONS,
    VALIDATION_SEED,
    EpisodeEval,
    check_band,
    check_ik_seed,
    eval_file,
    summarize,
)
from kstar.provenance import code_commit
from kstar.rollout import rollout
from kstar.scene import IMAGE_SIZE
from kstar.sim.executor import IK_SOLVERS
from kstar.sim.mujoco_task import MujocoTask
from kstar.sim.tasks import make_env, task_class, task_robot
from kstar.sim.video import VideoRecorder


def run_policy_episode(
    policy,
    env: MujocoTask,
    seed: int,
    recorder=None,
    max_decisions: int = MAX_DECISIONS,
    ik_seed: str = "predicted",
    ik: str = "dls",
) -> EpisodeEval:
    """One closed-loop episode (:func:`kstar.rollout.rollout`) of the agent the policy registered
    (:mod:`kstar.policy.registry`); ``ik`` is the pose executor's IK (:data:`kstar.sim.executor.IK_SOLVERS`)."""
    agent = spec_for(policy.config).agent(policy)
    return rollout(agent, env, seed, recorder=recorder, max_decisions=max_decisions, ik_seed=ik_seed, ik=ik)


def _check(run: Path, task: str) -> None:
    """Refuse a checkpoint of another task or robot before loading anything heavy."""

    config, info = read_run(run)
    tasks = info.get("tasks") or list(config.tasks)
    if tasks and task not in tasks:
        raise CheckpointError(
            f"the checkpoint was trained on {', '.join(tasks)}, not {task}; "
            "evaluate it on its task or train one for this task"
        )

    if config.robot != task_robot(task):
        raise CheckpointError(
            f"the checkpoint is for robot {config.robot!r}; task {task} uses {task_robot(task)}: "
            "train one on this task's demos"
        )


def _check_request(
    task: str, seed: int, episodes: int, test_band: bool, ik_seed: str, max_decisions: int, ik: str = "dls"
) -> str:
    """Refuse an evaluation request in one line before anything loads; the seeds' band."""
    if max_decisions < 1:
        raise KStarError(f"--max-decisions must be at least 1, got {max_decisions}")
    if ik not in IK_SOLVERS:
        raise KStarError(f"unknown --ik {ik!r}; choose one of {', '.join(IK_SOLVERS)}")
    task_class(task)
    check_ik_seed(ik_seed)
    return check_band(seed, episodes, test_band)


def _take(counter, seeds: Sequence[int]) -> int | None:
    """The next seed nobody has taken yet (a shared counter: episodes go to whoever is free)."""
    with counter.get_lock():
        i = counter.value
        counter.value += 1
    return seeds[i] if i < len(seeds) else None


def _worker(run: str, task: str, denoising_steps, ik_seed: str, max_decisions: int, ik: str, seeds, counter, out):
    """A spawned evaluation process: load the policy once, then run episodes until the seeds run out."""
    try:
        torch.set_num_threads(1)
        policy = load_policy(run, denoising_steps)
        env = make_env(task, image_size=policy.config.image_size)
        while (s := _take(counter, seeds)) is not None:
            out.put(run_policy_episode(policy, env, s, ik_seed=ik_seed, max_decisions=max_decisions, ik=ik))
        env.close()
    except Exception as e:  # reaches the parent, which raises it
        out.put(f"evaluation worker failed: {type(e).__name__}: {e}")


def _evaluate_in_parallel(policy, env, run: Path, task: str, seeds, workers: int, on_episode, **kw) -> list:
    """``workers - 1`` spawned processes and this one take episodes from one shared counter.

    This process has the policy loaded already, so it starts on the first episode while the others
    import torch and the simulator (that start-up is what kept two workers at 1.55x one).
    """
    ctx = mp.get_context("spawn")
    counter, out = ctx.Value("i", 0), ctx.Queue()
    args = (
        str(run),
        task,
        kw["denoising_steps"],
        kw["ik_seed"],
        kw["max_decisions"],
        kw["ik"],
        list(seeds),
        counter,
        out,
    )
    procs = [ctx.Process(target=_worker, args=args, daemon=True) for _ in range(workers - 1)]
    for p in procs:
        p.start()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    results: list[EpisodeEval] = []

    def collect(block: bool) -> None:
        while len(results) < len(seeds):
            try:
                r = out.get(timeout=1.0) if block else out.get_nowait()
            except queue.Empty:
                if not block:
                    return
                if not any(p.is_alive() for p in procs) and out.empty():
                    raise KStarError(
                        f"the evaluation workers exited after {len(results)} of {len(seeds)} episodes "
                        "(out of memory?); rerun with --workers 1"
                    ) from None
                continue
            if isinstance(r, str):
                raise KStarError(r)
            results.append(r)
            if on_episode is not None:
                on_episode(r)

    try:
        while (s := _take(counter, seeds)) is not None:
            collect(block=False)
            r = run_policy_episode(
                policy, env, s, ik_seed=kw["ik_seed"], max_decisions=kw["max_decisions"], ik=kw["ik"]
            )
            results.append(r)
            if on_episode is not None:
                on_episode(r)
        collect(block=True)
    finally:
        torch.set_num_threads(threads)
        for p in procs:
            p.join(timeout=10)
            if p.is_alive():
                p.terminate()
    return sorted(results, key=lambda r: r.seed)


def evaluate(
    run: str | Path,
    task: str,
    episodes: int = 100,
    seed: int = EVAL_SEED,
    workers: int = 1,
    video_dir: str | Path | None = None,
    video_episodes: int = 2,
    on_episode=None,
    denoising_steps: int | None = None,
    ik_seed: str = "predicted",
    max_decisions: int = MAX_DECISIONS,
    test_band: bool = False,
    ik: str = "dls",
) -> dict:
    """Roll the run's policy out on ``episodes`` seeds from ``seed``; the summary (also written to RUN).

    The seeds must lie in one band (:func:`~kstar.protocol.check_band`); the sealed test band only with
    ``test_band``. The summary records the band.

    ``denoising_steps`` overrides the checkpoint's ``denoising_steps``, ``ik_seed`` chooses what seeds
    the IK (:func:`run_policy_episode`), ``max_decisions`` the decision budget (RLBench2's 25; DP-J keeps
    its own), ``ik`` the pose executor's IK; the results file's name says when any differs from the default.
    """
    band = _check_request(task, seed, episodes, test_band, ik_seed, max_decisions, ik)
    run = Path(run)
    _check(run, task)
    ensure_writable_dir(run, "checkpoint directory (the evaluation is written there)")
    if video_dir is not None:
        ensure_writable_dir(video_dir, "video folder")
    policy = load_policy(run, denoising_steps)
    start = time.perf_counter()
    results: list[EpisodeEval] = []
    seeds = list(range(seed, seed + episodes))
    videos = []
    if workers == 1 or video_dir is not None:
        env = make_env(task, image_size=policy.config.image_size)
        for i, s in enumerate(seeds):
            recorder = None
            if video_dir is not None and i < video_episodes:
                recorder = VideoRecorder(env)
            results.append(
                run_policy_episode(policy, env, s, recorder, max_decisions=max_decisions, ik_seed=ik_seed, ik=ik)
            )
            if recorder is not None and recorder.frames:
                tag = "success" if results[-1].success else "failure"
                videos.append(str(recorder.save(Path(video_dir) / f"{task}_seed{s}_{tag}.mp4")))
            if on_episode is not None:
                on_episode(results[-1])
        env.close()
    else:
        env = make_env(task, image_size=policy.config.image_size)
        try:
            results = _evaluate_in_parallel(
                policy, env, run, task, seeds, workers, on_episode,
                denoising_steps=denoising_steps, ik_seed=ik_seed, max_decisions=max_decisions, ik=ik,
            )  # fmt: skip
        finally:
            env.close()
    summary = summarize(task, results, time.perf_counter() - start, workers, task_class(task).phases)
    summary["checkpoint"] = str(run)
    summary["policy"] = policy.config.policy
    summary["seed"] = seed
    summary["band"] = band
    summary["denoising_steps"] = policy.config.denoising_steps
    summary["ik_seed"] = ik_seed
    summary["ik"] = ik
    summary["max_decisions"] = max_decisions
    summary["commit"] = code_commit()
    summary["videos"] = videos
    summary["per_episode"] = [asdict(r) for r in results]
    out = eval_file(run, task, seed, episodes, denoising_steps, ik_seed, max_decisions, ik)
    out.write_text(json.dumps(summary, indent=1))
    summary["results_file"] = str(out)
    return summary


def evaluate_remote(
    uri: str,
    task: str,
    episodes: int = 100,
    seed: int = EVAL_SEED,
    on_episode=None,
    ik_seed: str = "predicted",
    max_decisions: int = MAX_DECISIONS,
    test_band: bool = False,
    out: str | Path | None = None,
) -> dict:
    """:func:`evaluate` with the decisions asked of a policy server (``kstar serve``) through openpi's
    client, the simulator here; the summary is written to ``out`` when given."""
    from kstar.serve import RemoteAgent, connect

    band = _check_request(task, seed, episodes, test_band, ik_seed, max_decisions)
    client = connect(uri)
    meta = client.get_server_metadata()
    if meta.get("tasks") and task not in meta["tasks"]:
        raise CheckpointError(f"the served policy was trained on {', '.join(meta['tasks'])}, not {task}")
    if meta.get("robot") != task_robot(task):
        raise CheckpointError(
            f"the served policy is for robot {meta.get('robot')!r}; task {task} uses {task_robot(task)}"
        )
    env = make_env(task, image_size=meta.get("image_size") or IMAGE_SIZE)
    start = time.perf_counter()
    results: list[EpisodeEval] = []
    try:
        for s in range(seed, seed + episodes):
            agent = RemoteAgent(client)
            results.append(rollout(agent, env, s, max_decisions=max_decisions, ik_seed=ik_seed))
            if on_episode is not None:
                on_episode(results[-1])
    finally:
        env.close()
        client.close() if hasattr(client, "close") else None
    summary = summarize(task, results, time.perf_counter() - start, 1, task_class(task).phases)
    summary.update(
        server=uri, checkpoint=meta.get("checkpoint"), policy=meta.get("policy"), seed=seed, band=band,
        ik_seed=ik_seed, max_decisions=max_decisions, commit=code_commit(), videos=[],
        per_episode=[asdict(r) for r in results],
    )  # fmt: skip
    if out is not None:
        Path(out).write_text(json.dumps(summary, indent=1))
        summary["results_file"] = str(out)
    else:
        summary["results_file"] = "(not written: --out FILE keeps it)"
    return summary


class Validator:
    """Closed-loop success of each exported checkpoint on validation seeds; keeps the best one.

    The low-level loss says little about closed-loop success (a ``lowdim`` lift_ball policy went from
    100% to 36% while its loss kept falling), so, as diffusion_policy does with its rollout score, a run
    validated this way exports the checkpoint with the highest validation success at its top level
    (ties: fewer decisions per episode, then the later step). Records go to ``validation.jsonl``.
    ``ik_seed`` and ``ik`` execute the rollouts as the evaluation will (``kstar benchmark --ik-seed current``
    validates with ``current`` too: a handover checkpoint validated at 100% with predicted seeding).
    """

    def __init__(
        self,
        out: Path,
        tasks: Sequence[str],
        episodes: int,
        seed: int = VALIDATION_SEED,
        ik_seed: str = "predicted",
        ik: str = "dls",
    ):
        check_ik_seed(ik_seed)
        self.ik = ik
        if episodes > 0 and check_band(seed, episodes) != "validation":
            raise KStarError(f"validation seeds must lie in the validation band ({VALIDATION_SEED} upward), not {seed}")
        self.out, self.tasks, self.episodes, self.seed, self.ik_seed = out, list(tasks), episodes, seed, ik_seed
        self.path = out / "validation.jsonl"
        self.records: list[dict] = []
        if self.path.exists():
            self.records = [json.loads(line) for line in self.path.read_text().splitlines() if line.strip()]
        self._envs: dict = {}

    def best(self) -> dict | None:
        if not self.records:
            return None
        return max(self.records, key=lambda r: (r["success_rate"], -r["decisions_per_episode"], r["step"]))

    def __call__(self, step: int, export: Path) -> dict:

        policy = load_policy(export)
        results = []
        for task in self.tasks:
            if task not in self._envs:
                self._envs[task] = make_env(task, image_size=policy.config.image_size)
            env = self._envs[task]
            seeds = range(self.seed, self.seed + self.episodes)
            results += [run_policy_episode(policy, env, s, ik_seed=self.ik_seed, ik=self.ik) for s in seeds]
        record = {
            "step": step,
            "success_rate": float(np.mean([r.success for r in results])),
            "decisions_per_episode": float(np.mean([r.decisions for r in results])),
            "episodes": len(results),
            "seed": self.seed,
            "band": "validation",
            "ik_seed": self.ik_seed,
        }
        self.records = [r for r in self.records if r["step"] != step] + [record]
        with self.path.open("a") as f:
            f.write(json.dumps(record) + "\n")
        return record

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()
