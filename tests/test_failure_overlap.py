"""``benchmarks/failure_overlap.py``: cells that fail the same episodes are told from cells that fail
independently, and the expectation under independence is the exact one."""

from __future__ import annotations

import numpy as np


def _cells(fail_sets: dict[str, set[int]], n: int = 100) -> dict[str, dict[str, bool]]:
    return {name: {str(100000 + e): e not in fails for e in range(n)} for name, fails in fail_sets.items()}


def test_shared_hard_scenes_are_found_and_disjoint_failures_are_not(benchmark_script):
    fo = benchmark_script("failure_overlap")
    hard = set(range(20))
    same = fo.overlap(_cells({"a/s0": hard, "b/s0": hard | {50}, "a/s1": hard - {0}}), permutations=2000)
    assert same["shared"] == 20 + 19 + 19
    assert same["expected"] == round((20 * 21 + 20 * 19 + 21 * 19) / 100, 1)
    assert same["ratio"] > 4 and same["p_value"] < 0.01
    assert list(same["most_failed"].items())[0] == ("100001", 3)  # episode 0 is failed by two of three only
    apart = fo.overlap(_cells({"a/s0": set(range(20)), "b/s0": set(range(20, 40))}), permutations=2000)
    assert apart["shared"] == 0 and apart["p_value"] == 1.0 and apart["most_failed"] == {}
    assert fo.overlap(_cells({"a/s0": {3}, "b/s0": set()})) is None  # one failing cell: nothing to compare


def test_independent_failures_look_independent(benchmark_script):
    fo = benchmark_script("failure_overlap")
    rng = np.random.default_rng(1)
    cells = {f"p{i}/s0": set(np.flatnonzero(rng.random(100) < 0.4).tolist()) for i in range(4)}
    found = fo.overlap(_cells(cells), permutations=2000)
    assert 0.7 < found["ratio"] < 1.3 and found["p_value"] > 0.05


def test_by_task_keeps_tasks_and_demo_counts_apart_and_the_table_names_the_policies(benchmark_script):
    fo = benchmark_script("failure_overlap")
    outcomes = _cells({"x": set(range(10)), "y": set(range(10))})
    rows = [
        {"task": t, "demos": d, "policy": p, "seed": 0, "outcomes": outcomes[k]}
        for t, d in (("lift", 100), ("lift", 20)) for p, k in (("kstar", "x"), ("dp-ee", "y"))
    ]  # fmt: skip
    found = fo.by_task(rows, permutations=200)
    assert list(found) == ["lift, 20 demos", "lift, 100 demos"]
    lines = fo.table(found, {"kstar": "KStar", "dp-ee": "DP-EE"})
    assert lines[2].startswith("| lift, 20 demos | KStar s0 (10), DP-EE s0 (10) | 10 | 1.0 | 10.00 |")


def test_a_cell_failing_every_episode_is_left_out_not_counted(benchmark_script):
    fo = benchmark_script("failure_overlap")
    hard = set(range(20))
    cells = {"a/s0": hard, "b/s0": hard | {50}}
    alone = fo.overlap(_cells(cells), permutations=500)
    with_all = fo.overlap(_cells({**cells, "c/s0": set(range(100)), "d/s0": set()}), permutations=500)
    assert with_all["left_out"] == {"c/s0": 100} and list(with_all["failures"]) == ["a/s0", "b/s0"]
    assert [with_all[k] for k in ("shared", "expected", "ratio")] == [alone[k] for k in ("shared", "expected", "ratio")]
    # counted, it would have added 20 + 21 shared failures to both sides and pulled the ratio towards 1
    assert fo.table({"t": with_all})[2].split(" | ")[1].endswith("; left out, failing every episode: c s0 (100)")
    assert fo.overlap(_cells({"a/s0": hard, "c/s0": set(range(100))})) is None
