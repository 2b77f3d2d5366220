"""The RLBench2-faithful tasks: each one's randomisation covers the ranges its docstring and
``docs/tasks.md`` state (200 placements each), and the tables-v1 versions stay runnable."""

from __future__ import annotations

import numpy as np
import pytest

from kstar import scene
from kstar.data.store import EpisodeStore
from kstar.exceptions import DatasetError
from kstar.sim.expert import run_expert_episode
from kstar.sim.poses import TaskFrame, yaw_of
from kstar.sim.tasks import RLBENCH2_TASKS, RLBENCH2_TASKS_V1, make_env, task_class

N = 200


def _placements(task: str) -> tuple[object, list[dict]]:
    """``N`` placements of ``task`` from seeds 0.. (the task's own ``_place_objects``, no physics step)."""
    env = make_env(task, seed=0)
    out = []
    for seed in range(N):
        env._place_objects(np.random.default_rng(seed))
        env.sim.forward()
        out.append({"frame": getattr(env, "frame", None), **{k: v.copy() for k, v in env.object_poses().items()}})
    return env, out


def _covers(values, lo: float, hi: float, slack: float = 0.05) -> None:
    """All ``values`` in [lo, hi] and reaching within ``slack`` of the range's width of both ends."""
    values = np.asarray(values)
    width = hi - lo
    assert values.min() >= lo - 1e-9 and values.max() <= hi + 1e-9, (values.min(), values.max(), lo, hi)
    assert values.min() <= lo + slack * width and values.max() >= hi - slack * width, (values.min(), values.max())


def test_task_frame_sample_is_uniform_over_the_documented_box():
    rng = np.random.default_rng(0)
    frames = [TaskFrame.sample(rng, np.pi / 8) for _ in range(N)]
    sx, sy = scene.TASK_SHIFT
    _covers([f.yaw for f in frames], -np.pi / 8, np.pi / 8)
    _covers([f.shift[0] for f in frames], -sx, sx)
    _covers([f.shift[1] for f in frames], -sy, sy)
    assert scene.TASK_SHIFT == (0.07, 0.10)  # tables v1: +/-0.02 (docs/tasks.md)


@pytest.mark.parametrize(
    ("task", "module_attr"), [("push_box", "BOX_START"), ("lift_ball", "BALL_AT"), ("pick_laptop", "HOLDER_AT")]
)
def test_task_placement_covers_yaw_and_shift(task, module_attr):
    import importlib

    mod = importlib.import_module(task_class(task).__module__)
    env, placed = _placements(task)
    frames = [p["frame"] for p in placed]
    sx, sy = scene.TASK_SHIFT
    _covers([f.yaw for f in frames], -mod.MAX_YAW, mod.MAX_YAW)
    _covers([f.shift[0] for f in frames], -sx, sx)
    _covers([f.shift[1] for f in frames], -sy, sy)
    obj = {"push_box": "box", "lift_ball": "ball", "pick_laptop": "holder"}[task]
    for p in placed:  # the object sits where the frame puts its nominal position, turned with it
        want = p["frame"].point(getattr(mod, module_attr))[:2]
        np.testing.assert_allclose(p[obj][:2], want, atol=1e-9)
    if task != "lift_ball":
        assert max(abs(yaw_of(p[obj][3:]) - p["frame"].yaw) for p in placed) < 1e-9
    env.close()


def test_handover_item_covers_the_left_half():
    from kstar.sim.tasks.handover_item_easy import ITEM_AT, MAX_YAW

    env, placed = _placements("handover_item_easy")
    sx, sy = scene.TASK_SHIFT
    items = np.stack([p["item"] for p in placed])
    _covers(items[:, 0], ITEM_AT[0] - sx, ITEM_AT[0] + sx)
    _covers(items[:, 1], ITEM_AT[1] - sy, ITEM_AT[1] + sy)
    _covers([yaw_of(q) for q in items[:, 3:]], -MAX_YAW, MAX_YAW)
    assert items[:, 0].max() < -0.1  # always on the left arm's side
    env.close()


def test_sweep_dirt_covers_the_patch():
    from kstar.sim.tasks.sweep_dustpan import N_DIRT, PATCH_X, PATCH_Y

    env, placed = _placements("sweep_dustpan")
    dirt = np.stack([p[f"dirt{i}"][:3] for p in placed for i in range(N_DIRT)])
    _covers(dirt[:, 0], *PATCH_X, slack=0.02)
    _covers(dirt[:, 1], *PATCH_Y, slack=0.02)
    for p in placed:  # at least 2 cm apart
        xy = np.stack([p[f"dirt{i}"][:2] for i in range(N_DIRT)])
        d = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(N_DIRT)
        assert d.min() >= 0.02
    env.close()


def test_faithful_tasks_are_rlbench2s_numbers():
    import kstar.sim.tasks.handover_item_easy as ho
    import kstar.sim.tasks.lift_ball as lb
    import kstar.sim.tasks.pick_laptop as pl
    import kstar.sim.tasks.push_box as pb
    import kstar.sim.tasks.sweep_dustpan as sw

    assert task_class("handover_item_easy").instructions[0] == "bring me the item"  # PerAct2 trains on [0]
    assert ho.LIFTED == pytest.approx(0.80 - 0.752)
    assert lb.FRICTION == 1.0 and lb.MAX_YAW == pytest.approx(np.pi / 8)
    assert pb.MAX_YAW == pytest.approx(np.pi / 18) and np.allclose(pb.SENSOR_HALF, 0.05)
    assert pl.HOLDER_MASS == 12.0 and pl.LID_MASS == 0.083
    assert sum(sw.BROOM_MASSES) == pytest.approx(0.445)
    assert sw.PAN_X[1] - sw.PAN_X[0] == pytest.approx(0.25) and sw.PAN_Y[1] - sw.PAN_Y[0] == pytest.approx(0.15)


def test_sweep_pan_walls_let_the_dirt_through():
    env = make_env("sweep_dustpan", seed=0)
    m = env.mj_model
    walls = [m.geom(f"pan_{w}").id for w in ("back", "side_l", "side_r")]
    assert all(m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0 for g in walls)
    assert m.geom_contype[m.geom("pan_handle").id] != 0  # the right arm still grasps the handle
    env.close()


@pytest.mark.parametrize("task", RLBENCH2_TASKS_V1)
def test_v1_tasks_stay_runnable(task):
    env = make_env(task, seed=0)
    assert env.task_name == task and task.removesuffix("_v1") in RLBENCH2_TASKS
    assert run_expert_episode(env, 100000).success
    if hasattr(env, "frame"):  # tables v1 placed within +/-2 cm
        assert np.abs(env.frame.shift[:2]).max() <= 0.02
    env.close()


def test_a_v1_store_is_refused_by_name(tmp_path):
    store = EpisodeStore.create(tmp_path / "old", "push_box", "panda_pair", [], 96, 1)
    meta = {k: v for k, v in store.meta.items() if k != "task_version"}  # as tables v1 wrote it
    store.root.attrs["kstar_store"] = meta
    with pytest.raises(DatasetError, match="tables v1's 'push_box' scenes .* now push_box_v1"):
        EpisodeStore.open(tmp_path / "old")
    import zarr

    on_disk = dict(zarr.open_group(str(tmp_path / "old"), mode="r").attrs["kstar_store"])
    assert on_disk == meta  # nothing rewritten
    assert EpisodeStore.create(tmp_path / "new", "push_box", "panda_pair", [], 96, 1).meta["task_version"] == 2
