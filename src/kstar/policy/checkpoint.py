"""Checkpoints: ``model.safetensors`` + ``config.json`` + ``stats.json`` + ``run.json`` (no pickles).

A run directory holds the exported policy (EMA weights) at its top level, written atomically (each
file through a temporary name and ``os.replace``), and the resumable training state in
``train_state/`` (weights, EMA, optimizer tensors in safetensors; step, RNG and optimizer structure in
JSON), swapped in as a whole directory so a kill never leaves a half-written state.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from kstar.data.normalize import Normalizer
from kstar.exceptions import CheckpointError
from kstar.policy.config import PolicyConfig

EXPORT_FILES = ("model.safetensors", "config.json", "stats.json", "run.json")


def _atomic_json(path: Path, obj) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)


def _atomic_tensors(path: Path, tensors: dict[str, torch.Tensor]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    save_file({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, str(tmp))
    os.replace(tmp, path)


def export_policy(run: Path, state_dict: dict, config: PolicyConfig, normalizer: Normalizer, info: dict) -> None:
    run.mkdir(parents=True, exist_ok=True)
    _atomic_tensors(run / "model.safetensors", state_dict)
    _atomic_json(run / "config.json", config.to_dict())
    normalizer.save(run / "stats.json")
    _atomic_json(run / "run.json", info)


def read_run(run: str | Path) -> tuple[PolicyConfig, dict]:
    """A run's config and ``run.json`` without its weights (for checks before loading anything heavy)."""
    run = Path(run)
    if not run.is_dir():
        raise CheckpointError(f"checkpoint {run} does not exist; pass a run directory written by `kstar train`")
    for name in EXPORT_FILES:
        if not (run / name).is_file():
            raise CheckpointError(f"checkpoint {run} lacks {name}; the run did not finish a checkpoint")
    try:
        return PolicyConfig.load(run / "config.json"), json.loads((run / "run.json").read_text())
    except (json.JSONDecodeError, TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {run}: config.json or run.json is unreadable ({exc})") from exc


def load_export(run: str | Path) -> tuple[dict, PolicyConfig, Normalizer, dict]:
    run = Path(run)
    config, info = read_run(run)
    try:
        weights = load_file(str(run / "model.safetensors"))
    except Exception as exc:
        raise CheckpointError(
            f"{run / 'model.safetensors'} is corrupt ({type(exc).__name__}); re-train or restore it"
        ) from exc
    return weights, config, Normalizer.load(run / "stats.json"), info


def _flatten_optimizer(state: dict) -> tuple[dict[str, torch.Tensor], dict]:
    tensors, meta = {}, {"param_groups": state["param_groups"], "state": {}}
    for idx, entry in state["state"].items():
        meta["state"][str(idx)] = {}
        for key, value in entry.items():
            if torch.is_tensor(value):
                tensors[f"{idx}.{key}"] = value
                meta["state"][str(idx)][key] = "tensor"
            else:
                meta["state"][str(idx)][key] = value
    return tensors, meta


def _unflatten_optimizer(tensors: dict[str, torch.Tensor], meta: dict) -> dict:
    state = {}
    for idx, entry in meta["state"].items():
        state[int(idx)] = {k: (tensors[f"{idx}.{k}"] if v == "tensor" else v) for k, v in entry.items()}
    return {"state": state, "param_groups": meta["param_groups"]}


def save_train_state(run: Path, model: dict, ema: dict, optimizer: dict, trainer: dict) -> None:
    tmp, final, old = run / "train_state.tmp", run / "train_state", run / "train_state.old"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    save_file({k: v.detach().contiguous().cpu() for k, v in model.items()}, str(tmp / "model.safetensors"))
    save_file({k: v.detach().contiguous().cpu() for k, v in ema.items()}, str(tmp / "ema.safetensors"))
    opt_tensors, opt_meta = _flatten_optimizer(optimizer)
    save_file({k: v.contiguous().cpu() for k, v in opt_tensors.items()}, str(tmp / "optimizer.safetensors"))
    (tmp / "optimizer.json").write_text(json.dumps(opt_meta))
    (tmp / "trainer.json").write_text(json.dumps(trainer))
    if final.exists():
        shutil.rmtree(old, ignore_errors=True)
        os.replace(final, old)
    os.replace(tmp, final)
    shutil.rmtree(old, ignore_errors=True)


def trained_steps(run: str | Path) -> int:
    """Steps the run's training state has done (0 when it has none); the export may be an earlier step."""
    for d in (Path(run) / "train_state", Path(run) / "train_state.old"):
        if (d / "trainer.json").is_file():
            return int(json.loads((d / "trainer.json").read_text())["step"])
    return 0


def load_train_state(run: Path) -> tuple[dict, dict, dict, dict] | None:
    for d in (run / "train_state", run / "train_state.old"):
        if (d / "trainer.json").is_file():
            try:
                model = load_file(str(d / "model.safetensors"))
                ema = load_file(str(d / "ema.safetensors"))
                opt = _unflatten_optimizer(
                    load_file(str(d / "optimizer.safetensors")), json.loads((d / "optimizer.json").read_text())
                )
                trainer = json.loads((d / "trainer.json").read_text())
            except Exception as exc:
                raise CheckpointError(f"{d} is corrupt ({type(exc).__name__}); start a new run") from exc
            return model, ema, opt, trainer
    return None
