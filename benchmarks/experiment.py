"""Run one `kstar benchmark` cell of a named experiment (``benchmarks/experiments/NAME.toml``).

    python benchmarks/experiment.py NAME OUT TASK DEMOS POLICY [kstar benchmark args ...]
    python benchmarks/experiment.py NAME ... --dry-run      # print the command, run nothing
    python benchmarks/experiment.py --list

An experiment file holds ``description``, ``args`` (``kstar benchmark`` options), a ``[set]`` table (config
fields, passed as ``--set FIELD=VALUE``) and optionally ``extends = "OTHER"``: the other experiment's
options first, then this one's (a later option or field wins, as on the command line), then those given
here. The cell runs with one thread per process (``OMP_NUM_THREADS=1``, ``MUJOCO_GL=egl``) and its output
goes to ``logs/<OUT's name>_<TASK>_<POLICY>.log``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tomllib
from pathlib import Path

HERE = Path(__file__).resolve().parent
EXPERIMENTS = HERE / "experiments"


def _value(v) -> str:
    return str(v).lower() if isinstance(v, bool) else str(v)


def load(name: str, seen: tuple[str, ...] = ()) -> tuple[list[str], dict]:
    """The experiment's ``kstar benchmark`` options and config fields, its ``extends`` chain resolved."""
    path = EXPERIMENTS / f"{name}.toml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in EXPERIMENTS.glob("*.toml")))
        raise SystemExit(f"error: no experiment {name!r} in {EXPERIMENTS}; experiments: {known}")
    if name in seen:
        raise SystemExit(f"error: experiment {name!r} extends itself ({' -> '.join((*seen, name))})")
    spec = tomllib.loads(path.read_text())
    args, sets = ([], {}) if "extends" not in spec else load(spec["extends"], (*seen, name))
    return [*args, *map(str, spec.get("args", []))], {**sets, **spec.get("set", {})}


def command(name: str, out: str, task: str, demos: str, policy: str, extra: list[str]) -> list[str]:
    args, sets = load(name)
    kstar = str(HERE.parent / ".venv" / "bin" / "kstar")
    cmd = [kstar, "benchmark", "--tasks", task, "--demos", demos, "--policies", policy, *args, "--out", out]
    return cmd + [a for k, v in sets.items() for a in ("--set", f"{k}={_value(v)}")] + extra


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("name", nargs="?")
    ap.add_argument("cell", nargs="*", help="OUT TASK DEMOS POLICY, then any kstar benchmark options")
    ap.add_argument("--list", action="store_true", help="list the experiments")
    ap.add_argument("--dry-run", action="store_true", help="print the command instead of running it")
    args, extra = ap.parse_known_args()
    if args.list or not args.name:
        for p in sorted(EXPERIMENTS.glob("*.toml")):
            print(f"{p.stem}: {tomllib.loads(p.read_text()).get('description', '')}")
        return
    if len(args.cell) < 4:
        ap.error("give OUT TASK DEMOS POLICY after the experiment's name")
    out, task, demos, policy = args.cell[:4]
    cmd = command(args.name, out, task, demos, policy, args.cell[4:] + extra)
    if args.dry_run:
        print(" ".join(cmd))
        return
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}
    log = HERE.parent / "logs" / f"{Path(out).name}_{task}_{policy}.log"
    log.parent.mkdir(exist_ok=True)
    print(f"{args.name}: {task} {policy} -> {out} (log {log})")
    with log.open("w") as f:
        sys.exit(subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=HERE.parent, env=env).returncode)


if __name__ == "__main__":
    main()
