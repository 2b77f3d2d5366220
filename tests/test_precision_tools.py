"""The precision tools of benchmarks/: the keyframe oracle (a demonstration's keyframes through the
evaluation's executor), the dense oracle (its joint trajectory as DP-J executes one) and open_loop.py's
per-decision error and spread."""

from __future__ import annotations

import importlib.util
import json
import sys
from math import comb
from pathlib import Path

import numpy as np
import pytest
import torch

from kstar.data.collect import collect
from kstar.data.store import EpisodeStore
from kstar.robots import load_robot
from kstar.sim.tasks import make_env


def _script(name: str):
    path = Path(__file__).parents[1] / "benchmarks" / f"{name}.py"
    if str(path.parent) not in sys.path:  # as when run: a script's own folder is importable (dense_oracle)
        sys.path.insert(0, str(path.parent))
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _oracle():
    return _script("keyframe_oracle")


@pytest.fixture(scope="module")
def demo_store(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("oracle") / "lift"
    collect("lift_ball", 1, out, seed=3, cameras=())
    return out


@pytest.fixture(scope="module")
def demo(demo_store):
    store = EpisodeStore.open(demo_store)
    return store.read(store.episode_names()[0], cameras=False)


def test_the_demo_keyframes_succeed_through_the_executor_and_an_offset_breaks_them(demo):
    oracle = _oracle()
    env = make_env("lift_ball", seed=demo.seed, image_size=32)
    keys = oracle.decision_keyframes(demo)
    np.testing.assert_array_equal(keys, demo.keyframes)  # no merging asked: PerAct2's keyframes
    merged = oracle.decision_keyframes(demo, merge=0.01, merge_start=True)
    assert set(merged) <= set(keys) and len(merged) >= 2
    exact = oracle.episode(env, demo, keys)
    assert exact["success"] and exact["ik_failure_decisions"] == 0 and exact["decisions"] <= len(keys)
    # both hands 10 cm above every demonstrated target: they close on air and the ball is never lifted
    up = {k: np.asarray([[0, 0, 0.10], [0, 0, 0.10]]) for k in range(len(keys))}
    assert not oracle.episode(env, demo, keys, bias=up)["success"]
    # noise on an axis the mask leaves out changes nothing; on every axis, 30 cm of it fails the task (one
    # draw, fixed by the demo's seed: on task v2's scene 3 the draw at 20 cm happens to lift the ball)
    only_x_of_nothing = np.zeros((2, 3))
    assert oracle.episode(env, demo, keys, noise_cm=30.0, mask=only_x_of_nothing)["success"]
    assert not oracle.episode(env, demo, keys, noise_cm=30.0)["success"]
    env.close()


def test_the_demo_joint_trajectory_succeeds_as_dp_j_executes_it_and_joint_noise_breaks_it(demo):
    dense = _script("dense_oracle")
    env = make_env("lift_ball", seed=demo.seed, image_size=32)
    everything = np.ones(env.joint_lower.size)
    exact = dense.episode(env, demo, 0.0, 8, everything)
    assert exact["success"] and exact["steps"] <= demo.length and exact["tool_error_cm"] == 0.0
    # 0.3 rad on every joint, a new draw every 8 steps: the tool tips are centimetres off and miss the ball
    noisy = dense.episode(env, demo, 0.3, 8, everything)
    assert not noisy["success"] and noisy["steps"] == int(np.ceil(1.5 * demo.length))
    assert noisy["tool_error_cm"] > 5.0
    # noise on no joint changes nothing; offsets are one draw per chunk, repeatable from the seed
    assert dense.episode(env, demo, 0.3, 8, np.zeros_like(everything))["success"]
    a = dense.noise_offsets(7, 0.1, 20, 8, everything)
    np.testing.assert_array_equal(a, dense.noise_offsets(7, 0.1, 20, 8, everything))
    assert a.shape == (20, everything.size) and len({tuple(r) for r in a}) == 3  # steps 0-7, 8-15, 16-19
    env.close()


def test_offsets_parse_and_bad_ones_are_refused():
    oracle = _oracle()
    offset = oracle.parse_offset("5,6:0:0,0,0.2")
    assert set(offset) == {5, 6}
    np.testing.assert_allclose(offset[5], [[0, 0, 0.002], [0, 0, 0]])
    for bad in ("5:0", "5,6:2:0,0,1", "5:-1:0,0,1", "-1:0:0,0,1", "a:0:0,0,1", "5:0:0,0"):
        with pytest.raises(SystemExit, match="--offset takes"):
            oracle.parse_offset(bad)


def test_open_loop_counts_decisions_as_the_closed_loop_and_measures_bias_and_spread():
    ol = _script("open_loop")
    keys = np.asarray([10, 20, 30])
    assert [ol.decision_index(keys, s) for s in (0, 10, 20)] == [0, 1, 2]  # the samples: start, keyframes
    target = np.zeros((4, 2, 3))
    same = np.zeros((4, 3, 2, 3))
    np.testing.assert_allclose(ol.spread_cm(same), 0.0)
    pm = np.zeros((4, 2, 2, 3))
    pm[:, 0, :, 2], pm[:, 1, :, 2] = 0.01, -0.01  # two samples 1 cm above and below: spread 1 cm
    np.testing.assert_allclose(ol.spread_cm(pm), 1.0)
    biased = pm + np.asarray([0.0, 0.02, 0.0])  # and both 2 cm off in y
    rows = ol.by_decision(biased, target, np.asarray([0, 0, 1, 1]), np.zeros((4, 2, 2)))
    assert [r["decision"] for r in rows] == [0, 1] and rows[0]["states"] == 2
    arm = rows[1]["arms"][0]
    np.testing.assert_allclose(arm["error_mean_cm"], [0.0, 2.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(arm["error_std_cm"], [0.0, 0.0, 1.0], atol=1e-6)
    assert arm["spread_cm"] == 1.0 and arm["distance_mean_cm"] == pytest.approx(5**0.5, abs=0.01)
    eye = torch.eye(3).expand(2, 3, 3)
    quarter = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]).expand(2, 3, 3)
    np.testing.assert_allclose(ol.rotation_angle_deg(eye, quarter), [90.0, 90.0], atol=1e-3)
    np.testing.assert_allclose(ol.rotation_angle_deg(eye, eye), [0.0, 0.0], atol=1e-3)


def test_sweep_height_finds_the_stroke_however_a_policy_merges_its_decisions():
    sh = _script("sweep_height")
    assert sh.stroke_start([-0.4, -0.4, -0.4, -0.4, -0.21, -0.21, 0.23]) == 5  # KStar's seven decisions
    assert sh.stroke_start([-0.4, -0.4, -0.38, -0.23, -0.17, 0.30]) == 4  # DP-EE merging lift and approach
    assert sh.stroke_start([-0.4, -0.4, -0.4]) is None  # never swept
    assert sh._offset_z_mm("5,6:0:0,0,0.2") == pytest.approx(2.0) and sh._offset_z_mm("5,6:1:0,0,0.2") is None
    assert sh._offset_z_mm("1,2:0:0,0,-0.6") is None and sh._offset_z_mm("1,2:0:0,0,-0.6;5,6:0:0,0,-0.6") is None


def test_joint_margins_reads_the_cells_and_finds_the_demos_nearest_joint(demo_store, demo, tmp_path):
    jm = _script("joint_margins")
    robot = load_robot(demo.robot)
    q = demo.steps["joint_positions"]
    margin = np.minimum(q - np.asarray(robot.lower), np.asarray(robot.upper) - q)  # [T, joints]
    found = jm.demo_margins(demo_store)
    assert found["demos"] == 1 and found["worst"] == pytest.approx(found["mean"]) == pytest.approx(margin.min())
    assert 0 < found["worst"] < 1  # the expert keeps inside its limits, and nears one somewhere
    assert found["joint"] == robot.joint_names[int(margin.min(0).argmin())]
    for seed, (worst, mean) in enumerate(((-0.005, 0.1), (0.02, 0.3))):
        run = tmp_path / "panda100" / "runs" / "lift_ball" / "dp-j" / f"d100_s{seed}"
        run.mkdir(parents=True)
        episodes = [
            {"min_joint_margin": worst, "success": False, "arm_contact_steps": 4},
            {"min_joint_margin": 0.5, "success": True, "arm_contact_steps": 0},
        ]
        ev = {"min_joint_margin": worst, "mean_min_joint_margin": mean, "per_episode": episodes}
        (run / "eval_lift_ball_seed100000_n100_ikcurrent.json").write_text(json.dumps(ev))
        (run / "eval_lift_ball_seed100000_n100_ikpredicted.json").write_text(json.dumps({}))  # not the tables'
    evs = list(jm.evaluations(tmp_path))
    assert jm.cell_margins(evs) == {("panda100", "lift_ball", "dp-j"): [(-0.005, 0.1), (0.02, 0.3)]}
    past = jm.past_limit(evs)[("panda100", "lift_ball", "dp-j")]  # seed 0's first episode past it
    assert [past[k] for k in ("past", "past_success", "past_contact", "rest", "rest_success")] == [1, 0, 1, 3, 2]
    assert past["rest_contact"] == 1  # seed 1's first episode touched, within the limits
    assert jm.fisher_exact(3, 1, 1, 3) == pytest.approx(0.4857, abs=1e-4)  # Fisher's tea tasting, two-sided
    assert jm.fisher_exact(0, 10, 10, 0) == pytest.approx(2 / comb(20, 10))
    assert jm.fisher_exact(2, 2, 2, 2) == pytest.approx(1)
