"""One training loop for every policy: AdamW, warm-up + cosine (or constant), EMA, checkpoints, resume.

``train(config, data, out)`` trains on one or more episode stores (several = multi-task, conditioned
on the instruction). Every ``checkpoint_every`` steps and at the end it exports the EMA policy to
``out`` (``model.safetensors`` + ``config.json`` + ``stats.json`` + ``run.json``, also kept as
``out/checkpoints/step_N/``) and the training state to ``out/train_state``, which is also saved every
``state_every`` steps in between (an interrupted run loses fewer than that many steps). With ``validate=K`` each
checkpoint is also rolled out on K validation seeds per task and the top level holds the best one
(:class:`~kstar.evaluate.Validator`) instead of the latest. ``resume=True``
continues from that state exactly (same data order, same noise). A loss that turns NaN stops
training with a clear error and leaves the last good checkpoint in place. Scalars go to
TensorBoard (``out/logs``) and ``out/metrics.jsonl``. Under ``accelerate launch`` the same loop
runs data-parallel (DDP), each process on its shard of the data.
"""

from __future__ import annotations

import copy
import json
import math
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import default_collate

from kstar import __version__
from kstar.data.dataset import KeyframeDataset
from kstar.evaluate import Validator
from kstar.exceptions import DatasetError, KStarError, TrainingDiverged
from kstar.locks import holds_lock
from kstar.paths import ensure_writable_dir
from kstar.policy import build_model, make_dataset
from kstar.policy.checkpoint import export_policy, load_export, load_train_state, save_train_state
from kstar.policy.config import PolicyConfig
from kstar.policy.distill import Distiller
from kstar.policy.refit import refit_head
from kstar.policy.text import TextEncoder
from kstar.protocol import VALIDATION_SEED
from kstar.provenance import code_commit
from kstar.robots import load_robot

LOG_EVERY = 10  # steps between TensorBoard / metrics.jsonl records
STATE_EVERY = 100  # steps between saves of the resumable training state (and at every checkpoint)


@dataclass
class TrainReport:
    out: str
    steps: int
    final_loss: float
    seconds: float
    samples_per_second: float  # over training steps only (no checkpoints, validation or data set-up)
    resumed_from: int
    data_wait_fraction: float = 0.0  # share of the training steps' wall time spent waiting for batches
    data_seconds: float = 0.0  # loading the stores and building the frame cache
    validation_seconds: float = 0.0
    selected_step: int | None = None
    validation_success: float | None = None

    def to_dict(self) -> dict:
        return dict(self.__dict__)


class EpochSampler(torch.utils.data.Sampler):
    """A fixed permutation per (seed, epoch), sharded by rank; ``skip`` drops already-seen batches."""

    def __init__(self, n: int, batch: int, seed: int, rank: int = 0, world: int = 1):
        self.n, self.batch, self.seed, self.rank, self.world = n, batch, seed, rank, world
        self.epoch, self.skip = 0, 0

    def batches_per_epoch(self) -> int:
        return max(1, (self.n // self.world) // self.batch)

    def __iter__(self):
        g = torch.Generator().manual_seed(self.seed * 100_003 + self.epoch)
        perm = torch.randperm(self.n, generator=g)[self.rank :: self.world]
        per = self.batches_per_epoch() * self.batch
        if len(perm) < per:  # tiny datasets: repeat to fill one epoch
            perm = perm.repeat(math.ceil(per / max(len(perm), 1)))
        yield from perm[self.skip * self.batch : per].tolist()

    def __len__(self) -> int:
        return (self.batches_per_epoch() - self.skip) * self.batch


class InMemoryLoader:
    """Batches in the sampler's order: the non-image fields collated once into tensors, the images of
    ``rgbd`` samples gathered per batch from the dataset's frame cache (:meth:`KeyframeDataset.images`).
    """

    def __init__(self, dataset, sampler: EpochSampler, batch: int):
        self.dataset = dataset
        self.all = default_collate([dataset.item(i) for i in range(len(dataset))])
        self.images = dataset.spec.obs_mode == "rgbd"
        self.sampler, self.batch = sampler, batch

    def __iter__(self):
        order = list(iter(self.sampler))
        for start in range(0, len(order) - self.batch + 1, self.batch):
            idx = order[start : start + self.batch]
            t = torch.as_tensor(idx)
            out = {k: (v[t] if torch.is_tensor(v) else [v[i] for i in idx]) for k, v in self.all.items()}
            if self.images:
                out.update(self.dataset.images(idx))
            yield out


class ThroughputMeter:
    """Wall time of training steps split into waiting for data and the rest (lerobot's data vs update
    time): ``data_wait_fraction`` and ``samples_per_second`` per logging interval and in total."""

    def __init__(self, samples_per_step: int):
        self.samples_per_step = samples_per_step
        self.wait = self.steps = self.seconds = 0.0
        self.i_wait = self.i_steps = 0.0
        self.i_seconds = 0.0
        self._mark = time.perf_counter()

    def waited(self, seconds: float) -> None:
        self.wait += seconds
        self.i_wait += seconds

    def stepped(self) -> None:
        now = time.perf_counter()
        self.seconds += now - self._mark
        self.i_seconds += now - self._mark
        self._mark = now
        self.steps += 1
        self.i_steps += 1

    def pause(self) -> None:
        """Start timing afresh (after a checkpoint or a validation)."""
        self._mark = time.perf_counter()

    @staticmethod
    def _rates(wait: float, steps: float, seconds: float, per: int) -> dict[str, float]:
        return {
            "data_wait_fraction": wait / seconds if seconds > 0 else 0.0,
            "samples_per_second": steps * per / seconds if seconds > 0 else 0.0,
        }

    def interval(self) -> dict[str, float]:
        out = self._rates(self.i_wait, self.i_steps, self.i_seconds, self.samples_per_step)
        self.i_wait = self.i_steps = self.i_seconds = 0.0
        return out

    def total(self) -> dict[str, float]:
        return self._rates(self.wait, self.steps, self.seconds, self.samples_per_step)


def _lr_lambda(warmup: int, total: int, schedule: str = "cosine"):
    if schedule not in ("cosine", "constant"):
        raise KStarError(f"unknown learning-rate schedule {schedule!r}; use cosine or constant")

    def f(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        if schedule == "constant":
            return 1.0
        progress = min(1.0, (step - warmup) / max(1, total - warmup))
        return 0.5 * (1 + math.cos(math.pi * progress))

    return f


def build_policy(config: PolicyConfig, dataset: KeyframeDataset, text_dim: int) -> torch.nn.Module:
    if dataset.spec.object_state != config.object_state:
        raise KStarError(
            f"the dataset serves {'a' if dataset.spec.object_state else 'no'} object state but the config has "
            f"object_state={config.object_state}; build the dataset from config.data_spec()"
        )
    state_dim = len(dataset.normalizer.state_mean)
    return build_model(config, dataset.robot, dataset.normalizer, state_dim, text_dim)


def _to(batch: dict, device) -> dict:
    return {k: (v.to(device) if torch.is_tensor(v) else v) for k, v in batch.items()}


def _resolve_config(config: PolicyConfig, dataset, out: Path, steps: int, resume: bool):
    """The run's config (the saved one when resuming) and its training state (None for a new run)."""
    if config.tasks and sorted(config.tasks) != dataset.tasks:
        raise DatasetError(
            f"the config is for task(s) {', '.join(config.tasks)}, the data holds {', '.join(dataset.tasks)}"
        )
    config = config.replace(tasks=tuple(dataset.tasks), train_steps=steps)
    state = load_train_state(out) if resume else None
    if resume and state is None and (out / "config.json").exists():
        raise KStarError(f"{out} has no training state to resume; start a new run with another --out")
    if not resume and (out / "train_state").exists():
        raise KStarError(f"{out} already holds a run; pass --resume to continue it or choose another --out")
    if state is not None:
        saved = PolicyConfig.load(out / "config.json")
        if saved.policy != config.policy or saved.obs_mode != config.obs_mode:
            raise KStarError(f"{out} was a {saved.policy}/{saved.obs_mode} run; resume it with the same config")
        config = saved.replace(train_steps=steps)
    return config, state


@dataclass
class Optimisation:
    """The model, its EMA copy, AdamW and the learning-rate schedule of one run (appendix B.3)."""

    model: torch.nn.Module  # as prepared by accelerate (DDP-wrapped when data-parallel)
    unwrapped: torch.nn.Module
    ema: torch.nn.Module
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.LambdaLR
    start_step: int
    ema_decay: float

    def __post_init__(self) -> None:
        self._pairs = (list(self.ema.parameters()), list(self.unwrapped.parameters()))  # for the EMA update
        # running statistics (batch normalisation) are copied from the trained model, not averaged
        self._buffers = [
            (e, m) for e, m in zip(self.ema.buffers(), self.unwrapped.buffers(), strict=True) if e.is_floating_point()
        ]

    @classmethod
    def build(
        cls, config: PolicyConfig, dataset, text_dim: int, state, steps: int, accel, init: dict | None = None
    ) -> Optimisation:
        """``init``: starting weights of a new run (a distilled student starts from its teacher's)."""
        model = build_policy(config, dataset, text_dim)
        if init is not None and state is None:
            model.load_state_dict(init)
        ema = copy.deepcopy(model).requires_grad_(False)
        opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay, foreach=True)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, _lr_lambda(config.warmup_steps, steps, config.lr_schedule))
        start_step = 0
        if state is not None:  # exact resume: weights, EMA, optimiser moments, schedule and RNG
            m, e, o, trainer = state
            model.load_state_dict(m)
            ema.load_state_dict(e)
            opt.load_state_dict(o)
            start_step = int(trainer["step"])
            sched.last_epoch = start_step - 1
            sched.step()
            torch.set_rng_state(torch.tensor(trainer["torch_rng"], dtype=torch.uint8))
        model, opt = accel.prepare(model, opt)
        ema.to(accel.device)
        return cls(model, accel.unwrap_model(model), ema, opt, sched, start_step, config.ema_decay)

    def step(self, losses: dict, accel, step: int, out: Path) -> None:
        """One update from ``losses`` (``step`` is the one being taken, 1-based); stops on a NaN loss."""
        loss = losses["loss"]
        if not torch.isfinite(loss):
            kept = (
                f"the last good checkpoint in {out} is kept"
                if (out / "train_state").exists()
                else "no checkpoint was written yet"
            )
            raise TrainingDiverged(
                f"the loss became {loss.item()} at step {step}; {kept} "
                "(lower the learning rate or check the data for NaNs)"
            )
        self.opt.zero_grad(set_to_none=True)
        accel.backward(loss)
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), 1.0, foreach=True)
        self.opt.step()
        self.sched.step()
        decay = min(self.ema_decay, (1 + step) / (10 + step))
        with torch.no_grad():
            torch._foreach_lerp_(*self._pairs, 1 - decay)
            for e, m in self._buffers:
                e.copy_(m)

    def save_state(self, out: Path, step: int) -> None:
        save_train_state(
            out,
            self.unwrapped.state_dict(),
            self.ema.state_dict(),
            self.opt.state_dict(),
            {"step": step, "torch_rng": torch.get_rng_state().tolist()},
        )


def _run_info(dataset, paths, seed: int, robot, text, episodes, accel) -> dict:
    """What ``run.json`` records about a run (besides the step and the checkpoint choice)."""
    return {
        "tasks": dataset.tasks,
        "data": [str(p) for p in paths],
        "seed": seed,
        "robot": robot.name,
        "state_dim": len(dataset.normalizer.state_mean),
        "text_dim": text.dim,
        "text_encoder": text.kind,
        "instructions": sorted({e.instruction for e in dataset.episodes}),
        "episodes": len(dataset.episodes),
        "samples": len(dataset),
        "kstar_version": __version__,
        "commit": code_commit(),
        "train_episodes": list(episodes) if episodes is not None else None,
        "max_demo_steps": int(max(e.length for e in dataset.episodes)),
        "world_size": accel.num_processes,
    }


def _logged_step(line: str) -> float:
    """The step of a ``metrics.jsonl`` record (infinite for a line cut short by an interruption)."""
    try:
        return float(json.loads(line)["step"])
    except (ValueError, KeyError, TypeError):
        return math.inf


class RunLog:
    """TensorBoard (``out/logs``) and ``out/metrics.jsonl``; silent outside the main process."""

    def __init__(self, out: Path, enabled: bool, start_step: int = 0):
        """``start_step``: the step a resumed run restarts from; the records the interrupted run wrote
        after it are dropped, so that ``metrics.jsonl`` holds each step once."""
        self.writer = self.metrics = None
        if enabled:
            from torch.utils.tensorboard import SummaryWriter  # slow to import: only where it writes

            self.writer = SummaryWriter(str(out / "logs"))
            path = out / "metrics.jsonl"
            if path.exists():
                lines = path.read_text().splitlines()
                kept = [line for line in lines if _logged_step(line) <= start_step]
                if len(kept) < len(lines):
                    tmp = path.with_suffix(".jsonl.tmp")
                    tmp.write_text("".join(line + "\n" for line in kept))
                    tmp.replace(path)
            self.metrics = path.open("a")

    def scalars(self, step: int, values: dict, prefix: str = "train", jsonl: bool = True) -> None:
        if self.writer is None:
            return
        for k, v in values.items():
            self.writer.add_scalar(f"{prefix}/{k}", v, step)
        if jsonl:
            self.metrics.write(json.dumps({"step": step, **values}) + "\n")
            self.metrics.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.metrics.close()
            self.writer.close()


class Checkpointer:
    """Exports every checkpoint (``out/checkpoints/step_N``), validates it and keeps the best (or the
    latest) at the top level of ``out``."""

    def __init__(self, out: Path, config, normalizer, info: dict, validator, log: RunLog, say: Callable, refit=None):
        """``refit = (dataset, text, seed)``: with ``config.head_refit_steps``, the data the head is refit on."""
        self.out, self.config, self.normalizer, self.info = out, config, normalizer, info
        self.validator, self.log, self.say = validator, log, say
        self.refit = refit
        self.validation_seconds = 0.0

    def weights(self, step: int, ema_model: torch.nn.Module) -> dict:
        """The exported weights of ``step``: the EMA weights, the head refit on them when configured."""
        if not (self.config.head_refit_steps and self.refit):
            return ema_model.state_dict()
        dataset, text, seed = self.refit
        r0 = time.perf_counter()
        weights = refit_head(ema_model, dataset, text, seed + step)
        self.say(f"step {step}: head refit ({self.config.head_refit_steps} steps) in {time.perf_counter() - r0:.0f} s")
        return weights

    def __call__(self, step: int, optim: Optimisation) -> None:
        self.export(step, optim.ema)

    def export(self, step: int, ema_model: torch.nn.Module) -> None:
        """Export ``step`` (from the EMA model's weights), validate it and keep the best at the top level."""
        out, ema = self.out, self.weights(step, ema_model)
        step_dir = out / "checkpoints" / f"step_{step:07d}"
        export_policy(step_dir, ema, self.config, self.normalizer, {**self.info, "step": step})
        if self.validator is None:
            export_policy(out, ema, self.config, self.normalizer, {**self.info, "step": step})
        else:
            v0 = time.perf_counter()
            record = self.validator(step, step_dir)
            self.validation_seconds += time.perf_counter() - v0
            values = {k: record[k] for k in ("success_rate", "decisions_per_episode")}
            self.log.scalars(step, values, prefix="validation", jsonl=False)
            self.say(f"step {step}: validation success {record['success_rate']:.0%} over {record['episodes']} episodes")
            best = self.validator.best()
            if best["step"] == step or not (out / "model.safetensors").exists():
                selected = {**self.info, "step": best["step"], "selected_by": {"validation": best}}
                weights, _, _, _ = load_export(out / "checkpoints" / f"step_{best['step']:07d}")
                export_policy(out, weights, self.config, self.normalizer, selected)


@dataclass
class TrainLoop:
    """The optimisation loop of :func:`train`: batches -> loss -> step, with logging, checkpoints and
    validation at the configured steps (on the main process only)."""

    config: PolicyConfig
    steps: int
    out: Path
    accel: object
    optim: Optimisation
    text: TextEncoder
    log: RunLog
    bar: object
    checkpoint: Checkpointer
    meter: ThroughputMeter
    on_step: Callable[[int, dict], None] | None = None
    targets: Callable[[dict, torch.Tensor], dict] | None = None  # extra loss inputs per batch (a Distiller)
    state_every: int = STATE_EVERY

    def run(self, loader: InMemoryLoader, sampler: EpochSampler) -> tuple[int, float]:
        """Train from ``optim.start_step`` to ``steps``; the last step and its loss."""
        step, last_loss = self.optim.start_step, float("nan")
        while step < self.steps:
            batches = iter(loader)
            while step < self.steps:
                w0 = time.perf_counter()
                batch = next(batches, None)
                if batch is None:
                    break
                batch = _to(batch, self.accel.device)
                feats = self.text.encode(list(batch["instruction"])).to(self.accel.device)
                self.meter.waited(time.perf_counter() - w0)
                extra = self.targets(batch, feats) if self.targets is not None else {}
                losses = self.optim.model(batch, feats, **extra)
                step += 1
                self.optim.step(losses, self.accel, step, self.out)
                last_loss = float(losses["loss"].item())
                self.meter.stepped()
                self._after_step(step, losses, last_loss)
            sampler.epoch += 1
            sampler.skip = 0
        return step, last_loss

    def _after_step(self, step: int, losses: dict, last_loss: float) -> None:
        main = self.accel.is_main_process
        if main:
            scalars = {k: float(v.item()) for k, v in losses.items()} | {"lr": self.optim.sched.get_last_lr()[0]}
            if step % LOG_EVERY == 0 or step == self.steps:
                self.log.scalars(step, scalars | self.meter.interval())
            self.bar.update(1)
            self.bar.set_postfix(loss=f"{last_loss:.4f}")
            if self.on_step is not None:
                self.on_step(step, scalars)
        at_checkpoint = step % self.config.checkpoint_every == 0 or step == self.steps
        if at_checkpoint or step % self.state_every == 0:
            if main:
                if at_checkpoint:
                    self.checkpoint(step, self.optim)
                self.optim.save_state(self.out, step)  # after the validation, whose record it then covers
            self.meter.pause()  # checkpoints, validation and saved states are not training time


@holds_lock("out", "run directory")
def train(
    config: PolicyConfig,
    data: Sequence[str | Path] | str | Path,
    out: str | Path,
    steps: int | None = None,
    seed: int = 0,
    resume: bool = False,
    episodes: Sequence[int] | None = None,
    on_step: Callable[[int, dict], None] | None = None,
    progress: bool = True,
    validate: int = 0,
    validate_seed: int = VALIDATION_SEED,
    threads: int | None = None,
    validate_ik_seed: str = "predicted",
    validate_ik: str = "dls",
    state_every: int = STATE_EVERY,
) -> TrainReport:
    """Train ``config`` on the stores ``data`` into ``out`` (see the module docstring).

    ``validate_ik_seed``: how the validation rollouts seed the IK (as ``kstar eval --ik-seed``);
    ``validate_ik``: the executor's IK they use (as ``kstar eval --ik``).
    ``state_every``: steps between saves of the resumable training state besides the checkpoints.
    ``threads``: torch's intra-op threads (default: torch's own choice, i.e. ``OMP_NUM_THREADS`` or
    every core); batches are built in this process, so no loader worker competes for the cores.
    """
    from accelerate import Accelerator  # slow to import: only when training
    from tqdm import tqdm

    if state_every < 1:
        raise KStarError(f"state_every must be a positive number of steps, not {state_every}")
    out = ensure_writable_dir(out, "run directory")
    paths = [data] if isinstance(data, str | Path) else list(data)
    steps = int(steps or config.train_steps)
    accel = Accelerator(cpu=not torch.cuda.is_available())
    if threads:
        torch.set_num_threads(threads)
    distiller = Distiller(config) if config.distill_teacher else None
    d0 = time.perf_counter()
    normalizer = distiller.normalizer if distiller is not None else None  # a student keeps its teacher's
    dataset = make_dataset(config, paths, load_robot(config.robot), episodes=episodes, normalizer=normalizer)
    data_seconds = time.perf_counter() - d0
    config, state = _resolve_config(config, dataset, out, steps, resume)
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    text = TextEncoder(config.text_encoder)
    init = distiller.weights() if distiller is not None else None
    optim = Optimisation.build(config, dataset, text.dim, state, steps, accel, init)
    sampler = EpochSampler(len(dataset), config.batch_size, seed, accel.process_index, accel.num_processes)
    sampler.epoch, sampler.skip = divmod(optim.start_step, sampler.batches_per_epoch())
    loader = InMemoryLoader(dataset, sampler, config.batch_size)
    main = accel.is_main_process
    if main:
        config.save(out / "config.json")
    log = RunLog(out, main, optim.start_step)
    bar = tqdm(total=steps, initial=optim.start_step, desc=f"train {config.policy}", unit="step",
               disable=not (progress and main))  # fmt: skip
    validator = (
        Validator(out, dataset.tasks, validate, validate_seed, validate_ik_seed, validate_ik) if validate > 0 else None
    )
    info = _run_info(dataset, paths, seed, dataset.robot, text, episodes, accel)
    checkpoint = Checkpointer(out, config, dataset.normalizer, info, validator, log, bar.write, (dataset, text, seed))
    meter = ThroughputMeter(config.batch_size * accel.num_processes)
    t0 = time.perf_counter()
    loop = TrainLoop(
        config, steps, out, accel, optim, text, log, bar, checkpoint, meter, on_step, distiller, state_every
    )
    step, last_loss = loop.run(loader, sampler)
    bar.close()
    seconds = time.perf_counter() - t0
    if validator is not None:
        validator.close()
    log.close()
    best = validator.best() if validator is not None else None
    return TrainReport(
        str(out), step, last_loss, seconds, resumed_from=optim.start_step, data_seconds=data_seconds,
        validation_seconds=checkpoint.validation_seconds, selected_step=best["step"] if best else None,
        validation_success=best["success_rate"] if best else None, **meter.total(),
    )  # fmt: skip


@holds_lock("run", "run directory")
def refit_run(
    run: str | Path,
    head_refit_steps: int,
    head_refit_batch: int = 64,
    data: Sequence[str | Path] | None = None,
    validate: int = 0,
    validate_seed: int = VALIDATION_SEED,
    validate_ik_seed: str = "predicted",
    validate_ik: str = "dls",
    threads: int | None = None,
    say: Callable[[str], None] = print,
    head_refit_augment: int = 0,
) -> dict | None:
    """Refit the head (:mod:`kstar.policy.refit`) of every checkpoint of a trained run in place, as if it
    had been trained with ``head_refit_steps``: its config gains the refit fields, every
    ``checkpoints/step_N`` is re-exported with its denoiser refit, and the checkpoints are validated
    afresh (``validation.jsonl`` is replaced) and the best exported at the top level. The encoder's
    weights are those the run trained, so a second refit gives the same weights as the first.
    ``data``: the stores (default: those the run trained on). Returns the selected validation record."""
    run = Path(run)
    if head_refit_steps < 1:
        raise KStarError(f"head_refit_steps must be a positive number of steps, not {head_refit_steps}")
    if head_refit_augment < 0:
        raise KStarError(f"head_refit_augment is a number of augmented copies (0 or more), not {head_refit_augment}")
    steps = sorted((run / "checkpoints").glob("step_*"))
    if not (run / "config.json").is_file() or not steps:
        raise KStarError(f"{run} holds no trained checkpoints; train it first (kstar train)")
    if threads:
        torch.set_num_threads(threads)
    config = PolicyConfig.load(run / "config.json").replace(
        head_refit_steps=head_refit_steps, head_refit_batch=head_refit_batch, head_refit_augment=head_refit_augment
    )
    _, _, normalizer, info = load_export(run)
    info = {k: v for k, v in info.items() if k not in ("step", "selected_by")}
    info["head_refit"] = {
        "steps": head_refit_steps,
        "batch": head_refit_batch,
        "augment": head_refit_augment,
        "commit": code_commit(),
    }
    paths = list(data) if data is not None else list(info["data"])
    dataset = make_dataset(
        config, paths, load_robot(config.robot), episodes=info.get("train_episodes"), normalizer=normalizer
    )
    text = TextEncoder(config.text_encoder)
    model = build_policy(config, dataset, text.dim)
    config.save(run / "config.json")
    (run / "validation.jsonl").unlink(missing_ok=True)
    validator = (
        Validator(run, dataset.tasks, validate, validate_seed, validate_ik_seed, validate_ik) if validate > 0 else None
    )
    checkpoint = Checkpointer(
        run, config, normalizer, info, validator, RunLog(run, False), say, (dataset, text, int(info["seed"]))
    )
    for step_dir in steps:
        weights, _, _, _ = load_export(step_dir)
        model.load_state_dict(weights)
        checkpoint.export(int(step_dir.name.removeprefix("step_")), model)
    if validator is not None:
        validator.close()
        return validator.best()
    return None
