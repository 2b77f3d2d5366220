"""``benchmarks/scene_difficulty.py``: Spearman's rho with ties, a failure pattern planted along one object
coordinate of real scenes is found on that coordinate, and one cell's failures are placed in the task frame."""

from __future__ import annotations

import numpy as np
import pytest

from kstar.sim.tasks import make_env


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


def test_one_cells_failures_are_read_against_the_task_frame_the_environment_resets(benchmark_script):
    """``--cells`` keeps one cell; the failing scenes' range of the task frame's shift (as the environment resets
    it) and the evaluation and training scenes inside it are counted; an unknown cell is refused by name."""
    sd = benchmark_script("scene_difficulty")
    seeds, failed = list(range(100000, 100012)), {100000, 100003, 100007}
    env = make_env("push_box", image_size=32)
    shift_y = {}
    for s in [*seeds, *range(12)]:
        env.reset(s)
        shift_y[s] = float(env.frame.shift[1])
    cell = {"task": "push_box", "policy": "kstar", "seed": 2, "outcomes": {str(s): s not in failed for s in seeds}}
    other = {**cell, "seed": 0, "outcomes": {str(s): True for s in seeds}}
    found = sd.difficulty({"cells": [other, cell]}, "push_box", list(range(12)), permutations=200, cells=["kstar/s2"])
    assert found["cells"] == ["kstar/s2"] and found["failures_per_scene"] == pytest.approx(3 / 12)
    y = found["features"]["frame.y"]
    lo, hi = min(shift_y[s] for s in failed), max(shift_y[s] for s in failed)
    assert y["failures_range"] == [round(lo, 4), round(hi, 4)]
    inside = lambda s: lo - 1e-12 <= shift_y[s] <= hi + 1e-12  # noqa: E731
    assert y["in_failures_range"] == {"eval_scenes": sum(map(inside, seeds)), "failing_scenes": 3,
                                      "training_scenes": sum(map(inside, range(12)))}  # fmt: skip
    with pytest.raises(sd.KStarError, match="no push_box cell dp-ee/s2; its cells: kstar/s0, kstar/s2"):
        sd.difficulty({"cells": [other, cell]}, "push_box", list(range(12)), permutations=10, cells=["dp-ee/s2"])
