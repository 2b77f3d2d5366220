"""The seed-unit statistics (kstar.stats) on hand-computed cases."""

from __future__ import annotations

import math

import pytest

from kstar.stats import bootstrap_difference, seed_paired_test


def test_seed_paired_test_is_students_t_on_the_per_seed_differences():
    out = seed_paired_test({0: 0.9, 1: 0.8, 2: 0.7, 5: 0.1}, {0: 0.8, 1: 0.8, 2: 0.5})  # seed 5 has no pair
    assert out["seeds"] == [0, 1, 2] and out["differences"] == pytest.approx([0.1, 0.0, 0.2])
    # differences 0.1, 0, 0.2: mean 0.1, sd 0.1, t = sqrt(3) on 2 degrees of freedom, p = 1 - t / sqrt(2 + t^2)
    assert out["mean_difference"] == pytest.approx(0.1)
    assert out["p_value"] == pytest.approx(1 - math.sqrt(3) / math.sqrt(5))
    assert seed_paired_test({0: 0.5, 1: 0.7}, {0: 0.5, 1: 0.7})["p_value"] == 1.0
    assert seed_paired_test({0: 0.6, 1: 0.8}, {0: 0.5, 1: 0.7})["p_value"] == 0.0
    assert math.isnan(seed_paired_test({0: 0.6}, {0: 0.5})["p_value"])


def test_the_bootstrap_resamples_seeds_so_disagreeing_seeds_widen_the_interval():
    scenes = range(100)
    half = {e: e < 50 for e in scenes}
    never = dict.fromkeys(scenes, False)
    always = dict.fromkeys(scenes, True)
    agree = bootstrap_difference({0: half, 1: half}, {0: never, 1: never})
    disagree = bootstrap_difference({0: always, 1: never}, {0: never, 1: never})
    assert agree["mean_difference"] == disagree["mean_difference"] == 0.5
    lo, hi = agree["ci"]
    assert 0.4 < lo < 0.5 < hi < 0.6  # scenes alone: about +/- 0.07
    assert disagree["ci"] == (0.0, 1.0)  # the seeds drawn decide: both the good one, both the other, or one each
    assert bootstrap_difference({0: half}, {0: half})["ci"] == (0.0, 0.0)
    assert bootstrap_difference({0: half}, {1: half})["seeds"] == 0  # no seed in common
