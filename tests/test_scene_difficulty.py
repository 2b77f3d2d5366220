"""``benchmarks/scene_difficulty.py``: Spearman's rho with ties, and a failure pattern planted along one
object coordinate of real scenes is found on that coordinate."""

from __future__ import annotations

import numpy as np
import pytest


def test_spearman_ranks_ties_and_is_two_sided(benchmark_script):
    sd = benchmark_script("scene_difficulty")
    x = np.arange(20.0)
    assert sd.spearman(x, x**3, 500)[0] == pytest.approx(1.0)
    rho, p = sd.spearman(x, -x, 500)
    assert rho == pytest.approx(-1.0) and p < 0.01
    ties = np.array([0, 0, 1, 1, 2, 2, 3, 3.0])
    assert sd._ranks(ties).tolist() == [0.5, 0.5, 2.5, 2.5, 4.5, 4.5, 6.5, 6.5]
    assert np.isnan(sd.spearman(x, np.ones(20), 10)[0])  # a constant has no rank order


def test_failures_planted_along_the_box_position_are_found_there(benchmark_script):
    sd = benchmark_script("scene_difficulty")
    seeds = list(range(100000, 100030))
    names, feats = sd.scene_features("push_box", seeds)
    x = feats[:, names.index("box.x")]
    hard = {str(s) for s, v in zip(seeds, x, strict=True) if v > np.median(x)}  # fail the scenes right of centre
    outcomes = {str(s): str(s) not in hard for s in seeds}
    report = {"cells": [{"task": "push_box", "policy": p, "seed": 0, "outcomes": outcomes} for p in ("a", "b")]}
    found = sd.difficulty(report, "push_box", list(range(30)), permutations=500)
    assert found["features"]["box.x"]["rho"] > 0.8 and found["features"]["box.x"]["p_value"] < 0.01
    assert abs(found["features"]["box.y"]["rho"]) < 0.5
    assert all(h["failures"] == 2 and str(h["seed"]) in hard for h in found["hardest"])
    with pytest.raises(sd.KStarError, match="no cell of 'lift_ball'"):
        sd.difficulty(report, "lift_ball", [0])
