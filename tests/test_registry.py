"""A new policy or task is one registration (README, "Add a policy, a task or a robot"); a new robot:
`tests/test_robots.py::test_a_registered_robot_loads_by_name`."""

from __future__ import annotations

import json

import pytest

from kstar.data.collect import collect
from kstar.data.dataset import KeyframeDataset
from kstar.evaluate import run_policy_episode
from kstar.exceptions import KStarError, UnknownTaskError
from kstar.policy import (
    KStarPolicy,
    PolicySpec,
    build_model,
    load_policy,
    make_dataset,
    policy_names,
    preset,
    register_policy,
)
from kstar.policy.agent import KeyframeAgent
from kstar.protocol import EpisodeEval
from kstar.sim.expert import run_expert_episode
from kstar.sim.tasks import make_env, register_task, task_class, task_robot
from kstar.sim.tasks.lift_ball import LiftBall
from kstar.train import train
from tiny import TINY

# ---- a policy: the regularizer without the graph (an ablation the paper does not run)
REG_ONLY = register_policy(
    PolicySpec(
        name="reg-only",
        model=KStarPolicy,
        dataset=KeyframeDataset,
        agent=KeyframeAgent,
        switches={"use_graph": False, "use_regularizer": True, "action_space": "keyframe_pose"},
        description="the kinematics regularizer without the spatial-temporal graph",
    )
)


# ---- a task: lift_ball with a higher bar for success
@register_task
class LiftBallHigh(LiftBall):
    task_name = "lift_ball_high"
    instructions = ("lift the ball high",)

    def success(self) -> bool:
        return bool(self.object_poses()["ball"][2] >= self.rest_pos[2] + 0.5)  # the expert lifts 0.25 m


@pytest.mark.slow
def test_a_registered_policy_is_configured_trained_and_evaluated_by_name(tmp_path, panda_pair):
    assert "reg-only" in policy_names() and policy_names()[:4] == ("kstar", "dp-ee", "st-only", "dp-j")
    cfg = preset("lowdim", "reg-only", **TINY, tasks=("lift_ball",))
    assert (cfg.policy, cfg.use_graph, cfg.use_regularizer) == ("reg-only", False, True)
    store = tmp_path / "lift"
    collect("lift_ball", 2, store, cameras=())
    ds = make_dataset(cfg, store, panda_pair)
    assert isinstance(ds, KeyframeDataset) and len(ds) > 0
    model = build_model(cfg, panda_pair, ds.normalizer, state_dim=ds[0]["state"].shape[0], text_dim=8)
    assert isinstance(model, KStarPolicy) and not hasattr(model, "graph") and hasattr(model, "regularizer")
    report = train(cfg, store, tmp_path / "run", steps=3, progress=False)
    assert report.steps == 3 and json.loads((tmp_path / "run" / "config.json").read_text())["policy"] == "reg-only"
    policy = load_policy(tmp_path / "run")
    env = make_env("lift_ball", seed=100_000)
    result = run_policy_episode(policy, env, 100_000, max_decisions=2)
    env.close()
    assert result.decisions == 2 and isinstance(result, EpisodeEval)
    with pytest.raises(KStarError, match="acts in 'keyframe_pose'"):
        make_dataset(preset("lowdim", "reg-only", action_space="joint_trajectory"), store, panda_pair)
    with pytest.raises(KStarError, match="unknown policy 'nope'.*reg-only"):
        preset("lowdim", "nope")
    with pytest.raises(KStarError, match="registered twice"):
        register_policy(PolicySpec("reg-only", model=KStarPolicy, dataset=KeyframeDataset, agent=print))


def test_a_registered_task_is_built_run_and_judged_by_name():
    assert task_class("lift_ball_high") is LiftBallHigh and task_robot("lift_ball_high") == "panda_pair"
    env = make_env("lift_ball_high", seed=0)
    result = run_expert_episode(env, 0)
    lifted = env.object_poses()["ball"][2] - env.rest_pos[2]
    env.close()
    assert 0.05 < lifted < 0.5  # the lift_ball expert lifts, but not to this task's bar
    assert not result.success and env.instruction == "lift the ball high"
    with pytest.raises(UnknownTaskError, match="lift_ball_high"):
        task_class("lift_bal")
