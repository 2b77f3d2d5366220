"""A new policy, task or robot is one registration (README, "Add a policy, a task or a robot")."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from kstar.data.dataset import KeyframeDataset
from kstar.data.normalize import Normalizer
from kstar.exceptions import KStarError, UnknownRobotError, UnknownTaskError
from kstar.policy import KStarPolicy, PolicySpec, build_model, policy_names, preset, register_policy
from kstar.policy.rollout import run_keyframe_episode
from kstar.robots import load_robot, register_robot
from kstar.sim.expert import run_expert_episode
from kstar.sim.tasks import make_env, register_task, task_class, task_robot
from kstar.sim.tasks.lift_ball import LiftBall
from tiny import TINY

# ---- a policy: the regularizer without the graph (an ablation the paper does not run)
REG_ONLY = register_policy(
    PolicySpec(
        name="reg-only",
        model=KStarPolicy,
        dataset=KeyframeDataset,
        rollout=run_keyframe_episode,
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


def test_a_registered_policy_is_configured_built_and_trained_by_name(panda_pair):
    assert "reg-only" in policy_names() and policy_names()[:4] == ("kstar", "dp-ee", "st-only", "dp-j")
    cfg = preset("lowdim", "reg-only", **TINY)
    assert (cfg.policy, cfg.use_graph, cfg.use_regularizer) == ("reg-only", False, True)
    norm = Normalizer([-1.0] * 3, [1.0] * 3, panda_pair.lower.tolist(), panda_pair.upper.tolist(), [0.0] * 5, [1.0] * 5)
    model = build_model(cfg, panda_pair, norm, state_dim=5, text_dim=8)
    assert isinstance(model, KStarPolicy) and not hasattr(model, "graph") and hasattr(model, "regularizer")
    b, m, j = 4, cfg.chunk, panda_pair.n_joints
    batch = {
        "state": torch.randn(b, 5),
        "joint_history": torch.zeros(b, cfg.history + 1, j),
        "target_pos": torch.rand(b, m, 2, 3) * 2 - 1,
        "target_rot6d": torch.randn(b, m, 2, 6),
        "target_gripper": torch.ones(b, m, 2),
        "target_joints": torch.zeros(b, m, j),
    }
    loss = model.loss(batch, torch.randn(b, 8))
    assert torch.isfinite(loss["loss"]) and float(loss["loss_joint"].detach()) > 0
    with pytest.raises(KStarError, match="unknown policy 'nope'.*reg-only"):
        preset("lowdim", "nope")
    with pytest.raises(KStarError, match="registered twice"):
        register_policy(PolicySpec("reg-only", model=KStarPolicy, dataset=KeyframeDataset, rollout=print))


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


def test_a_registered_robot_loads_by_name():
    register_robot("panda_pair_again", lambda: load_robot("panda_pair"))
    robot = load_robot("panda_pair_again")
    q = torch.as_tensor(robot.start_joints)[None]
    ref = load_robot("panda_pair").forward_kinematics(q).tool_poses
    np.testing.assert_allclose(robot.forward_kinematics(q).tool_poses.numpy(), ref.numpy())
    with pytest.raises(UnknownRobotError, match="panda_pair_again"):
        load_robot("panda_pair_agian")
