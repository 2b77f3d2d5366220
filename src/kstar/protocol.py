"""The evaluation protocol's constants and file names, in one place (``BENCHMARK.md``).

Seed bands: demonstrations are collected from seed 0 upward, closed-loop validation (checkpoint
choice) uses seeds from :data:`VALIDATION_SEED`, evaluation seeds from :data:`EVAL_SEED`, so no
evaluation episode ever starts from a scene a demonstration or a validation saw. An episode gets at
most :data:`MAX_DECISIONS` policy decisions (RLBench2's budget).
"""

from __future__ import annotations

from pathlib import Path

DEMO_SEED = 0
VALIDATION_SEED = 50_000
EVAL_SEED = 100_000
MAX_DECISIONS = 25


def eval_file(
    run: str | Path,
    task: str,
    seed: int,
    episodes: int,
    denoising_steps: int | None = None,
    ik_seed: str = "predicted",
) -> Path:
    """Where ``kstar eval`` writes the results of ``episodes`` episodes of ``task`` from ``seed``."""
    tag = f"_k{denoising_steps}" if denoising_steps is not None else ""
    tag += f"_ik{ik_seed}" if ik_seed != "predicted" else ""
    return Path(run) / f"eval_{task}_seed{seed}_n{episodes}{tag}.json"
