"""``benchmarks/push_offset.py --scenes``: an evaluation's failures are set against the scenes' variation as
the environment resets them, and a results file of another task is refused."""

from __future__ import annotations

import json

import pytest

from kstar.sim.tasks import make_env


def test_failures_are_read_against_the_scenes_the_environment_resets(tmp_path, benchmark_script):
    po = benchmark_script("push_offset")
    seeds, failed = [100000, 100001, 100002, 100003], {100000, 100003}
    results = tmp_path / "eval_push_box_seed100000_n4_ikcurrent.json"
    episodes = [{"seed": s, "success": s not in failed} for s in seeds]
    results.write_text(json.dumps({"task": "push_box", "per_episode": episodes}))
    found = po.scenes(results, None)
    env = make_env("push_box", image_size=32)
    shifts = {}
    for s in seeds:
        env.reset(s)
        shifts[s] = round(100 * float(env.frame.shift[1]), 2)
    assert found["episodes"] == 4 and found["failures"] == 2
    lost = sorted(shifts[s] for s in failed)
    assert found["features"]["shift_y"]["failures_range"] == lost
    at_least = found["shift_y_at_least_failures_min"]
    assert at_least["cm"] == lost[0] and at_least["scenes"] == sum(v >= lost[0] for v in shifts.values())
    assert at_least["failures"] == 2


def test_a_results_file_of_another_task_is_refused(tmp_path, benchmark_script):
    po = benchmark_script("push_offset")
    results = tmp_path / "eval_lift_ball_seed100000_n1_ikcurrent.json"
    results.write_text(json.dumps({"task": "lift_ball", "per_episode": [{"seed": 100000, "success": True}]}))
    with pytest.raises(SystemExit, match="no push_box results file"):
        po.scenes(results, None)
