"""Fast unit tests of pieces the end-to-end tests reach only indirectly (issue: tests that can fail)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from kstar.benchmark import _fmt, _mean_std, paired_comparison
from kstar.data.keyframes import keyframe_discovery
from kstar.data.normalize import Normalizer
from kstar.exceptions import DatasetError, KStarError
from kstar.protocol import EpisodeEval, summarize
from kstar.sim.executor import ArmCommand, PoseExecutor
from kstar.sim.ik import IK_POS_TOL
from kstar.sim.tasks import make_env
from kstar.stats import sign_test, wilson_interval
from kstar.train import _lr_lambda


def _normalizer() -> Normalizer:
    return Normalizer(
        position_low=[-1.0, -0.5, 0.8],
        position_high=[1.0, 0.5, 1.8],
        joint_low=[-2.0, 0.0],
        joint_high=[2.0, 1.0],
        state_mean=[1.0, -2.0, 0.5],
        state_std=[2.0, 0.5, 0.02],
    )


def test_normalizer_maps_boxes_to_unit_range_and_round_trips():
    n = _normalizer()
    corners = torch.tensor([[-1.0, -0.5, 0.8], [1.0, 0.5, 1.8], [0.0, 0.0, 1.3]])
    np.testing.assert_allclose(n.positions(corners).numpy(), [[-1, -1, -1], [1, 1, 1], [0, 0, 0]], atol=1e-6)
    p = torch.rand(5, 3) * 3 - 1
    torch.testing.assert_close(n.unpositions(n.positions(p)), p)
    q = torch.tensor([[2.0, 0.25]])
    np.testing.assert_allclose(n.joints(q).numpy(), [[1.0, -0.5]], atol=1e-6)
    torch.testing.assert_close(n.unjoints(n.joints(q)), q)
    np.testing.assert_allclose(n.state(torch.tensor([3.0, -2.0, 0.52])).numpy(), [1.0, 0.0, 1.0], atol=1e-5)


def test_normalizer_files_round_trip_and_bad_ones_are_refused(tmp_path):
    n = _normalizer()
    n.save(tmp_path / "stats.json")
    assert Normalizer.load(tmp_path / "stats.json") == n and not (tmp_path / "stats.json.tmp").exists()
    raw = json.loads((tmp_path / "stats.json").read_text())
    for std, why in (([1.0, 0.0, 1.0], "non-positive"), ([1.0, float("nan"), 1.0], "non-finite")):
        (tmp_path / "bad.json").write_text(json.dumps({**raw, "state_std": std}))
        with pytest.raises(DatasetError, match=why):
            Normalizer.load(tmp_path / "bad.json")
    (tmp_path / "cut.json").write_text((tmp_path / "stats.json").read_text()[:40])
    with pytest.raises(DatasetError, match="unreadable"):
        Normalizer.load(tmp_path / "cut.json")
    with pytest.raises(DatasetError, match=r"statistics .*nowhere.json are missing; recompute them or re-train"):
        Normalizer.load(tmp_path / "nowhere.json")
    (tmp_path / "extra.json").write_text(json.dumps({**raw, "colour": 1}))
    with pytest.raises(DatasetError, match="unreadable"):
        Normalizer.load(tmp_path / "extra.json")


@pytest.fixture(scope="module")
def executor():
    env = make_env("lift_ball")
    env.reset(100_000)
    yield PoseExecutor(env)
    env.close()


def test_ik_reaches_a_reachable_pose_within_limits_and_tries_seeds_in_order(executor):
    env, ik = executor.env, executor.iks[1]
    sl = env.arm_slice(1)
    qpos = env.mj_data.qpos.copy()
    rng = np.random.default_rng(0)
    lo, hi = ik.lower, ik.upper
    goal_q = env.start_joints[sl] + rng.uniform(-0.3, 0.3, size=7)
    goal_q = np.clip(goal_q, lo + 0.05, hi - 0.05)
    pos, mat = ik.site_pose(qpos, goal_q)
    res = ik.solve(qpos, pos, mat, [env.start_joints[sl]])
    assert res.success and res.pos_error < 1e-3 and np.all(res.q >= lo) and np.all(res.q <= hi)
    got_pos, _ = ik.site_pose(qpos, res.q)
    assert np.linalg.norm(got_pos - pos) < 1e-3
    # the first seed that converges wins: the exact answer as first seed comes back unchanged
    exact = ik.solve(qpos, pos, mat, [goal_q, env.start_joints[sl]], iterations=1)
    np.testing.assert_allclose(exact.q, goal_q, atol=1e-9)
    # a seed outside the limits is clipped into them before iterating
    far = ik.solve(qpos, pos, mat, [hi + 1.0], iterations=0)
    np.testing.assert_allclose(far.q, hi)
    # an unreachable target (3 m away) fails, and its answer still respects the limits
    bad = ik.solve(qpos, pos + np.array([0.0, 3.0, 0.0]), mat, [env.start_joints[sl]], iterations=40)
    assert not bad.success and bad.pos_error > IK_POS_TOL and np.all(bad.q >= lo) and np.all(bad.q <= hi)


def test_executor_seeds_the_ik_with_the_predicted_joints_first(executor):
    env = executor.env
    predicted = np.arange(env.n_joints if hasattr(env, "n_joints") else 14, dtype=float) * 0.01
    seeds = executor._seeds(0, env.joint_positions()[env.arm_slice(0)], predicted)
    np.testing.assert_allclose(seeds[0], predicted[env.arm_slice(0)])
    np.testing.assert_allclose(seeds[1], env.joint_positions()[env.arm_slice(0)])
    plain = executor._seeds(0, env.joint_positions()[env.arm_slice(0)], None)
    assert len(plain) == len(seeds) - 1
    np.testing.assert_allclose(plain[0], env.joint_positions()[env.arm_slice(0)])


def test_nearby_targets_that_need_the_ik_restarts_reach_the_same_branch():
    """The handover's receiving pose (right gripper sideways) is reachable from the start pose only
    through the IK's restarts. Targets within 5 mm and 0.01 of it must all be reached, on one branch:
    when the restarts were drawn from a hash of the target, 3 of these 12 failed and the rest landed on
    5 branches, so a policy 1 mm off the expert's target met a posture no demonstration had."""
    env = make_env("handover_item_easy")
    env.reset(100_000)
    executor = PoseExecutor(env)
    qpos, cur = env.mj_data.qpos.copy(), env.q_target[env.arm_slice(1)].copy()
    rng = np.random.default_rng(1)
    ends = []
    for _ in range(12):
        pos = np.array([0.199, -0.001, 1.063]) + rng.uniform(-0.005, 0.005, 3)
        quat = np.array([0.499, 0.499, -0.502, -0.5]) + rng.uniform(-0.01, 0.01, 4)
        cmd = ArmCommand(pos, quat / np.linalg.norm(quat), True)
        assert executor._cartesian_path(1, qpos, cur, cmd) is None  # the straight tool path cannot
        path, failed = executor.plan(1, qpos, cur, cmd)
        assert not failed
        ends.append(path[-1])
    env.close()
    assert np.ptp(np.array(ends), axis=0).max() < 0.3


def _ep(seed, success, decisions, invalid=0, ik_dec=0, ik=0, contact_dec=0, margin=0.5, ms=10.0):
    return EpisodeEval(seed, success, decisions, invalid, ik_dec, ik, contact_dec, contact_dec, margin, ms, 1.0)


def test_summarize_counts_rates_per_decision_and_per_episode():
    eps = [
        _ep(0, True, 5, ik_dec=1, ik=2, margin=0.2, ms=10),
        _ep(1, False, 25, invalid=5, contact_dec=3, margin=float("inf"), ms=20),
        _ep(2, True, 10, ik_dec=2, ik=2, margin=0.4, ms=30),
    ]
    s = summarize("lift_ball", eps, seconds=30.0, workers=2)
    assert s["success_rate"] == pytest.approx(2 / 3) and s["decisions_per_episode"] == pytest.approx(40 / 3)
    assert s["ik_failure_rate"] == pytest.approx(3 / 40) and s["ik_failures_per_episode"] == pytest.approx(4 / 3)
    assert s["arm_contact_rate"] == pytest.approx(3 / 40) and s["arm_contact_episode_rate"] == pytest.approx(1 / 3)
    assert s["invalid_decision_rate"] == pytest.approx(5 / 40)
    assert s["min_joint_margin"] == pytest.approx(0.2) and s["mean_min_joint_margin"] == pytest.approx(0.3)
    assert s["ms_per_decision"] == pytest.approx(20.0) and s["episodes_per_minute"] == pytest.approx(6.0)
    for e, furthest in zip(eps, (2, -1, 0), strict=True):
        e.furthest_phase = furthest
    assert eps[0].to_dict() == {f: getattr(eps[0], f) for f in eps[0].__dataclass_fields__}
    phased = summarize("push_box", eps, 30.0, 1, phases=("touched", "pushed_halfway", "at_target"))
    assert phased["phase_rates"] == pytest.approx({"touched": 2 / 3, "pushed_halfway": 1 / 3, "at_target": 1 / 3})


def test_learning_rate_warms_up_linearly_then_follows_a_cosine_to_zero():
    f = _lr_lambda(10, 110, "cosine")
    assert f(0) == pytest.approx(0.1) and f(9) == pytest.approx(1.0)
    assert f(10) == pytest.approx(1.0) and f(60) == pytest.approx(0.5) and f(110) == pytest.approx(0.0, abs=1e-12)
    assert f(35) == pytest.approx(0.5 * (1 + math.cos(math.pi * 0.25)))
    g = _lr_lambda(10, 110, "constant")
    assert g(4) == pytest.approx(0.5) and g(100) == 1.0
    with pytest.raises(KStarError, match="unknown learning-rate schedule"):
        _lr_lambda(10, 100, "linear")


def test_keyframes_of_a_12_joint_aloha_demo_use_its_6_6_split():
    steps = 30
    vel = np.zeros((steps, 12))
    vel[1:10, 6] = 1.0  # the right ViperX's waist turns, then both arms rest, then the left one moves
    vel[15:22, 5] = 1.0
    grip = np.ones((steps, 2), dtype=bool)
    grip[25:, 1] = False  # the right gripper closes at step 25
    keys = keyframe_discovery(vel, grip, arm_dof=(6, 6))
    assert keys == [10, 22, 25, 27, 29]  # stops after each motion, the gripper change, a stop once the buffer
    # has run out with the gripper steady again, the last frame
    with pytest.raises(ValueError, match=r"\[T, 12\]"):
        keyframe_discovery(np.zeros((steps, 14)), grip, arm_dof=(6, 6))
    with pytest.raises(ValueError, match=r"\[T, 14\]"):
        keyframe_discovery(vel, grip)  # the Pandas' (7, 7) split does not fit 12 joints


def test_benchmark_mean_and_std_over_seeds():
    m, s, n = _mean_std([0.6, 0.8, 1.0])
    assert (m, n) == (pytest.approx(0.8), 3) and s == pytest.approx(np.std([0.6, 0.8, 1.0]))
    assert _fmt([0.6, 0.8, 1.0]) == "80.0 ± 16.3 (n=3)" and _fmt([0.5]) == "50.0" and _fmt([]) == "-"


def test_wilson_intervals_sign_test_and_paired_comparison():
    lo, hi = wilson_interval(62, 100)
    assert lo == pytest.approx(0.5221, abs=1e-4) and hi == pytest.approx(0.7090, abs=1e-4)
    assert wilson_interval(0, 20)[0] == 0.0 and wilson_interval(0, 20)[1] == pytest.approx(0.1611, abs=1e-4)
    assert wilson_interval(20, 20)[1] == 1.0 and math.isnan(wilson_interval(0, 0)[0])
    assert sign_test(0, 0) == 1.0 and sign_test(5, 5) == 1.0
    assert sign_test(9, 1) == pytest.approx(22 / 1024) and sign_test(1, 9) == sign_test(9, 1)
    assert sign_test(6, 0) == pytest.approx(2 / 64)

    def cell(policy, seed, wins):
        return {"task": "t", "demos": 10, "policy": policy, "seed": seed, "outcomes": dict(enumerate(wins))}

    rows = [
        cell("kstar", 0, [1, 1, 1, 0, 0]),
        cell("dp-ee", 0, [1, 0, 0, 0, 1]),
        cell("kstar", 1, [1, 1, 0, 0, 0]),
        cell("dp-ee", 1, [0, 1, 0, 0, 0]),
        cell("dp-ee", 2, [1, 1, 1, 1, 1]),  # no kstar seed 2: not paired
    ]
    c = paired_comparison(rows, "t", 10, "kstar", "dp-ee")
    assert (c["pairs"], c["only_a"], c["only_b"]) == (10, 3, 1)
    assert c["difference"] == pytest.approx(0.2) and c["p_value"] == pytest.approx(sign_test(3, 1))
    # with the training seed as the unit: 60 - 40 and 40 - 20 points, the same at both seeds
    assert c["seed_differences"] == pytest.approx([0.2, 0.2]) and c["seed_p_value"] == 0.0
    lo, hi = c["bootstrap_ci95"]
    assert lo < 0.2 < hi
    assert paired_comparison(rows, "t", 10, "kstar", "st-only") is None


def test_summarize_gives_every_figure_and_survives_empty_cases():
    eps = [_ep(0, True, 1, contact_dec=1, margin=float("inf"), ms=4.0), _ep(1, False, 0, margin=float("inf"), ms=6.0)]
    s = summarize("lift_ball", eps, seconds=0.5, workers=3, phases=("touched_by_both", "lifted"))
    assert s == {
        "task": "lift_ball",
        "episodes": 2,
        "success_rate": 0.5,
        "decisions_per_episode": 0.5,
        "ik_failure_rate": 0.0,
        "ik_failures_per_episode": 0.0,
        "arm_contact_rate": 1.0,  # one contact decision of one decision
        "arm_contact_episode_rate": 0.5,
        "blocked_decision_rate": 0.0,
        "invalid_decision_rate": 0.0,
        "min_joint_margin": pytest.approx(float("nan"), nan_ok=True),  # no finite margin anywhere
        "mean_min_joint_margin": pytest.approx(float("nan"), nan_ok=True),
        "ms_per_decision": 5.0,
        "wall_seconds": 0.5,
        "episodes_per_minute": 240.0,
        "workers": 3,
        "phases": ["touched_by_both", "lifted"],
        "phase_rates": {"touched_by_both": 0.0, "lifted": 0.0},
    }
    none = summarize("lift_ball", [_ep(0, False, 0, ik_dec=1, ik=1, invalid=1)], seconds=1.0, workers=1)
    assert none["ik_failure_rate"] == 1.0 and none["invalid_decision_rate"] == 1.0  # 0 decisions: over 1
    assert summarize("t", [_ep(0, True, 1)], seconds=0.0, workers=1)["episodes_per_minute"] == pytest.approx(6e10)
