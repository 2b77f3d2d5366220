"""The evaluation protocol in one place (``docs/benchmark.md``): constants, file names and the summariser.

Seed bands (:data:`BANDS`): demonstrations are collected from seed 0 upward, closed-loop validation
(checkpoint choice) uses seeds from :data:`VALIDATION_SEED`, every comparison that chooses a recipe
or a hyper-parameter the development band from :data:`DEVELOPMENT_SEED` (the default of ``kstar
eval`` and ``kstar benchmark``), and the final tables the sealed test band from :data:`TEST_SEED`,
once, after the recipe is frozen and tagged: :func:`check_band` refuses it unless asked with
``--test-band``, and every result file records its band. Seeds 100000-149999 are the band tables v1
were evaluated on, which recipe search also used (``tables-v1``). An episode gets at
most :data:`MAX_DECISIONS` policy decisions (RLBench2's budget). :func:`summarize` turns the
:class:`EpisodeEval` records of `kstar eval` into the figures every report shows (success, kinematic
feasibility per decision and per episode, phases reached).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from kstar.exceptions import KStarError

DEMO_SEED = 0
VALIDATION_SEED = 50_000
TABLES_V1_SEED = 100_000
DEVELOPMENT_SEED = 150_000
TEST_SEED = 1_000_000
#: the default first evaluation seed: the development band (the test band is asked for explicitly)
EVAL_SEED = DEVELOPMENT_SEED
#: (name, first seed) of each band, in order; a band ends where the next begins
BANDS = (
    ("demonstrations", DEMO_SEED),
    ("validation", VALIDATION_SEED),
    ("tables-v1", TABLES_V1_SEED),
    ("development", DEVELOPMENT_SEED),
    ("test", TEST_SEED),
)
MAX_DECISIONS = 25
#: what seeds the IK of a keyframe decision: the policy's predicted joints first, or the current joints only
IK_SEEDS = ("predicted", "current")


def band_of(seed: int) -> str:
    """The name of the band seed ``seed`` lies in (:data:`BANDS`)."""
    if seed < 0:
        raise KStarError(f"seed {seed} is negative; seeds start at 0")
    return [name for name, first in BANDS if seed >= first][-1]


def check_band(seed: int, episodes: int, test_band: bool = False) -> str:
    """The band of the evaluation seeds ``seed .. seed + episodes - 1``, or a one-line error when they
    cross a band's edge, reach the sealed test band without ``test_band``, or miss it with it."""
    first, last = band_of(seed), band_of(seed + max(episodes, 1) - 1)
    if first != last:
        raise KStarError(
            f"evaluation seeds {seed}..{seed + episodes - 1} cross from the {first} band into the {last} band; "
            "keep an evaluation inside one band (protocol.BANDS)"
        )
    if first == "test" and not test_band:
        raise KStarError(
            f"seeds from {TEST_SEED} are the sealed test band, used once for the final tables after the recipe is "
            "frozen and tagged; pass --test-band to evaluate there, or use the development band "
            f"(--seed {DEVELOPMENT_SEED}) to compare recipes"
        )
    if test_band and first != "test":
        raise KStarError(
            f"--test-band was given but seed {seed} is in the {first} band; the test band starts at {TEST_SEED}"
        )
    return first


def check_ik_seed(ik_seed: str) -> str:
    """``ik_seed`` if it is one of :data:`IK_SEEDS`, else a one-line error."""
    if ik_seed not in IK_SEEDS:
        raise KStarError(f"unknown --ik-seed {ik_seed!r}; use {' or '.join(IK_SEEDS)}")
    return ik_seed


def eval_file(
    run: str | Path,
    task: str,
    seed: int,
    episodes: int,
    denoising_steps: int | None = None,
    ik_seed: str = "predicted",
    max_decisions: int = MAX_DECISIONS,
    ik: str = "dls",
) -> Path:
    """Where ``kstar eval`` writes the results of ``episodes`` episodes of ``task`` from ``seed``."""
    tag = f"_k{denoising_steps}" if denoising_steps is not None else ""
    tag += f"_ik{ik_seed}" if ik_seed != "predicted" else ""
    tag += f"_d{max_decisions}" if max_decisions != MAX_DECISIONS else ""
    tag += f"_{ik}" if ik != "dls" else ""
    return Path(run) / f"eval_{task}_seed{seed}_n{episodes}{tag}.json"


@dataclass
class EpisodeEval:
    """One closed-loop episode as `kstar eval` (a policy) and `kstar expert` (the scripted expert) record it."""

    seed: int
    success: bool = False
    decisions: int = 0
    invalid_decisions: int = 0
    ik_failure_decisions: int = 0
    ik_failures: int = 0
    arm_contact_decisions: int = 0
    arm_contact_steps: int = 0
    min_joint_margin: float = float("inf")
    policy_ms: float = 0.0
    wall_seconds: float = 0.0
    reason: str = ""
    furthest_phase: int = -1  # index into the task's ``phases`` (-1: none reached)
    phases_hit: list[int] = field(default_factory=list)
    sim_seconds: float = float("nan")  # simulated time of the episode
    #: decisions where an arm's target was only reachable through the other arm (the mink executor refuses
    #: them; they are IK failures too)
    blocked_decisions: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


def phase_rates(phases: Sequence[str], furthest: Sequence[int]) -> dict[str, float]:
    """Share of episodes whose furthest phase is at least each phase (progress through the task)."""
    n = max(len(furthest), 1)
    return {name: sum(f >= k for f in furthest) / n for k, name in enumerate(phases)}


def summarize(task: str, episodes: list[EpisodeEval], seconds: float, workers: int, phases: Sequence[str] = ()) -> dict:
    decisions = sum(e.decisions for e in episodes)
    margins = [e.min_joint_margin for e in episodes if np.isfinite(e.min_joint_margin)]
    return {
        "task": task,
        "episodes": len(episodes),
        "success_rate": float(np.mean([e.success for e in episodes])),
        "decisions_per_episode": decisions / len(episodes),
        "ik_failure_rate": sum(e.ik_failure_decisions for e in episodes) / max(decisions, 1),
        "ik_failures_per_episode": sum(e.ik_failures for e in episodes) / len(episodes),
        "arm_contact_rate": sum(e.arm_contact_decisions for e in episodes) / max(decisions, 1),
        "arm_contact_episode_rate": float(np.mean([e.arm_contact_decisions > 0 for e in episodes])),
        "blocked_decision_rate": sum(e.blocked_decisions for e in episodes) / max(decisions, 1),
        "invalid_decision_rate": sum(e.invalid_decisions for e in episodes) / max(decisions, 1),
        "min_joint_margin": float(min(margins)) if margins else float("nan"),
        "mean_min_joint_margin": float(np.mean(margins)) if margins else float("nan"),
        "ms_per_decision": float(np.mean([e.policy_ms for e in episodes])),
        "wall_seconds": seconds,
        "episodes_per_minute": 60 * len(episodes) / max(seconds, 1e-9),
        "workers": workers,
        "phases": list(phases),
        "phase_rates": phase_rates(phases, [e.furthest_phase for e in episodes]),
    }
