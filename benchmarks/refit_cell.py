"""Refit the diffusion head of a trained run's checkpoints in place (``kstar.train.refit_run``).

    python benchmarks/refit_cell.py RUN --steps 3000 [--batch 64] [--augment K] [--validate 10 --ik-seed current]

The run then is what training with ``--set head_refit_steps=STEPS`` would have written (the encoder's
training does not depend on the refit), so a search cell of the recipe ``R + refit`` reuses cell R's
training: ``benchmarks/search.sh refit R NAME STEPS [AUGMENT]`` copies R's runs, calls this, and evaluates.
"""

from __future__ import annotations

import argparse
import json

from kstar.exceptions import KStarError
from kstar.train import refit_run


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", help="run directory written by `kstar train` (changed in place)")
    p.add_argument("--steps", type=int, required=True, help="head refit steps (head_refit_steps)")
    p.add_argument("--batch", type=int, default=64, help="samples per refit step (head_refit_batch)")
    p.add_argument("--augment", type=int, default=0, help="augmented copies per sample (head_refit_augment)")
    p.add_argument("--data", nargs="*", help="stores (default: those the run trained on)")
    p.add_argument("--validate", type=int, default=0, help="validation episodes per checkpoint (0: none)")
    p.add_argument("--ik-seed", choices=("predicted", "current"), default="predicted")
    p.add_argument("--ik", choices=("dls", "mink"), default="dls")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--json", action="store_true", help="print the selected validation record as JSON")
    a = p.parse_args()
    try:
        best = refit_run(a.run, a.steps, a.batch, a.data, a.validate, validate_ik_seed=a.ik_seed, validate_ik=a.ik,
                         threads=a.threads, head_refit_augment=a.augment)  # fmt: skip
    except KStarError as exc:
        raise SystemExit(f"error: {exc}") from None
    if a.json:
        print(json.dumps(best))
    elif best is not None:
        print(f"selected step {best['step']}: validation success {best['success_rate']:.0%}")


if __name__ == "__main__":
    main()
