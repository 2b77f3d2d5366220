"""benchmarks/keyframe_oracle.py: a demonstration's keyframes, executed by the evaluation's executor."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from kstar.data.collect import collect
from kstar.data.store import EpisodeStore
from kstar.sim.tasks import make_env


def _oracle():
    path = Path(__file__).parents[1] / "benchmarks" / "keyframe_oracle.py"
    spec = importlib.util.spec_from_file_location("keyframe_oracle", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("oracle") / "lift"
    collect("lift_ball", 1, out, seed=3, cameras=())
    store = EpisodeStore.open(out)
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
    # noise on an axis the mask leaves out changes nothing; on every axis, 20 cm of it fails the task
    only_x_of_nothing = np.zeros((2, 3))
    assert oracle.episode(env, demo, keys, noise_cm=20.0, mask=only_x_of_nothing)["success"]
    assert not oracle.episode(env, demo, keys, noise_cm=20.0)["success"]
    env.close()


def test_offsets_parse_and_bad_ones_are_refused():
    oracle = _oracle()
    offset = oracle.parse_offset("5,6:0:0,0,0.2")
    assert set(offset) == {5, 6}
    np.testing.assert_allclose(offset[5], [[0, 0, 0.002], [0, 0, 0]])
    for bad in ("5:0", "5,6:2:0,0,1", "a:0:0,0,1", "5:0:0,0"):
        with pytest.raises(SystemExit, match="--offset takes"):
            oracle.parse_offset(bad)
