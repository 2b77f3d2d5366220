"""Collecting demonstrations: run the scripted expert on seeds upward, keep the successes, store them.

Each episode records every control step (joints, velocities, grippers, tool-tip poses as the
simulator measures them, object state, the full simulator state), finds its keyframes
(:func:`~kstar.data.keyframes.keyframe_discovery`), and then renders the cameras at every keyframe and
every ``frame_stride``-th step by restoring the stored simulator states (not during the motion).

Seeds are tried in order from ``seed``; a seed's episode depends on that seed only, so W worker
processes store exactly what one process stores. ``resume`` continues a store after a kill: episodes
without their ``complete`` mark are removed and collection goes on from the seed after the last
stored one, so there is no duplicate and no gap.

``robot_only`` stores only what a real robot records: the simulator's object state and physics state
(:data:`~kstar.data.store.SIM_ARRAYS`) are used to render the frames and then dropped, so the store
looks like a robot's recording (the image configs train on it; ``lowdim`` refuses it).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kstar.data.audit import QUARANTINED_KINDS, audit, metadata_lost, quarantine, rebuild_metadata
from kstar.data.keyframes import keyframe_discovery
from kstar.data.store import SIM_ARRAYS, STEP_ARRAYS, Episode, EpisodeStore
from kstar.exceptions import DatasetError, KStarError
from kstar.locks import holds_lock
from kstar.paths import ensure_writable_dir
from kstar.protocol import EpisodeEval
from kstar.scene import IMAGE_SIZE
from kstar.sim.cameras import CAMERA_NAMES
from kstar.sim.executor import IK_SOLVERS
from kstar.sim.expert import run_expert_episode
from kstar.sim.light_meshes import DEFAULT_RATIO
from kstar.sim.mujoco_task import MujocoTask
from kstar.sim.tasks import make_env, task_class


class EpisodeRecorder:
    """Captures the per-step arrays of an episode (call :meth:`capture` after every control step)."""

    def __init__(self, env: MujocoTask):
        self.env = env
        self.rows: dict[str, list[np.ndarray]] = {k: [] for k in (*STEP_ARRAYS, *SIM_ARRAYS)}

    def reset(self) -> None:
        self.rows = {k: [] for k in (*STEP_ARRAYS, *SIM_ARRAYS)}
        self.capture()

    def capture(self, _info=None) -> None:
        env = self.env
        state = env.lowdim_state()
        self.rows["joint_positions"].append(state["joint_positions"].astype(np.float32))
        self.rows["joint_velocities"].append(state["joint_velocities"].astype(np.float32))
        self.rows["gripper_opening"].append(state["gripper_opening"].astype(np.float32))
        self.rows["gripper_open"].append(state["gripper_open"].astype(bool))
        self.rows["gripper_command"].append(env.gripper_cmd_open.astype(bool))
        self.rows["tool_poses"].append(state["tool_poses"].astype(np.float32))
        self.rows["commanded_joints"].append(env.q_target.astype(np.float32))
        self.rows["commanded_tool_poses"].append(env.commanded_tool_poses().astype(np.float32))
        self.rows["object_state"].append(state["object_state"].astype(np.float32))
        self.rows["sim_state"].append(env.sim_state())

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.stack(v) for k, v in self.rows.items()}


def render_frames(env: MujocoTask, sim_states: np.ndarray, steps: Sequence[int], cameras, size: int):
    """Camera arrays at ``steps``, rendered by restoring the stored simulator states."""
    out = {c: {"rgb": [], "depth": [], "extrinsics": [], "intrinsics": None} for c in cameras}
    for i in steps:
        env.set_sim_state(sim_states[i])
        frames = env.render(cameras, size=size)
        for c in cameras:
            out[c]["rgb"].append(frames[c].rgb)
            out[c]["depth"].append(frames[c].depth.astype(np.float16))
            out[c]["extrinsics"].append(frames[c].extrinsics.astype(np.float32))
            out[c]["intrinsics"] = frames[c].intrinsics
    return {c: {k: (np.stack(v) if k != "intrinsics" else v) for k, v in d.items()} for c, d in out.items()}


def record_demo(
    env: MujocoTask,
    seed: int,
    cameras=CAMERA_NAMES,
    image_size: int = IMAGE_SIZE,
    frame_stride: int = 10,
    robot_only: bool = False,
    ik: str = "dls",
) -> tuple[Episode | None, EpisodeEval]:
    """Run the expert on ``seed``; the recorded episode when it succeeded, else None (``robot_only``:
    without the simulator-only arrays; ``ik``: the pose executor's IK the expert drives, as a policy
    evaluated with the same ``--ik`` will, so the demonstrations' joint postures are the executor's)."""
    recorder = EpisodeRecorder(env)
    result = run_expert_episode(
        env, seed, stop_on_success=False, on_step=recorder.capture, on_reset=recorder.reset, ik=ik
    )
    if not result.success:
        return None, result
    steps = recorder.arrays()
    keyframes = np.asarray(
        keyframe_discovery(steps["joint_velocities"], steps["gripper_open"], arm_dof=env.arm_dof), dtype=np.int64
    )
    frame_steps = np.array(
        sorted(set(keyframes.tolist()) | set(range(0, len(keyframes) and steps["sim_state"].shape[0], frame_stride)))
    )
    cams = render_frames(env, steps["sim_state"], frame_steps, cameras, image_size) if cameras else {}
    if robot_only:
        steps = {k: v for k, v in steps.items() if k not in SIM_ARRAYS}
    episode = Episode(
        seed=seed,
        task=env.task_name,
        robot=env.robot_name,
        instruction=env.instruction,
        steps=steps,
        keyframes=keyframes,
        frame_steps=frame_steps,
        cameras=cams,
        info={"task": env.task_name, **result.to_dict()},
    )
    return episode, result


# ---------------------------------------------------------------------------- worker processes
_worker_env: MujocoTask | None = None  # one environment per worker process
_worker_args: tuple = ()


def _init_worker(
    task: str, image_size: int, cameras, frame_stride: int, mesh_ratio: float, robot_only: bool, ik: str
) -> None:
    global _worker_env, _worker_args

    _worker_env = make_env(task, image_size=image_size, visual_mesh_ratio=mesh_ratio)
    _worker_args = (tuple(cameras), image_size, frame_stride, robot_only, ik)


def _record_in_worker(seed: int):
    assert _worker_env is not None
    return record_demo(_worker_env, seed, *_worker_args)


@dataclass
class CollectReport:
    task: str
    out: str
    demos: int
    new_demos: int
    failures: list[dict] = field(default_factory=list)
    seconds: float = 0.0
    workers: int = 1
    seeds: list[int] = field(default_factory=list)
    dropped_incomplete: list[str] = field(default_factory=list)  # half-written episodes removed on resume
    dropped_damaged: list[dict] = field(default_factory=list)  # damaged episodes removed on resume
    recollected: list[str] = field(default_factory=list)  # of those, recollected under their own name
    quarantined: list[dict] = field(default_factory=list)  # foreign, duplicate or copied episodes moved aside
    rebuilt_metadata: bool = False  # the store's lost top-level metadata was rebuilt from its episodes

    def to_dict(self) -> dict:
        return {
            "task": self.task,
            "out": self.out,
            "demos": self.demos,
            "new_demos": self.new_demos,
            "failures": len(self.failures),
            "failed_seeds": [f["seed"] for f in self.failures],
            "seconds": self.seconds,
            "workers": self.workers,
            "dropped_incomplete": self.dropped_incomplete,
            "dropped_damaged": self.dropped_damaged,
            "recollected": self.recollected,
            "quarantined": self.quarantined,
            "rebuilt_metadata": self.rebuilt_metadata,
            "demos_per_minute": 60.0 * self.new_demos / self.seconds if self.seconds > 0 else 0.0,
            "demos_per_minute_per_core": 60.0 * self.new_demos / self.seconds / self.workers
            if self.seconds > 0
            else 0.0,
        }


def _open_store(out: Path, task: str, robot: str, cameras, image_size: int, frame_stride: int, seed: int,
                resume: bool, visual_mesh_ratio: float, robot_only: bool, ik: str = "dls"):  # fmt: skip
    """The store to fill, the next seed, and (on resume) what its repair removed and must be recollected,
    and the faulty episodes it moved aside (:mod:`kstar.data.audit`)."""
    rebuilt = False
    if resume and metadata_lost(out):  # every episode may be intact: rebuild from them, or refuse in one line
        rebuild_metadata(out, task, robot, cameras, image_size, frame_stride, robot_only)
        rebuilt = True
    if not (resume and out.exists() and (out / "zarr.json").exists()):
        store = EpisodeStore.create(out, task, robot, cameras, image_size, frame_stride)
        store.update_meta(visual_mesh_ratio=visual_mesh_ratio, robot_only=robot_only, ik=ik)
        return store, seed, {"incomplete": [], "damaged": [], "quarantined": [], "rebuilt": False}, []
    store = EpisodeStore.open(out, mode="a")
    if rebuilt:
        store.update_meta(visual_mesh_ratio=visual_mesh_ratio)
    expected = {"task": task, "robot": robot, "cameras": list(cameras), "image_size": image_size,
                "frame_stride": frame_stride, "robot_only": robot_only, "ik": ik}  # fmt: skip
    before = {"robot_only": False, "ik": "dls"}  # stores from before these keys: every array, the default IK
    for key, value in expected.items():
        had = store.meta.get(key, before.get(key))
        if had != value:
            raise DatasetError(
                f"{out} was collected with {key}={had!r}, not {value!r}; "
                "resume with the same settings or choose another --out"
            )
    repaired = store.repair()
    faults = [f for f in audit(store, full=False) if f.kind in QUARANTINED_KINDS]
    repaired["quarantined"] = [{**f.to_dict(), "to": str(quarantine(store, f))} for f in faults]
    repaired["rebuilt"] = rebuilt
    redo = [(n, sd) for n, sd, _ in repaired["damaged"] if sd is not None]
    seeds = store.seeds() + [sd for _, sd in redo]
    return store, (max(seeds) + 1 if seeds else seed), repaired, redo


class _Collector:
    """Stores each successful expert episode, logs every try, counts towards ``demos``."""

    def __init__(self, store: EpisodeStore, report: CollectReport, demos: int, on_progress):
        self.store, self.report, self.demos, self.on_progress = store, report, demos, on_progress
        self.log_path = store.path / "collect_log.jsonl"

    @property
    def done(self) -> bool:
        return self.report.demos >= self.demos

    def __call__(self, episode: Episode | None, result: EpisodeEval, name: str | None = None) -> None:
        report = self.report
        with self.log_path.open("a") as log:
            log.write(json.dumps({"seed": result.seed, "success": result.success, "reason": result.reason}) + "\n")
        if episode is None:
            report.failures.append({"seed": result.seed, "reason": result.reason})
            return
        self.store.write(episode, name)
        if name is not None:
            report.recollected.append(name)
        report.demos += 1
        report.new_demos += 1
        report.seeds.append(result.seed)
        if self.on_progress is not None:
            self.on_progress(report.demos, self.demos)


@holds_lock("out", "episode store")
def collect(
    task: str,
    demos: int,
    out: str | Path,
    seed: int = 0,
    image_size: int = IMAGE_SIZE,
    cameras: Sequence[str] = CAMERA_NAMES,
    frame_stride: int = 10,
    workers: int = 1,
    resume: bool = False,
    on_progress: Callable[[int, int], None] | None = None,
    max_attempts_factor: int = 3,
    visual_mesh_ratio: float = DEFAULT_RATIO,
    robot_only: bool = False,
    ik: str = "dls",
) -> CollectReport:
    """Collect ``demos`` successful demonstrations of ``task`` into the store ``out`` (the expert driving the
    pose executor with ``ik``, recorded in the store's metadata)."""

    cls = task_class(task)
    if not cls.lightens_visual_meshes:
        visual_mesh_ratio = 1.0  # gym-aloha's meshes are drawn as they are
    unknown = [c for c in cameras if c not in CAMERA_NAMES]
    if unknown:
        raise KStarError(f"unknown camera(s) {', '.join(unknown)}; cameras are {', '.join(CAMERA_NAMES)}")
    if demos < 1 or workers < 1 or frame_stride < 1 or image_size < 8:
        raise KStarError("--demos, --workers and the frame stride must be positive and --image-size at least 8")
    if ik not in IK_SOLVERS:
        raise KStarError(f"unknown --ik {ik!r}; choose one of {', '.join(IK_SOLVERS)}")
    out = Path(out)
    ensure_writable_dir(out.parent if not out.exists() else out, "store folder")
    cams = tuple(cameras)
    store, s, repaired, redo = _open_store(
        out, task, cls.robot_name, cams, image_size, frame_stride, seed, resume, visual_mesh_ratio, robot_only, ik
    )
    have = len(store)
    report = CollectReport(task=task, out=str(out), demos=have, new_demos=0, workers=workers)
    report.dropped_incomplete = list(repaired["incomplete"])
    report.dropped_damaged = [{"episode": n, "seed": sd, "problem": why} for n, sd, why in repaired["damaged"]]
    report.quarantined = repaired["quarantined"]
    report.rebuilt_metadata = repaired["rebuilt"]
    handle = _Collector(store, report, demos, on_progress)
    start = time.perf_counter()
    attempts_left = max_attempts_factor * max(demos - have, 1) + 10
    env = make_env(task, image_size=image_size, visual_mesh_ratio=visual_mesh_ratio) if redo or workers == 1 else None
    for name, sd in redo:  # damaged episodes first, each under its own name and seed
        if not handle.done:
            handle(*record_demo(env, sd, cams, image_size, frame_stride, robot_only, ik), name=name)
    if workers == 1:
        while not handle.done and attempts_left > 0:
            handle(*record_demo(env, s, cams, image_size, frame_stride, robot_only, ik))
            s, attempts_left = s + 1, attempts_left - 1
    else:
        ctx = mp.get_context("spawn")
        args = (task, image_size, cams, frame_stride, visual_mesh_ratio, robot_only, ik)
        with ctx.Pool(workers, initializer=_init_worker, initargs=args) as pool:
            pending = []
            while not handle.done and attempts_left > 0:
                while len(pending) < 2 * workers:
                    pending.append(pool.apply_async(_record_in_worker, (s,)))
                    s += 1
                handle(*pending.pop(0).get())  # in seed order: the same episodes as one process
                attempts_left -= 1
            pool.terminate()
    if env is not None:
        env.close()
    report.seconds = time.perf_counter() - start
    if report.demos < demos:
        raise KStarError(
            f"{task}: only {report.demos} of {demos} demos after {len(report.failures)} expert failures; "
            f"see {handle.log_path}"
        )
    return report
