"""The simulated benchmark: tasks, success checks, experts, the pose executor, cameras, bad input."""

from __future__ import annotations

import subprocess
import sys

import mujoco
import numpy as np
import pytest

from kstar import scene
from kstar.sim.env import SimulationUnstable
from kstar.sim.executor import ArmCommand, InvalidTarget, PoseExecutor
from kstar.sim.expert import run_expert_episode
from kstar.sim.tasks import UnknownTaskError, make_env, task_class

TASKS = ("push_box", "lift_ball", "handover_item_easy", "pick_laptop", "sweep_dustpan")


@pytest.fixture(scope="module")
def envs():
    built = {t: make_env(t, seed=0) for t in TASKS}
    yield built
    for env in built.values():
        env.close()


@pytest.mark.parametrize("task", TASKS)
def test_expert_succeeds(envs, task):
    env = envs[task]
    for seed in (100000, 100001):
        result = run_expert_episode(env, seed)
        assert result.success, f"{task} seed {seed}: {result.reason}"
        assert result.ik_failures == 0 and result.decisions >= 3
        # a successful expert episode shows every phase of the task, success last
        assert result.phases_hit == list(range(len(env.phases))) and result.furthest_phase == len(env.phases) - 1


@pytest.mark.parametrize("task", TASKS)
def test_doing_nothing_reaches_no_phase(envs, task):
    env = envs[task]
    env.reset(7)
    PoseExecutor(env).hold(20)
    assert env.furthest_phase == -1 and env.phase_checks() == [False] * len(env.phases)


@pytest.mark.parametrize("task", TASKS)
def test_doing_nothing_fails(envs, task):
    env = envs[task]
    env.reset(7)
    PoseExecutor(env).hold(40)
    assert not env.succeeded and not env.success()


@pytest.mark.parametrize("task", TASKS)
def test_variation_comes_from_the_seed_only(envs, task):
    env = envs[task]
    a = env.reset(11)["object_state"]
    env.reset(12)
    b = env.reset(11)["object_state"]
    c = env.reset(12)["object_state"]
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-3


def _put(env, name, pos, quat=(1, 0, 0, 0)):
    obj = {"ball": "ball", "box": "box", "item": "item"}[name]
    env.set_free_pose(getattr(env, obj), pos, quat)
    mujoco.mj_forward(env.mj_model, env.mj_data)


def test_lift_ball_success_and_near_miss(envs):
    env = envs["lift_ball"]
    env.reset(3)
    _put(env, "ball", env.rest_pos + [0, 0, 0.06])
    assert env.success()
    _put(env, "ball", env.rest_pos + [0, 0, 0.04])
    assert not env.success()


def test_push_box_success_and_near_miss(envs):
    from kstar.sim.poses import yaw_quat

    env = envs["push_box"]
    env.reset(3)
    center = env.target + np.array([0, 0, 0.064])
    q = yaw_quat(env.frame.yaw)
    # RLBench2's sensor: any part of the box over the 0.10 m square. The box's half width is 0.096 m
    # along the push and 0.192 m across it, the square's 0.05 m: overlap ends 0.146 / 0.242 m out
    for offset, inside in (((0, -0.140), True), ((0, -0.152), False), ((0.236, 0), True), ((0.248, 0), False)):
        _put(env, "box", center + env.frame.vector((*offset, 0)), q)
        assert env.success() is inside, offset
    _put(env, "box", center + [0, 0, 0.02], q)  # over the centre but lifted off the table
    assert not env.success()


def test_handover_success_needs_right_grip_and_left_release(envs):
    env = envs["handover_item_easy"]
    env.reset(5)
    executor = PoseExecutor(env, stop_on_success=False)
    checks = []
    for commands in env.expert():
        executor.execute(commands)
        checks.append(env.success())
    # after the right arm closes the left still holds, and once it opens its grip site is still inside
    # the block (RLBench2's sensor): near misses; once the left has retreated: success
    assert checks[4] is False and checks[5] is False and checks[6] is True
    _put(env, "item", [0.0, -0.3, scene.TABLE_TOP_Z + 0.3])  # in the air, in no gripper
    assert not env.success()


def test_handover_success_is_rlbench2s_grip_sensor_and_height(envs):
    from kstar.sim.tasks.handover_item_easy import HALF, SENSOR_MARGIN

    env = envs["handover_item_easy"]
    env.reset(5)  # both arms at their start poses, tool tips 0.34 m above the table
    right, left = (env.mj_data.site_xpos[env.grip_sites[a]].copy() for a in (1, 0))
    # the right grip site inside the block grown by 5 mm: held; 1 mm further out: not held
    _put(env, "item", right - [0, 0, HALF[2] + SENSOR_MARGIN - 0.001])
    assert env.in_gripper(1) and not env.in_gripper(0) and env.success()
    _put(env, "item", right - [0, 0, HALF[2] + SENSOR_MARGIN + 0.001])
    assert not env.in_gripper(1) and not env.success()
    _put(env, "item", left)  # in the left gripper only
    assert env.in_gripper(0) and not env.success()


def test_pick_laptop_success_needs_a_real_lift(envs):
    env = envs["pick_laptop"]
    env.reset(3)
    laptop = env.object_poses()["laptop"]
    assert not env.success()
    env.set_free_pose(env.laptop, laptop[:3] + [0, 0, 0.02], laptop[3:])  # lifted 2 cm, lid with it
    mujoco.mj_forward(env.mj_model, env.mj_data)
    assert env.success()
    env.set_free_pose(env.laptop, laptop[:3] + [0, 0, 0.008], laptop[3:])  # 8 mm: a near miss
    mujoco.mj_forward(env.mj_model, env.mj_data)
    assert not env.success()


def test_sweep_success_needs_all_five_particles_in_the_pan(envs):
    from kstar.sim.tasks.sweep_dustpan import DIRT_HALF, PAN_X, PAN_Y

    env = envs["sweep_dustpan"]
    env.reset(3)
    inside = [(PAN_X[0] + 0.03 + 0.05 * i, np.mean(PAN_Y), scene.TABLE_TOP_Z + DIRT_HALF) for i in range(5)]
    for obj, p in zip(env.dirt, inside, strict=True):
        env.set_free_pose(obj, p)
    mujoco.mj_forward(env.mj_model, env.mj_data)
    assert env.success()
    env.set_free_pose(env.dirt[4], (inside[4][0], PAN_Y[0] - 0.01, inside[4][2]))  # one just outside
    mujoco.mj_forward(env.mj_model, env.mj_data)
    assert not env.success()


def test_unknown_task_one_line():
    with pytest.raises(UnknownTaskError, match="known tasks: push_box"):
        task_class("stack_blocks")
    proc = subprocess.run(
        [sys.executable, "-m", "kstar.cli", "expert", "--task", "stack_blocks"], capture_output=True, text=True
    )
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and "push_box" in proc.stderr


def test_bad_targets_are_refused_before_the_simulator(envs):
    env = envs["lift_ball"]
    env.reset(0)
    executor = PoseExecutor(env)
    before = env.sim_state()
    good = ArmCommand(np.array([-0.2, 0, 1.1]), np.array([0, 1.0, 0, 0]), True)
    with pytest.raises(InvalidTarget, match="NaN"):
        executor.execute([ArmCommand(np.array([np.nan, 0, 1]), np.array([0, 1.0, 0, 0]), True), good])
    with pytest.raises(InvalidTarget, match="norm"):
        executor.execute([good, ArmCommand(np.array([0.2, 0, 1.1]), np.array([0, 2.0, 0, 0]), True)])
    np.testing.assert_array_equal(env.sim_state(), before)


def test_unreachable_target_leaves_that_arm_still(envs):
    env = envs["lift_ball"]
    env.reset(0)
    q0 = env.joint_positions()
    executor = PoseExecutor(env)
    far = ArmCommand(np.array([-0.65, 0.0, 3.0]), np.array([0, 1.0, 0, 0]), True)
    near = ArmCommand(env.tool_poses()[1, :3] + [0, 0.05, 0], env.tool_poses()[1, 3:], True)
    report = executor.execute([far, near])
    assert report.arms[0].ik_failed and not report.arms[1].ik_failed
    assert np.abs(env.joint_positions()[:7] - q0[:7]).max() < 0.02
    assert report.arms[1].pos_error < 0.01
    assert 0 < report.min_joint_margin < 3


def test_arm_contacts_are_counted(envs):
    env = envs["lift_ball"]
    env.reset(0)
    env.set_free_pose(env.ball, [0, 0.5, scene.TABLE_TOP_Z + 0.15])  # out of the way
    mujoco.mj_forward(env.mj_model, env.mj_data)
    down = np.array([0, 1.0, 0, 0])
    meet = [ArmCommand(np.array([-0.02, -0.2, 1.05]), down, True), ArmCommand(np.array([0.02, -0.2, 1.05]), down, True)]
    report = PoseExecutor(env).execute(meet)
    assert report.arm_contact and report.contacts


def test_instability_ends_the_episode_with_a_reason(envs):
    env = envs["lift_ball"]

    def blow_up(_commands, _report):
        env.mj_data.qvel[:] = 1e12  # an exploding state, as a bad contact would produce

    result = run_expert_episode(env, 0, on_decision=blow_up)
    assert not result.success and ("MuJoCo warning" in result.reason or "NaN" in result.reason)
    assert run_expert_episode(env, 1).success  # and the process goes on
    with pytest.raises(SimulationUnstable):
        env.reset(0)
        env.mj_data.qpos[0] = np.nan
        env.step_joints(env.joint_positions(), np.array([True, True]))


def test_cameras_and_point_cloud_on_the_table(envs):
    env = envs["lift_ball"]
    env.reset(0)
    frames = env.render(size=64)
    assert set(frames) == {
        "front",
        "overhead",
        "over_shoulder_left",
        "over_shoulder_right",
        "wrist_left",
        "wrist_right",
    }
    for f in frames.values():
        assert f.rgb.shape == (64, 64, 3) and f.rgb.dtype == np.uint8
        assert f.depth.shape == (64, 64) and np.isfinite(f.depth).all() and f.depth.min() > 0
        np.testing.assert_allclose(f.extrinsics[:3, :3] @ f.extrinsics[:3, :3].T, np.eye(3), atol=1e-6)
    pts = frames["overhead"].points.reshape(-1, 3)
    table = pts[(np.abs(pts[:, 0]) < 0.3) & (pts[:, 1] > -0.7) & (pts[:, 1] < -0.3)]
    assert len(table) > 50
    assert np.mean(np.abs(table[:, 2] - scene.TABLE_TOP_Z) < 0.01) > 0.95


def test_light_visual_meshes_keep_the_physics_and_the_picture(envs):
    """Simplified visual meshes: identical masses, collision geoms and trajectories; nearly the same image."""
    full, light = make_env("lift_ball", seed=0, visual_mesh_ratio=1.0), envs["lift_ball"]
    fm, lm = full.mj_model, light.mj_model
    assert lm.nmeshface < fm.nmeshface / 3
    for attr in ("body_mass", "body_inertia", "body_ipos", "geom_contype", "geom_conaffinity"):
        np.testing.assert_array_equal(getattr(fm, attr), getattr(lm, attr), err_msg=attr)
    collision = [g for g in range(fm.ngeom) if fm.geom_contype[g] or fm.geom_conaffinity[g]]
    for attr in ("geom_size", "geom_pos", "geom_quat", "geom_friction"):
        np.testing.assert_array_equal(getattr(fm, attr)[collision], getattr(lm, attr)[collision], err_msg=attr)
    for g in collision:
        if fm.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            assert fm.mesh_facenum[fm.geom_dataid[g]] == lm.mesh_facenum[lm.geom_dataid[g]]
    runs = []
    for env in (full, light):
        steps = []
        run_expert_episode(env, 3, on_step=lambda _i, e=env, s=steps: s.append(e.joint_positions().copy()))
        runs.append(np.array(steps))
    np.testing.assert_array_equal(runs[0], runs[1])
    a, b = full.render(["front"])["front"], light.render(["front"])["front"]
    assert np.mean(np.abs(a.depth - b.depth) > 0.01) < 0.1
    assert np.mean(np.abs(a.rgb.astype(int) - b.rgb.astype(int)).max(-1) > 32) < 0.1
    full.close()
