"""ACT (Zhao et al. 2023) as a baseline, through LeRobot's own implementation (``kstar benchmark --policies act``).

A cell of policy ``act``:

1. **Data**: the cell's store written as a LeRobotDataset (``kstar export``, v3.0) in ``RUN/dataset``.
2. **Training**: LeRobot's own training script, in LeRobot's environment (``make lerobot-env``), with its
   ACT config as LeRobot ships it (chunk 100, executed 100 steps at a time, KL weight 10, learning rate
   1e-5 for the transformer and the ResNet-18, batch 8) except ``pretrained_backbone_weights=None``: no
   weights can be downloaded here, so the backbone trains from scratch (the ACT paper starts it from
   ImageNet). ``ACT_OVERRIDES`` lists every departure; ``--act-steps`` sets the budget (LeRobot's ALOHA
   recipe trains 100000 steps). The checkpoint is LeRobot's (``RUN/lerobot/checkpoints/last``).
3. **Evaluation**: :mod:`kstar.baselines.lerobot_server` serves the checkpoint from LeRobot's environment
   on a free local port and :func:`kstar.evaluate.evaluate_remote` runs it in kstar's simulator, one
   control step per request, on the same seeds and with the same success checks and feasibility figures
   as every other policy; the summary is the cell's ``eval_*.json``.

``RUN/run.json`` and ``RUN/config.json`` are written as for kstar's own policies (``run.json``: tasks,
data, seed, steps, commit, wall time; ``config.json``: LeRobot's saved ACT config), so the benchmark's
report reads ACT cells as any other.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import time
from pathlib import Path

from kstar.exceptions import KStarError
from kstar.paths import write_text_atomic
from kstar.provenance import code_commit

ROOT = Path(__file__).resolve().parents[3]
#: every change from LeRobot's ACT defaults (lerobot.policies.act.configuration_act.ACTConfig)
ACT_OVERRIDES = {"pretrained_backbone_weights": None, "device": "cpu"}
ACT_BATCH = 8  # the ACT paper's and LeRobot's ALOHA recipe's
ACT_STEPS = 100_000  # LeRobot's ALOHA recipe
ACT_CAMERAS = ("overhead",)  # the ACT paper's simulated tasks read the top camera (gym-aloha's "top")
SERVER_START_S = 120.0


def lerobot_python() -> Path:
    """The Python of LeRobot's environment (``KSTAR_LEROBOT_PYTHON``, else ``.venv-lerobot`` of the clone)."""
    python = Path(os.environ.get("KSTAR_LEROBOT_PYTHON", ROOT / ".venv-lerobot" / "bin" / "python"))
    if not python.exists():
        raise KStarError(f"ACT runs in LeRobot's environment and {python} is missing: run `make lerobot-env`")
    return python


def _env() -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHONHOME", "VIRTUAL_ENV"))}
    env["PYTHONPATH"] = str(ROOT / "src")
    env["HF_HUB_OFFLINE"] = "1"
    return env


def checkpoint_dir(run: Path) -> Path:
    return run / "lerobot" / "checkpoints" / "last" / "pretrained_model"


def trained_act_steps(run: str | Path) -> int:
    """Steps of the run's last LeRobot checkpoint (0 when none)."""
    state = Path(run) / "lerobot" / "checkpoints" / "last" / "training_state" / "training_step.json"
    return int(json.loads(state.read_text())["step"]) if state.is_file() else 0


def train_act(
    store: str | Path, run: str | Path, steps: int = ACT_STEPS, seed: int = 0, episodes: int | None = None,
    batch: int = ACT_BATCH, save_every: int | None = None, extra: dict | None = None, log=print,
) -> dict:  # fmt: skip
    """Train (or resume) LeRobot's ACT on ``store``'s first ``episodes`` demonstrations (all: None) into ``run``;
    returns ``run.json``'s record. ``extra``: further ``--policy.FIELD`` values (a search)."""
    from kstar.interop.export import export_store

    run = Path(run)
    run.mkdir(parents=True, exist_ok=True)
    data = run / "dataset"
    if not (data / "meta" / "info.json").exists():
        export_store(store, data, "lerobot-v3")
    info = json.loads((run / "run.json").read_text()) if (run / "run.json").exists() else {}
    done = trained_act_steps(run)
    policy = info["act_overrides"] if done and "act_overrides" in info else {**ACT_OVERRIDES, **(extra or {})}
    out = run / "lerobot"
    t0 = time.perf_counter()
    if done < steps:
        if done:  # LeRobot's own resume: its saved config, the step count raised
            cfg = out / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
            args = [f"--config_path={cfg}", "--resume=true", f"--steps={steps}"]
        else:
            args = [f"--dataset.repo_id=local/{run.name}", f"--dataset.root={data}", "--policy.type=act",
                    "--policy.push_to_hub=false", f"--output_dir={out}", f"--steps={steps}",
                    f"--batch_size={batch}", f"--seed={seed}", "--num_workers=0", "--wandb.enable=false",
                    f"--save_freq={save_every or max(1, steps // 4)}", "--log_freq=100"]  # fmt: skip
            args += [f"--policy.{k}={'null' if v is None else v}" for k, v in policy.items()]
            if episodes is not None:  # the cell's first demonstrations (LeRobot's episode filter)
                args.append(f"--dataset.episodes=[{','.join(str(i) for i in range(episodes))}]")
        log(f"ACT: training {steps} steps in {out} (LeRobot's lerobot_train)")
        with (run / "train.log").open("a") as f:
            proc = subprocess.run([str(lerobot_python()), "-m", "lerobot.scripts.lerobot_train", *args],
                                  env=_env(), stdout=f, stderr=subprocess.STDOUT)  # fmt: skip
        if proc.returncode:
            raise KStarError(f"LeRobot's training failed (exit {proc.returncode}); see {run / 'train.log'}")
    meta = json.loads((data / "meta" / "info.json").read_text())
    info.update(
        policy="act", tasks=[meta["kstar"]["task"]], data=[str(store)], seed=seed, step=trained_act_steps(run),
        episodes=episodes or meta["total_episodes"], commit=code_commit(), lerobot_checkpoint=str(checkpoint_dir(run)),
        train_seconds=info.get("train_seconds", 0.0) + (time.perf_counter() - t0), act_overrides=policy,
    )  # fmt: skip
    write_text_atomic(run / "run.json", json.dumps(info, indent=1))
    write_text_atomic(run / "config.json", (checkpoint_dir(run) / "config.json").read_text())
    return info


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def evaluate_act(run: str | Path, task: str, out: str | Path, **kw) -> dict:
    """:func:`kstar.evaluate.evaluate_remote` of the run's checkpoint, served from LeRobot's environment."""
    from kstar.evaluate import evaluate_remote
    from kstar.serve import wait_for_server

    run = Path(run)
    model = checkpoint_dir(run)
    if not (model / "model.safetensors").exists():
        raise KStarError(f"{run} has no trained ACT checkpoint; train it first")
    port = _free_port()
    cmd = [str(lerobot_python()), "-m", "kstar.baselines.lerobot_server", "--checkpoint", str(model),
           "--port", str(port)]  # fmt: skip
    with (run / "server.log").open("a") as log:
        server = subprocess.Popen(cmd, env=_env(), stdout=log, stderr=subprocess.STDOUT)
        try:
            uri = f"ws://127.0.0.1:{port}"
            wait_for_server(uri, timeout=SERVER_START_S)
            summary = evaluate_remote(uri, task, out=out, **kw)
        finally:
            server.kill()
            server.wait()
    return summary
