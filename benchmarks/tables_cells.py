"""Issue 17's cells: which the tables need, which are finished, and the lanes' bookkeeping around them.

``PLANS`` is the final plan of each benchmark directory of ``benchmarks/tables.sh``; a cell is finished when
every plan that holds it has its evaluation (KStar's 100-demo cells: both IK seeds). A machine's
``outputs/`` does not always outlive a session, so the lanes keep every finished cell's small files
(``CELL_FILES``: configuration, normalisation statistics, metrics, validation, evaluations and the training
state's step counter; no weights) in ``docs/results/tables/cells/``, one ``DIR.tar.xz`` per benchmark directory
(:func:`archive`, committed; written deterministically, so an unchanged cell leaves the file as it was) and put
them back before they start (:func:`restore`): ``kstar benchmark`` then counts those cells as done.
``python benchmarks/tables.py restore`` unpacks every archived cell into ``outputs/tables`` for the analyses
of ``benchmarks/`` that read cell folders. Before its
queue a lane collects one of the stores the queue needs first (:func:`collect_stores`), and it skips a queue
command whose cells are all finished (:func:`pending`). :func:`status` says where the tables stand.
``benchmarks/tables.py`` builds the tables from the finished cells and is the command line of all this.
"""

from __future__ import annotations

import argparse
import io
import json
import tarfile
import time
from pathlib import Path

from kstar.benchmark import BenchmarkPlan, _collect_or_wait, _store, cell_dir
from kstar.locks import DirectoryLock
from kstar.policy import preset
from kstar.protocol import TABLES_V1_SEED, eval_file
from kstar.sim.tasks import task_robot

PANDA = ("push_box", "lift_ball", "handover_item_easy", "pick_laptop", "sweep_dustpan")
ALOHA = ("aloha_transfer_cube", "aloha_insertion")
#: the order in which benchmarks/tables.sh's queue takes the tasks within a seed (its PANDA and ALOHA): the tasks
#: whose two seeds disagreed most first (sweep 67/33 for KStar, pick, handover), push_box and lift_ball (100 for
#: every policy over two seeds) last, so that a session ending mid-seed has filled the cells that decide something
QUEUE_ORDER = ("sweep_dustpan", "pick_laptop", "handover_item_easy", "push_box", "lift_ball", *ALOHA)
# tables v1: the tag's `cpu` preset (the main code's `cpu-privileged`), evaluated on seeds 100000 upward
COMMON = dict(config="cpu", seeds=3, validate=10, episodes=100, workers=1, ik_seed="current", eval_seed=TABLES_V1_SEED)
#: the final plan of each directory (benchmarks/tables.sh fills them in this order)
PLANS = {
    "panda100": BenchmarkPlan(tasks=PANDA, demos=(100,), policies=("kstar", "dp-ee", "st-only", "dp-j"), **COMMON),
    "aloha": BenchmarkPlan(tasks=ALOHA, demos=(50,), policies=("kstar", "dp-ee"), **COMMON),
    "panda20": BenchmarkPlan(tasks=PANDA, demos=(20,), policies=("kstar", "dp-ee", "dp-j"), **COMMON),
    "panda100_ik_predicted": BenchmarkPlan(
        tasks=PANDA, demos=(100,), policies=("kstar",), **{**COMMON, "ik_seed": "predicted"}
    ),
}
DIRS = {"panda100_ik_predicted": "panda100"}


#: what a finished cell keeps (paths inside its run directory); the weights stay on the machine
CELL_FILES = ("run.json", "config.json", "stats.json", "metrics.jsonl", "validation.jsonl", "train_state/trainer.json")


def _cells_needed(out: Path, plans: dict[str, BenchmarkPlan] | None) -> dict[Path, list[Path]]:
    """Every cell's run directory under ``out`` with the evaluation files that finish it: those of every plan
    (``PLANS`` by default, each in ``out / NAME``, or the directory ``DIRS`` names) that holds it."""
    need: dict[Path, list[Path]] = {}
    for name, plan in (PLANS if plans is None else plans).items():
        bench = out / DIRS.get(name, name)
        for task, demos, policy, seed in plan.cells():
            run = cell_dir(bench, task, demos, policy, seed)
            need.setdefault(run, []).append(
                eval_file(run, task, plan.eval_seed, plan.episodes, plan.denoising_steps, plan.ik_seed)
            )
    return need


def finished_cells(out: Path, plans: dict[str, BenchmarkPlan] | None = None) -> dict[Path, list[Path]]:
    """The cells of :func:`_cells_needed` whose evaluation files are all there."""
    return {run: evals for run, evals in _cells_needed(out, plans).items() if all(f.is_file() for f in evals)}


def _tar(cells: Path, bench: str) -> Path:
    return cells / f"{bench}.tar.xz"


def read_archive(path: Path) -> dict[str, bytes]:
    """Every file of one archive, by its path inside ``cells`` (``panda100/runs/...``)."""
    if not path.is_file():
        return {}
    with tarfile.open(path, "r:xz") as tar:
        return {m.name: tar.extractfile(m).read() for m in tar.getmembers() if m.isfile()}


def write_archive(path: Path, files: dict[str, bytes]) -> None:
    """``files`` as a tar.xz whose bytes depend only on the files (sorted, no times or owners), written atomically."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:xz", format=tarfile.PAX_FORMAT) as tar:
        for name in sorted(files):
            info = tarfile.TarInfo(name)
            info.size, info.mode, info.mtime = len(files[name]), 0o644, 0
            tar.addfile(info, io.BytesIO(files[name]))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(buf.getvalue())
    tmp.replace(path)


def archive(out: Path, cells: Path, plans: dict[str, BenchmarkPlan] | None = None) -> list[str]:
    """Add the small files of every finished cell under ``out`` to ``cells / DIR.tar.xz`` (kept in git)."""
    done, grouped = [], {}
    for run, evals in finished_cells(out, plans).items():
        rel = run.relative_to(out)
        files = grouped.setdefault(rel.parts[0], {})
        for f in [run / c for c in CELL_FILES] + evals:
            if f.is_file():
                files[str(rel / f.relative_to(run))] = f.read_bytes()
        done.append(str(rel))
    for bench, files in grouped.items():
        old = read_archive(_tar(cells, bench))
        if {**old, **files} != old:
            write_archive(_tar(cells, bench), {**old, **files})
    return done


def restore(out: Path, cells: Path, plans: dict[str, BenchmarkPlan] | None = None) -> list[str]:
    """Put the archived cells back under ``out`` where their run directory is missing."""
    done, by_run = [], {}  # per benchmark directory: its archive's files grouped by their cell's run directory
    for run in _cells_needed(out, plans):
        rel = run.relative_to(out)
        bench = rel.parts[0]
        if bench not in by_run:
            by_run[bench] = {}
            for name, data in read_archive(_tar(cells, bench)).items():
                by_run[bench].setdefault(Path(*Path(name).parts[: len(rel.parts)]), {})[name] = data
        files = by_run[bench].get(rel, {})
        if str(rel / "train_state" / "trainer.json") in files and not run.exists():
            for name, data in files.items():
                dest = out / name
                dest.parent.mkdir(parents=True, exist_ok=True)
                dest.write_bytes(data)
            done.append(str(rel))
    return done


def stores_by_need(out: Path, plans: dict[str, BenchmarkPlan] | None = None) -> list[tuple[str, Path, int]]:
    """The demonstration stores of every plan as ``(task, store, demos)``, in the order of ``benchmarks/tables.sh``'s
    queue: the stores whose tasks have an unfinished cell earliest in it first (the 100- and 50-demo cells of
    KStar, DP-EE and ST-only seed by seed, then the 20-demo column task by task, then DP-J with 100 demos and with
    20, task by task); a store that two plans share
    (``panda20`` reads the first 20 demos of ``panda100``'s) once, with the demos its first unfinished cells need
    (20 while the 20-demo column is what the queue reaches first: the other 80 are collected when the 100-demo DP-J
    cells come), or the most demos of its plans once all its cells are finished."""
    done = finished_cells(out, plans)
    need: dict[Path, list[tuple[tuple[int, int], int]]] = {}  # store: ((queue stage, place in it), demos) per cell
    task_of: dict[Path, str] = {}
    for name, plan in (PLANS if plans is None else plans).items():
        bench = out / DIRS.get(name, name)
        home = out / "panda100" if name == "panda20" else bench  # panda20/data links to panda100/data
        for task in plan.tasks:
            store = _store(home, task, preset(plan.config, "kstar", robot=task_robot(task)))
            task_of[store] = task
            need.setdefault(store, []).append(((3, 0), max(plan.demos)))  # after the queue: all its cells finished
            need[store] += [  # seed by seed in stage 0, task by task (all seeds) after
                ((2, int(name == "panda20")) if p == "dp-j" else (1, 0) if name == "panda20" else (0, s), d)
                for t, d, p, s in plan.cells()
                if t == task and cell_dir(bench, t, d, p, s) not in done
            ]
    first = {store: min(cells, key=lambda c: (c[0], -c[1])) for store, cells in need.items()}  # most demos on a tie
    order = sorted(first, key=lambda st: (first[st][0], QUEUE_ORDER.index(task_of[st])))  # within a stage: the queue's
    return [(task_of[store], store, first[store][1]) for store in order]


def collect_stores(out: Path, first: int = 2, log=print) -> list[str]:
    """Collect those of the ``first`` stores of :func:`stores_by_need` that are short of demos, skipping any another
    process is collecting. ``benchmarks/tables.sh`` runs this in each lane before its queue, so that on a fresh
    machine the two lanes collect the two stores the queue needs first at once, instead of one waiting for the
    other's (the queue collects the later ones when it reaches them: a session may end before it needs them).
    Each store is collected by ``kstar benchmark``'s own function, with the arguments its cells would give it."""
    collected = []
    for task, store, demos in stores_by_need(out)[:first]:
        lock = DirectoryLock(store, "episode store")
        if lock.holder() is not None:
            log(f"collect {task}: skipped, {lock.holder_text()} is collecting {store}")
            continue
        cfg = preset(PLANS["panda100" if task in PANDA else "aloha"].config, "kstar", robot=task_robot(task))
        _collect_or_wait(task, demos, store, cfg, 1, log)
        collected.append(str(store))
    return collected


def _trained(run: Path) -> bool:
    """Whether the cell's training has run all its steps (its last training state is at the final step)."""
    state, config = run / "train_state" / "trainer.json", run / "config.json"
    if not (state.is_file() and config.is_file()):
        return False
    saved = json.loads(config.read_text())
    return json.loads(state.read_text())["step"] >= saved.get("train_steps", saved.get("steps", 0))


def status(out: Path, plans: dict[str, BenchmarkPlan] | None = None) -> dict:
    """Where the tables stand: per plan the cells finished; every cell that is training or waiting for its
    evaluations, with its step and its training rate (the trainer's samples per second over the last ten
    logged steps; validation and evaluation time not counted); and the cells left to train (not at their last step)
    and the trained ones still missing an evaluation."""
    now = time.time()
    need, done = _cells_needed(out, plans), finished_cells(out, plans)
    counts: dict[str, list[int]] = {}
    for name, plan in (PLANS if plans is None else plans).items():
        bench = out / DIRS.get(name, name)
        cells = [cell_dir(bench, *c) for c in plan.cells()]
        counts[name] = [sum(c in done for c in cells), len(cells)]
    busy = []
    for run in need:
        metrics = run / "metrics.jsonl"
        if run in done or not metrics.is_file():
            continue
        logged = [json.loads(line) for line in metrics.read_text().splitlines()[-10:] if line.strip()]
        step = logged[-1]["step"] if logged else 0
        config = json.loads((run / "config.json").read_text())
        total = config.get("train_steps", config.get("steps"))  # tables v1's cells name it "steps"
        sps = [m["samples_per_second"] for m in logged if m.get("samples_per_second")]
        rate = sum(sps) / len(sps) * 60 / config["batch_size"] if sps else None
        busy.append({
            "cell": str(run.relative_to(out)), "step": step, "steps": total,
            "steps_per_minute": None if rate is None else round(rate, 1),
            "idle_minutes": round((now - metrics.stat().st_mtime) / 60, 1),
        })  # fmt: skip
    trained = {run for run in need if run in done or _trained(run)}
    left = {
        "to_train": len(need) - len(trained),
        "to_evaluate": sum(run in trained and run not in done for run in need),
    }
    return {"finished": counts, "in_progress": busy, "left": left}


def pending(args: list[str]) -> list[str]:
    """The cells of one ``kstar benchmark`` command of ``benchmarks/tables.sh``'s queue (its arguments) that are not
    finished: not trained to their last step or missing the command's evaluation. The lane skips a command with
    none, so that a fresh machine does not collect the store of a task whose cells of that command are all
    restored; the arguments the queue does not vary are those of ``COMMON``."""
    ap = argparse.ArgumentParser(prog="tables.py pending")
    for name in ("--tasks", "--demos", "--policies", "--out"):
        ap.add_argument(name, required=True)
    ap.add_argument("--seeds", type=int, required=True)
    ap.add_argument("--ik-seed", default=COMMON["ik_seed"])
    known, _ = ap.parse_known_args(args)
    plan = BenchmarkPlan(
        tasks=tuple(known.tasks.split(",")),
        demos=tuple(int(d) for d in known.demos.split(",")),
        policies=tuple(known.policies.split(",")),
        **{**COMMON, "seeds": known.seeds, "ik_seed": known.ik_seed},
    )
    out = Path(known.out)
    left = []
    for task, demos, policy, seed in plan.cells():
        run = cell_dir(out, task, demos, policy, seed)
        evals = eval_file(run, task, plan.eval_seed, plan.episodes, plan.denoising_steps, plan.ik_seed)
        if not (_trained(run) and evals.is_file()):
            left.append(str(run))
    return left
