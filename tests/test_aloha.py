"""The ALOHA setting: gym-aloha's scenes behind the task interface, experts, and the 12-joint pipeline."""

from __future__ import annotations

import subprocess
import sys

import mujoco
import numpy as np
import pytest
import torch

from kstar.data.collect import collect
from kstar.data.store import EpisodeStore
from kstar.robots.transforms import quat_to_matrix
from kstar.sim.cameras import CAMERA_NAMES
from kstar.sim.expert import run_expert_episode
from kstar.sim.tasks import make_env, task_robot

TASKS = ("aloha_transfer_cube", "aloha_insertion")


@pytest.fixture(scope="module")
def envs():
    made = {t: make_env(t) for t in TASKS}
    yield made
    for env in made.values():
        env.close()


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("aloha") / "transfer"
    collect("aloha_transfer_cube", 2, out, seed=0, cameras=())
    return out


def test_scenes_physics_and_success_are_gym_alohas(envs):
    from dm_control import mujoco as dm_mujoco
    from gym_aloha.constants import ASSETS_DIR
    from gym_aloha.tasks.sim import BOX_POSE, TransferCubeTask
    from gym_aloha.utils import sample_box_pose

    env = envs["aloha_transfer_cube"]
    env.reset(7)
    np.testing.assert_allclose(env.object_state(), sample_box_pose(7), atol=1e-12)
    assert task_robot("aloha_transfer_cube") == "aloha" and env.arm_dof == (6, 6)
    # the same actions in gym-aloha's own physics give the same trajectory (the added tool sites are massless)
    ref = dm_mujoco.Physics.from_xml_path(str(ASSETS_DIR / "bimanual_viperx_transfer_cube.xml"))
    BOX_POSE[0] = sample_box_pose(7)
    task = TransferCubeTask()
    with ref.reset_context():
        task.initialize_episode(ref)
    ref.data.qpos[:] = env.mj_data.qpos  # kstar starts with the grippers open
    ref.forward()
    rng = np.random.default_rng(0)
    for _ in range(30):
        q = env.joint_positions() + rng.normal(0, 0.05, 12)
        grip = rng.random(2) > 0.5
        env.step_joints(q, grip)
        task.before_step(env.gym_action(q, grip), ref)
        ref.step(10)
    np.testing.assert_allclose(env.mj_data.qpos, ref.data.qpos, atol=1e-9)
    assert env.success() == (task.get_reward(ref) == 4) and not env.success()  # the cube is still on the table


@pytest.mark.parametrize("task", TASKS)
def test_experts_succeed_through_the_pose_executor(envs, task):
    for seed in (100_000, 100_001):
        result = run_expert_episode(envs[task], seed)
        assert result.success, result.reason
        assert result.ik_failures == 0 and result.arm_contact_decisions == 0
        assert envs[task].task.get_reward(envs[task].physics) == 4
        assert result.phases_hit == [0, 1, 2, 3] and result.furthest_phase == 3  # gym-aloha's reward stages


def test_six_rgbd_cameras_see_the_cube(envs):
    env = envs["aloha_transfer_cube"]
    env.reset(3)
    frames = env.render(size=64)
    assert set(frames) == set(CAMERA_NAMES)
    cube = env.object_poses()["cube"][:3]
    for name in ("front", "overhead"):
        f = frames[name]
        assert f.rgb.shape == (64, 64, 3) and f.depth.shape == (64, 64) and np.all(f.depth > 0)
        # project the cube's centre with the calibration: the point cloud there lies on the cube
        cam = np.linalg.inv(f.extrinsics) @ np.append(cube, 1.0)
        u, v = (f.intrinsics @ (cam[:3] / cam[2]))[:2]
        point = f.points[int(round(v)), int(round(u))]
        assert np.linalg.norm(point - cube) < 0.04, (name, point, cube)
        assert f.rgb[int(round(v)), int(round(u)), 0] > 150  # and it is red


def test_aloha_fk_agrees_with_the_simulator_on_recorded_demos(demos, aloha):
    store = EpisodeStore.open(demos, robot="aloha")
    for name in store.episode_names():
        ep = store.read(name, cameras=False)
        assert ep.robot == "aloha" and ep.steps["joint_positions"].shape[1] == 12
        q = torch.as_tensor(ep.steps["joint_positions"], dtype=torch.float64)
        tools = aloha.forward_kinematics(q).tool_poses.numpy()  # [T, 2, 4, 4]
        rec = ep.steps["tool_poses"].astype(np.float64)
        assert np.abs(tools[..., :3, 3] - rec[..., :3]).max() < 1e-4
        for t in range(0, len(rec), 25):
            for arm in range(2):
                np.testing.assert_allclose(tools[t, arm, :3, :3], quat_to_matrix(rec[t, arm, 3:]), atol=1e-4)
        assert 6 <= len(ep.keyframes) <= 20


def test_policy_on_12_joints_trains_evaluates_and_refuses_the_other_robot(demos, tmp_path):
    from kstar.evaluate import evaluate
    from kstar.policy import load_policy, preset
    from kstar.train import train

    tiny = dict(backbone_dim=32, lowdim_hidden=32, gcn_hidden=16, gcn_layers=1, head_hidden=64, head_layers=2)
    cfg = preset("lowdim", "kstar", robot="aloha", batch_size=8, **tiny)
    run = tmp_path / "run"
    train(cfg, demos, run, steps=5, progress=False)
    policy = load_policy(run)
    graph = policy.model.graph.graph
    assert policy.robot.n_joints == 12 and graph.nodes_per_step == 12 and len(graph.spatial_edges_per_step) == 10
    summary = evaluate(run, "aloha_transfer_cube", episodes=1)
    assert summary["episodes"] == 1 and 1 <= summary["decisions_per_episode"] <= 25
    # a Panda config cannot train on ALOHA demos, and an ALOHA checkpoint is refused on a Panda task
    with pytest.raises(Exception, match="robot 'aloha', not 'panda_pair'"):
        train(preset("lowdim", "kstar", batch_size=8, **tiny), demos, tmp_path / "bad", steps=1)
    proc = subprocess.run(
        [sys.executable, "-m", "kstar.cli", "eval", "--checkpoint", str(run), "--task", "lift_ball", "--quiet"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "trained on aloha_transfer_cube" in proc.stderr and "Traceback" not in proc.stderr


def test_tool_site_is_the_robots_tool_frame(envs, aloha):
    env = envs["aloha_insertion"]
    env.reset(0)
    q = torch.as_tensor(env.joint_positions(), dtype=torch.float64)
    fk = aloha.forward_kinematics(q).tool_poses.numpy()
    d = env.mj_data
    for arm, site in enumerate(env.grip_sites):
        np.testing.assert_allclose(fk[arm, :3, 3], d.site_xpos[site], atol=1e-6)
        np.testing.assert_allclose(fk[arm, :3, :3], d.site_xmat[site].reshape(3, 3), atol=1e-6)
        # the tool's z is the approach axis: the fingers (slide axis = tool x) close across it
        finger = env.mj_model.joint(f"vx300s_{('left', 'right')[arm]}/left_finger").id
        assert abs(abs(np.dot(d.xaxis[finger], fk[arm, :3, 0])) - 1.0) < 1e-6
    assert mujoco.mj_name2id(env.mj_model, mujoco.mjtObj.mjOBJ_SITE, "kstar_left_tool") >= 0
