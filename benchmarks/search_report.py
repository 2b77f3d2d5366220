"""The recipe search's index (issue 57): one row per development cell archived by ``benchmarks/search.sh``.

Reads ``docs/results/search/*/`` (each a recipe: its ``command.txt``, ``config.json``, ``run.json``,
``validation.jsonl`` and ``eval_*.json``), or the same files packed into one ``docs/results/search/NAME.json``
(``--pack NAME``: ``{"kstar_search_cell": 1, "files": {path: content}}``, JSON files parsed, ``.jsonl`` as a
list of records, text as text; what ``benchmarks/search.sh archive`` keeps, one file per cell), and writes
``docs/results/search/cells.md`` and ``cells.json``:
task, policy, recipe (the config fields it changes from the `cpu` preset), training seed, development-band
success with its Wilson interval, the checkpoint chosen and its validation success, commits and command.
Refuses any evaluation that is not on the development band: a test-band figure never feeds the search.

    python benchmarks/search_report.py [--pack NAME ...]
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

from kstar.policy import PolicyConfig, preset
from kstar.stats import wilson_interval

ROOT = Path(__file__).resolve().parents[1]
SEARCH = ROOT / "docs" / "results" / "search"


def recipe_fields(config: dict) -> dict:
    """The fields of a saved config that differ from the `cpu` preset of the same policy (the recipe)."""
    base = preset("cpu", config["policy"]).to_dict()
    config = PolicyConfig.from_dict(config).to_dict()  # a config of an earlier version by today's names

    def same(a, b) -> bool:
        return (tuple(a) if isinstance(a, list | tuple) else a) == (tuple(b) if isinstance(b, list | tuple) else b)

    return {k: v for k, v in config.items() if k not in ("tasks", "robot", "extra") and not same(v, base.get(k))}


PACKED = "kstar_search_cell"
NOT_CELLS = ("cells.json",)


def pack(cell: Path) -> Path:
    """Pack a cell folder into ``cell.json`` (every file, seeds' subfolders included) and remove the folder;
    files an earlier ``cell.json`` holds and the folder does not are kept."""
    out = cell.with_suffix(".json")
    files = json.loads(out.read_text())["files"] if out.is_file() else {}
    for f in sorted(p for p in cell.rglob("*") if p.is_file()):
        text = f.read_text()
        rel = f.relative_to(cell).as_posix()
        if f.suffix == ".json":
            files[rel] = json.loads(text)
        elif f.suffix == ".jsonl":
            files[rel] = [json.loads(line) for line in text.splitlines() if line.strip()]
        else:
            files[rel] = text
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({PACKED: 1, "files": files}, indent=1) + "\n")
    tmp.replace(out)
    shutil.rmtree(cell)
    return out


def unpack(packed: Path, into: Path) -> Path:
    """The files of a packed cell written back under ``into/NAME`` (for reading); returns that folder."""
    cell = into / packed.stem
    for rel, content in json.loads(packed.read_text())["files"].items():
        f = cell / rel
        f.parent.mkdir(parents=True, exist_ok=True)
        if rel.endswith(".jsonl"):
            f.write_text("".join(json.dumps(r) + "\n" for r in content))
        else:
            f.write_text(json.dumps(content) if rel.endswith(".json") else content)
    return cell


def _is_packed(path: Path) -> bool:
    if path.suffix != ".json" or path.name in NOT_CELLS:
        return False
    try:
        return PACKED in json.loads(path.read_text())
    except (ValueError, TypeError):
        return False


def cell_folders(folder: Path) -> list[tuple[str, Path]]:
    """``(recipe, folder)`` of every archived run: a recipe's folder holds its training seed 0, and
    ``seedN/`` inside it each further seed (``KSTAR_SEARCH_SEEDS``)."""
    out = []
    for cell in sorted(p for p in folder.iterdir() if p.is_dir()):
        out.append((cell.name, cell))
        out += [(cell.name, sub) for sub in sorted(cell.glob("seed[0-9]*")) if sub.is_dir()]
    return out


def cells(folder: Path = SEARCH) -> list[dict]:
    """One row per training seed of every cell, folders and packed cells alike, sorted by recipe name."""
    with tempfile.TemporaryDirectory() as tmp:
        for packed in sorted(p for p in folder.glob("*.json") if _is_packed(p)):
            unpack(packed, Path(tmp))
        found = cell_folders(folder) + cell_folders(Path(tmp))
        return _rows(sorted(found, key=lambda c: (c[0], c[1].name != c[0], c[1].name)))  # seed 0, then seedN


def _rows(found: list[tuple[str, Path]]) -> list[dict]:
    rows = []
    for name, cell in found:
        evals = sorted(cell.glob("eval_*.json"))
        if not evals or not (cell / "config.json").exists():
            continue
        config, run = json.loads((cell / "config.json").read_text()), json.loads((cell / "run.json").read_text())
        for path in evals:
            ev = json.loads(path.read_text())
            band = ev.get("band")
            if band != "development":
                raise SystemExit(f"error: {path} is on the {band} band; the search uses the development band only")
            wins = sum(bool(e["success"]) for e in ev["per_episode"])
            n = len(ev["per_episode"])
            commands = [c / "command.txt" for c in (cell, cell.parent) if (c / "command.txt").exists()]
            command = commands[0].read_text().strip() if commands else ""
            rows.append(
                {
                    "recipe": name,
                    # cells run before the RLBench2-faithful tasks ran on v1's scenes (their command has no version)
                    "task": ev["task"] + (" (v2)" if "KSTAR_TASK_VERSION=2" in command else " (v1)"),
                    "policy": ev["policy"],
                    "changes": recipe_fields(config),
                    "training_seed": run.get("seed"),
                    "success_rate": wins / n,
                    "episodes": n,
                    "ci95": wilson_interval(wins, n),
                    "eval_seed": ev["seed"],
                    "selected_step": run.get("step"),
                    "validation": (run.get("selected_by", {}).get("validation") or {}).get("success_rate"),
                    "phase_rates": ev.get("phase_rates", {}),
                    "arm_contact_episode_rate": ev.get("arm_contact_episode_rate"),
                    "ik_failure_rate": ev.get("ik_failure_rate"),
                    "train_commit": run.get("commit", "unknown"),
                    "eval_commit": ev.get("commit", "unknown"),
                    "command": command,
                }
            )
    return rows


def write(rows: list[dict], folder: Path = SEARCH) -> str:
    lines = [
        "# Recipe search cells (development band)",
        "",
        "Written by `python benchmarks/search_report.py` from the cells `benchmarks/search.sh` archived here. "
        "Every cell: 100 robot-only demonstrations (seeds 0 up, no object or simulator state stored), the `cpu` "
        "preset with the fields shown, training seed as given, checkpoints chosen on 10 validation episodes "
        "(50000 up), 100 evaluation episodes on the development band (150000 up), the IK seeded by the "
        "current joints. One row per training seed: a recipe difference smaller than the spread between "
        "seeds (10-15 points in tables v1) is not a finding.",
        "",
        "| recipe | task | policy | changes from `cpu` | seed | success (95% CI) | step (validation) | "
        "arm-contact episodes | IK failures / decision | commit |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lo, hi = r["ci95"]
        changes = ", ".join(f"{k}={v}" for k, v in r["changes"].items()) or "none"
        val = r["validation"]
        lines.append(
            f"| {r['recipe']} | {r['task']} | {r['policy']} | {changes} | {r['training_seed']} | "
            f"{r['success_rate']:.0%} [{lo:.0%}, {hi:.0%}] | {r['selected_step']} "
            f"({'-' if val is None else f'{val:.0%}'}) | {r['arm_contact_episode_rate']:.0%} | "
            f"{r['ik_failure_rate']:.3f} | {r['train_commit']} |"
        )
    lines += ["", "Commands (each cell's `command.txt`):", ""]
    lines += [f"- `{r}`: `{c}`" for r, c in dict((r["recipe"], r["command"]) for r in rows).items()]
    text = "\n".join(lines) + "\n"
    (folder / "cells.md").write_text(text)
    (folder / "cells.json").write_text(json.dumps(rows, indent=1))
    return text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--folder", type=Path, default=SEARCH)
    ap.add_argument("--json", action="store_true", help="print the rows as one JSON object")
    ap.add_argument("--pack", nargs="*", default=[], metavar="NAME", help="pack these cell folders first")
    args = ap.parse_args()
    for name in args.pack:
        if not (args.folder / name).is_dir():
            raise SystemExit(f"error: no cell folder {args.folder / name}")
        pack(args.folder / name)
    rows = cells(args.folder)
    text = write(rows, args.folder)
    print(json.dumps({"cells": rows}) if args.json else text)


if __name__ == "__main__":
    main()
