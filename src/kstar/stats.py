"""Statistics of the protocol (``docs/benchmark.md``): the training seed is the unit.

A cell is one training seed evaluated on the same scenes as every other cell, so episodes are not
independent draws: failures cluster by scene, and a policy's seeds differ by more than their episodes
say. The primary test of a difference is therefore across training seeds (:func:`seed_paired_test`:
paired over seeds, Student's t on the per-seed differences), its interval a two-level bootstrap that
resamples seeds and then scenes within each seed (:func:`bootstrap_difference`). The per-episode sign
test (:func:`sign_test`, pooling seeds x scenes) and the Wilson interval of one cell's rate stay as
secondary figures.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from scipy import stats as _scipy_stats


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a success rate (95% for z = 1.96): honest at 0% and 100%."""
    if n <= 0:
        return float("nan"), float("nan")
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def sign_test(wins: int, losses: int) -> float:
    """Two-sided exact sign test (binomial, p = 1/2) on the discordant pairs; ties carry no information."""
    n = wins + losses
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, k) for k in range(min(wins, losses) + 1)) / 2**n
    return min(1.0, 2 * tail)


def seed_paired_test(a: Mapping[int, float], b: Mapping[int, float]) -> dict:
    """Rates ``a`` and ``b`` per training seed (the seeds both have), compared with the seed as the unit:
    the per-seed differences, their mean and the two-sided paired t-test's p-value (NaN with fewer than
    two seeds; 1.0 when every difference is 0)."""
    seeds = sorted(a.keys() & b.keys())
    diffs = np.asarray([a[s] - b[s] for s in seeds], dtype=float)
    out = {"seeds": seeds, "differences": diffs.tolist(), "mean_difference": float(diffs.mean()) if seeds else 0.0}
    if len(seeds) < 2:
        p = float("nan")
    elif np.allclose(diffs, 0, atol=1e-12):
        p = 1.0
    elif np.allclose(diffs, diffs[0], atol=1e-12, rtol=0):
        p = 0.0  # the same non-zero difference at every seed: no spread to test against
    else:
        p = float(_scipy_stats.ttest_rel([a[s] for s in seeds], [b[s] for s in seeds]).pvalue)
    out["p_value"] = p
    return out


def bootstrap_difference(
    a: Mapping[int, Mapping[int, bool]],
    b: Mapping[int, Mapping[int, bool]],
    resamples: int = 10_000,
    level: float = 0.95,
    seed: int = 0,
) -> dict:
    """The success difference ``a - b`` and its bootstrap interval, resampling training seeds (with
    replacement) and then, within each drawn seed, its scenes; ``a[seed][scene]`` is an episode's success.
    Only seeds both have and, per seed, scenes both evaluated count."""
    seeds = sorted(a.keys() & b.keys())
    per_seed = []
    for s in seeds:
        scenes = sorted(a[s].keys() & b[s].keys())
        if scenes:
            per_seed.append(np.asarray([float(a[s][e]) - float(b[s][e]) for e in scenes]))
    if not per_seed:
        return {"mean_difference": float("nan"), "ci": (float("nan"), float("nan")), "level": level, "seeds": 0}
    rng = np.random.default_rng(seed)
    n_seeds = len(per_seed)
    drawn = rng.integers(0, n_seeds, size=(resamples, n_seeds))
    means = np.zeros((resamples, n_seeds))
    for k, d in enumerate(per_seed):  # seed k's scenes resampled anew for every slot it is drawn into
        scene_means = d[rng.integers(0, len(d), size=(resamples, n_seeds, len(d)))].mean(axis=2)
        means += (drawn == k) * scene_means
    estimates = means.mean(axis=1)
    lo, hi = np.quantile(estimates, [(1 - level) / 2, (1 + level) / 2])
    point = float(np.mean([d.mean() for d in per_seed]))
    return {"mean_difference": point, "ci": (float(lo), float(hi)), "level": level, "seeds": n_seeds}
