"""The mink executor: both arms in one QP with a collision-avoidance limit between them."""

from __future__ import annotations

import numpy as np
import pytest

from kstar.exceptions import InvalidTarget
from kstar.sim.executor import ArmCommand, PoseExecutor
from kstar.sim.expert import run_expert_episode
from kstar.sim.poses import tool_quat
from kstar.sim.tasks import make_env


def _at_each_other(env) -> list[ArmCommand]:
    """Both tool tips sent to the point midway between them, pointing at each other."""
    tips = env.tool_poses()
    mid = tips[:, :3].mean(axis=0)
    toward = tips[1, :3] - tips[0, :3]
    toward[2] = 0
    toward /= np.linalg.norm(toward)
    return [ArmCommand(mid, tool_quat(toward, (0, 0, 1)), True), ArmCommand(mid, tool_quat(-toward, (0, 0, 1)), True)]


@pytest.mark.parametrize("task", ["aloha_transfer_cube", "push_box"])
def test_the_collision_limit_stops_two_tools_driven_at_each_other(task):
    env = make_env(task, seed=0)
    start = env.tool_poses()[:, :3]
    report = PoseExecutor(env, ik="mink").execute(_at_each_other(env))
    # no contact; the first arm's target is refused as reachable only through the other arm (blocked, an
    # IK failure, that arm stays) and the second, planned alone, reaches the midpoint
    assert report.contact_steps == 0 and report.blocked
    assert [a.blocked for a in report.arms] == [True, False] and report.ik_failures == 1
    tips = env.tool_poses()[:, :3]
    assert np.linalg.norm(tips[0] - start[0]) < 0.01
    assert np.linalg.norm(tips[1] - start.mean(axis=0)) < 0.02
    env.close()


def test_without_the_limit_the_same_decision_makes_the_arms_touch():
    env = make_env("aloha_transfer_cube", seed=0)
    report = PoseExecutor(env, ik="dls").execute(_at_each_other(env))
    assert report.contact_steps > 0 and not report.blocked and report.ik_failures == 0
    env.close()


@pytest.mark.parametrize("task", ["aloha_insertion", "handover_item_easy"])
def test_experts_succeed_through_the_mink_executor(task):
    env = make_env(task, seed=0)
    result = run_expert_episode(env, 100001, ik="mink")
    assert result.success and result.arm_contact_decisions == 0 and result.blocked_decisions == 0
    env.close()


def test_unknown_ik_is_one_line():
    env = make_env("aloha_transfer_cube", seed=0)
    with pytest.raises(InvalidTarget, match="unknown IK 'trac'; choose one of dls, mink"):
        PoseExecutor(env, ik="trac")
    env.close()


def test_the_ik_is_part_of_a_results_name_and_of_a_benchmark_plan(tmp_path):
    from kstar.benchmark import BenchmarkPlan, _eval_file, check_plan
    from kstar.exceptions import KStarError
    from kstar.protocol import eval_file

    assert eval_file(tmp_path, "push_box", 150000, 100).name == "eval_push_box_seed150000_n100.json"
    assert eval_file(tmp_path, "push_box", 150000, 100, ik="mink").name == "eval_push_box_seed150000_n100_mink.json"
    plan = BenchmarkPlan(tasks=("push_box",), ik="mink")
    assert _eval_file(tmp_path, plan, "push_box").name == "eval_push_box_seed150000_n100_mink.json"
    with pytest.raises(KStarError, match="unknown --ik 'trac'; choose one of dls, mink"):
        check_plan(BenchmarkPlan(tasks=("push_box",), ik="trac"))


def test_demonstrations_collected_through_mink_say_so_and_resume_only_so(tmp_path):
    """A store collected with ``ik="mink"`` records it; resuming it with the other IK is refused in one line
    (its joint postures are the mink executor's); a benchmark with ``--ik mink`` keeps its own stores."""
    from kstar.benchmark import _store
    from kstar.data.collect import collect
    from kstar.data.store import EpisodeStore
    from kstar.exceptions import DatasetError, KStarError
    from kstar.policy import preset

    out = tmp_path / "ho_mink"
    report = collect("handover_item_easy", 1, out, seed=100001, cameras=(), ik="mink")
    assert report.demos == 1 and EpisodeStore.open(out).meta["ik"] == "mink"
    with pytest.raises(DatasetError, match=r"collected with ik='mink', not 'dls'; resume with the same settings"):
        collect("handover_item_easy", 2, out, cameras=(), resume=True)
    with pytest.raises(KStarError, match="unknown --ik 'trac'; choose one of dls, mink"):
        collect("handover_item_easy", 1, tmp_path / "x", cameras=(), ik="trac")
    cfg = preset("lowdim")
    assert _store(tmp_path, "push_box", cfg).name == "push_box_lowdim"
    assert _store(tmp_path, "push_box", cfg, "mink").name == "push_box_lowdim_mink"
