"""Exact-value tests of the core numerics: rotations, keyframes, the generative heads, the kinematics
regularizer and the protocol's file names (what `make mutation` measures these modules against)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import torch

from kstar.data.keyframes import drop_start_keyframes, keyframe_discovery, merge_close_keyframes
from kstar.data.normalize import Normalizer
from kstar.data.rotations import matrix_to_quat, matrix_to_rot6d, quat_to_matrix, rot6d_to_matrix
from kstar.exceptions import KStarError
from kstar.policy import preset
from kstar.policy.diffusion import DDPMHead, Denoiser, FlowHead, make_head, timestep_embedding
from kstar.policy.kinematics import KinematicsRegularizer
from kstar.protocol import eval_file
from kstar.robots import transforms
from kstar.sim.ik import IKResult, rotation_error


def _random_quats(n: int, seed: int = 0) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _mujoco_matrix(q: np.ndarray) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, q)
    return out.reshape(3, 3)


# ---------------------------------------------------------------- rotations


def test_quaternion_to_matrix_equals_mujoco_in_torch_and_numpy():
    quats = _random_quats(20)
    ref = np.stack([_mujoco_matrix(q) for q in quats])
    got = quat_to_matrix(torch.as_tensor(quats * 3.0)).numpy()  # unnormalised input is normalised
    np.testing.assert_allclose(got, ref, atol=1e-12)
    for q, r in zip(quats, ref, strict=True):
        np.testing.assert_allclose(transforms.quat_to_matrix(q * 0.5), r, atol=1e-12)
    batched = quat_to_matrix(torch.as_tensor(quats * 2.0).reshape(4, 5, 4))  # normalised along the last axis
    torch.testing.assert_close(batched, torch.as_tensor(ref).reshape(4, 5, 3, 3), atol=1e-12, rtol=0)


def test_rot6d_is_the_first_two_columns_and_gram_schmidt_inverts_it():
    m = quat_to_matrix(torch.as_tensor(_random_quats(10, seed=1)))
    r6 = matrix_to_rot6d(m)
    assert r6.shape == (10, 6)
    torch.testing.assert_close(r6[:, :3], m[:, :, 0])
    torch.testing.assert_close(r6[:, 3:], m[:, :, 1])
    torch.testing.assert_close(rot6d_to_matrix(r6), m, atol=1e-12, rtol=0)
    grid = (r6 * 3.0).reshape(2, 5, 6)[:, :3]  # [2, 3, 6]: a middle axis of size 3, unnormalised columns
    torch.testing.assert_close(rot6d_to_matrix(grid), m.reshape(2, 5, 3, 3)[:, :3], atol=1e-12, rtol=0)


def test_rot6d_of_any_input_is_a_rotation_keeping_the_first_direction():
    r = torch.tensor([[2.0, 0.0, 0.0, 1.0, 3.0, 0.0], [0.0, 0.0, -5.0, 0.0, 2.0, 1.0]], dtype=torch.float64)
    m = rot6d_to_matrix(r)
    eye = torch.eye(3, dtype=torch.float64).expand(2, 3, 3)
    torch.testing.assert_close(m.transpose(-1, -2) @ m, eye)
    torch.testing.assert_close(torch.linalg.det(m), torch.ones(2, dtype=torch.float64))
    torch.testing.assert_close(m[0], eye[0])  # x along a; y = b minus its x part, normalised
    torch.testing.assert_close(m[1, :, 0], torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64))
    torch.testing.assert_close(m[1, :, 1], torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))


def test_matrix_to_quaternion_round_trips_with_a_non_negative_w():
    quats = _random_quats(30, seed=2)
    mats = np.stack([_mujoco_matrix(q) for q in quats])
    back = matrix_to_quat(mats.reshape(5, 6, 3, 3))
    assert back.shape == (5, 6, 4)
    back = back.reshape(30, 4)
    assert np.all(back[:, 0] >= 0)
    np.testing.assert_allclose(back, quats * np.sign(quats[:, :1]), atol=1e-9)
    one = matrix_to_quat(mats[3].astype(np.float32))  # one matrix, single precision
    assert one.shape == (4,) and one.dtype == np.float64
    np.testing.assert_allclose(one, quats[3] * np.sign(quats[3, 0]), atol=1e-6)


def test_pose_matrix_and_geodesic_angle():
    p = transforms.pose_matrix([1.0, 2.0, 3.0], [math.cos(0.3), 0.0, 0.0, math.sin(0.3)])  # 0.6 rad about z
    np.testing.assert_allclose(p[:3, 3], [1, 2, 3])
    np.testing.assert_allclose(p[3], [0, 0, 0, 1])
    np.testing.assert_allclose(p[:3, :3], _mujoco_matrix(np.array([math.cos(0.3), 0, 0, math.sin(0.3)])))
    np.testing.assert_allclose(transforms.pose_matrix([0, 0, 0]), np.eye(4))
    eye = torch.eye(3, dtype=torch.float64)
    for angle in (1e-6, 0.6, 2.0, math.pi - 1e-3):
        c, s = math.cos(angle), math.sin(angle)
        for rot in (
            torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64),
            torch.tensor([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]], dtype=torch.float64),
            torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=torch.float64),
        ):
            assert float(transforms.rotation_angle(eye, rot)) == pytest.approx(angle, rel=1e-6)
            assert float(transforms.rotation_angle(rot, eye)) == pytest.approx(angle, rel=1e-6)


def test_ik_rotation_error_is_the_world_axis_angle_from_current_to_target():
    rz = _mujoco_matrix(np.array([math.cos(0.2), 0.0, 0.0, math.sin(0.2)]))  # 0.4 rad about z
    rx = _mujoco_matrix(np.array([math.cos(0.5), math.sin(0.5), 0.0, 0.0]))  # 1.0 rad about x
    np.testing.assert_allclose(rotation_error(rz, np.eye(3)), [0, 0, 0.4], atol=1e-12)
    np.testing.assert_allclose(rotation_error(np.eye(3), rz), [0, 0, -0.4], atol=1e-12)
    # from rx to rx * rz: 0.4 rad about rx's z axis, expressed in the world frame
    np.testing.assert_allclose(rotation_error(rx @ rz, rx), rx @ [0, 0, 0.4], atol=1e-12)
    ok = IKResult(q=np.zeros(7), pos_error=0.01, rot_error=0.05)
    assert ok.success
    assert not IKResult(q=np.zeros(7), pos_error=0.0101, rot_error=0.0).success
    assert not IKResult(q=np.zeros(7), pos_error=0.0, rot_error=0.0501).success


# ---------------------------------------------------------------- keyframes


def _demo(steps: int, moving=(), grip_changes=(), dof=(7, 7)) -> tuple[np.ndarray, np.ndarray]:
    """Velocities [T, sum(dof)] (1 rad/s on the ``moving`` (frame, joint) pairs) and open grippers."""
    vel = np.zeros((steps, sum(dof)))
    for i, j in moving:
        vel[i, j] = 1.0
    grip = np.ones((steps, 2), dtype=bool)
    for i, arm in grip_changes:
        grip[i:, arm] = ~grip[i, arm]
    return vel, grip


def test_stops_are_keyframes_at_most_every_five_frames_from_frame_two():
    vel, grip = _demo(20)
    # still everywhere: stops at 2 (first eligible frame), then 7, 12, 17 (buffer), and the last frame 19
    assert keyframe_discovery(vel, grip) == [2, 7, 12, 17, 19]


def test_a_moving_joint_of_either_arm_prevents_a_stop():
    arm0 = [(i, 3) for i in range(20)]  # arm 0's joint 3 moves at every frame
    arm1 = [(i, 10) for i in range(20)]  # arm 1's joint 3
    vel, grip = _demo(20, moving=[m for m in arm0 if m[0] != 9] + arm1)  # arm 0 still at 9, arm 1 not
    assert keyframe_discovery(vel, grip) == [19]
    vel, grip = _demo(20, moving=arm1)  # arm 0 always still, arm 1 never
    assert keyframe_discovery(vel, grip) == [19]
    vel, grip = _demo(20, moving=[m for m in arm0 + arm1 if m[0] != 9])  # both still at frame 9 only
    assert keyframe_discovery(vel, grip) == [9, 19]


def test_the_stopping_threshold_is_inclusive():
    vel, grip = _demo(12)
    vel[:] = 0.5
    vel[6] = 0.1
    assert keyframe_discovery(vel, grip) == [6, 11]
    vel[6] = -0.1
    assert keyframe_discovery(vel, grip) == [6, 11]
    vel[6] = 0.1001
    assert keyframe_discovery(vel, grip) == [11]
    assert keyframe_discovery(vel, grip, stopping_delta=0.2) == [6, 11]


def test_gripper_changes_are_keyframes_and_block_stops_around_them():
    vel, grip = _demo(20, moving=[(i, 0) for i in range(20)], grip_changes=[(8, 1)])
    assert keyframe_discovery(vel, grip) == [8, 19]
    vel = np.zeros((20, 14))
    # still, but a gripper changes at 8: no stop where frames i-2..i+1 see the change (7, 8, 9)
    assert keyframe_discovery(vel, grip) == [2, 8, 10, 15, 19]


def test_the_last_two_frames_cannot_stop_and_an_adjacent_last_keyframe_is_merged():
    vel, grip = _demo(9, moving=[(i, 0) for i in range(9) if i != 7])
    assert keyframe_discovery(vel, grip) == [8]  # 7 is one of the last two frames: no stop there
    vel, grip = _demo(9, moving=[(i, 0) for i in range(9)], grip_changes=[(7, 0)])
    assert keyframe_discovery(vel, grip) == [8]  # 7 (gripper) and 8 (last) adjacent: 7 dropped
    vel, grip = _demo(9, moving=[(i, 0) for i in range(9)], grip_changes=[(6, 0)])
    assert keyframe_discovery(vel, grip) == [6, 8]


def test_one_frame_gripper_flickers_and_early_or_late_changes():
    still = np.zeros((12, 14))

    def grip(flicker=None, change=None):
        g = np.ones((12, 2), dtype=bool)
        if flicker is not None:
            g[flicker, 0] = False  # arm 0's gripper reads closed for this one frame only
        if change is not None:
            g[change:, 1] = False
        return g

    # a flicker at 5 makes 5 and 6 keyframes and blocks the stops whose window i-2..i+1 holds frame 5
    assert keyframe_discovery(still, grip(flicker=5)) == [2, 5, 6, 8, 11]
    assert keyframe_discovery(still, grip(flicker=8)) == [2, 8, 9, 11]  # no stop at 7: frame 8 is in its window
    assert keyframe_discovery(still, grip(change=1)) == [1, 3, 8, 11]  # a change at frame 1 is a keyframe
    # a change just before the last frame: the two are adjacent, the change is dropped (of 4 keyframes)
    assert keyframe_discovery(still, grip(change=10)) == [2, 7, 11]


def test_keyframes_split_the_joints_by_arm_dof_and_refuse_bad_shapes():
    vel, grip = _demo(12, moving=[(i, 6) for i in range(12)], dof=(6, 6))  # joint 6 is arm 1's first
    vel[5, 6] = 0.0
    assert keyframe_discovery(vel, grip, arm_dof=(6, 6)) == [5, 11]
    with pytest.raises(ValueError, match=r"\[T, 14\]"):
        keyframe_discovery(np.zeros((10, 12)), np.ones((10, 2)))
    with pytest.raises(ValueError):
        keyframe_discovery(np.zeros((10, 14)), np.ones((9, 2)))
    with pytest.raises(ValueError):
        keyframe_discovery(np.zeros((10, 14)), np.ones((10, 3)))


def test_close_keyframes_merge_into_the_next_unless_a_gripper_changes():
    pos = np.zeros((10, 2, 3))
    pos[4:, 0, 0] = 0.015  # arm 0 moves 1.5 cm at step 4
    pos[7:, 1, 2] = 0.10  # arm 1 moves 10 cm at step 7
    grip = np.ones((10, 2), dtype=bool)
    keys = [2, 4, 6, 8, 9]
    assert merge_close_keyframes(keys, pos, grip, min_move=0.02) == [6, 9]  # 2 -> 4 -> 6 (< 2 cm), 8 ~ 9
    assert merge_close_keyframes(keys, pos, grip, min_move=0.01) == [2, 6, 9]  # 1.5 cm counts as a move now
    assert merge_close_keyframes(keys, pos, grip, min_move=0.015) == [2, 6, 9]  # the bar is inclusive
    grip[4:, 1] = False  # arm 1 closes at 4: keyframes 2 and 4 differ in gripper state
    assert merge_close_keyframes(keys, pos, grip, min_move=0.02) == [2, 6, 9]
    grip[:] = True
    grip[9:, 0] = False  # a change between the last two keyframes keeps 8
    assert merge_close_keyframes(keys, pos, grip, min_move=0.02) == [6, 8, 9]
    assert merge_close_keyframes([5], pos, grip, 0.02) == [5] and merge_close_keyframes([], pos, grip, 0.02) == []
    # the move is each tool tip's own distance (the larger of the two), not a norm over both arms or axes
    both = np.zeros((3, 2, 3))
    both[1:, 0, :2] = 0.012  # arm 0: 1.7 cm diagonally
    both[2:, 0, 2] = 0.012  # then arm 0 and arm 1 1.2 cm each
    both[2:, 1, 0] = 0.012
    g3 = np.ones((3, 2), dtype=bool)
    assert merge_close_keyframes([0, 1, 2], both, g3, min_move=0.015) == [0, 2]  # 0 -> 1: 1.7 cm moved
    assert merge_close_keyframes([0, 1, 2], both, g3, min_move=0.018) == [2]  # neither moved 1.8 cm
    with pytest.raises(ValueError, match=r"\[T, 2, 3\]"):
        merge_close_keyframes(keys, np.zeros((10, 2, 7)), grip, 0.02)


def test_leading_keyframes_at_the_start_pose_are_dropped():
    pos = np.zeros((10, 2, 3))
    pos[2, 0, 0] = 0.001  # the arms settle 1 mm away at step 2
    pos[5:, 1, 2] = 0.10  # arm 1 moves 10 cm at step 5
    grip = np.ones((10, 2), dtype=bool)
    assert drop_start_keyframes([2, 4, 6, 9], pos, grip, 0.01) == [6, 9]  # 2 and 4 are where step 0 was
    assert drop_start_keyframes([2, 4, 6, 9], pos, grip, 0.0005) == [2, 4, 6, 9]  # 1 mm is a move at 0.5 mm
    grip[4:, 0] = False  # a gripper closes at step 4: that keyframe is a decision
    assert drop_start_keyframes([2, 4, 6, 9], pos, grip, 0.01) == [4, 6, 9]
    assert drop_start_keyframes([2, 3], np.zeros((10, 2, 3)), np.ones((10, 2), bool), 0.01) == [3]  # last kept
    assert drop_start_keyframes([], pos, grip, 0.01) == []


# ---------------------------------------------------------------- normaliser along other axes


def test_positions_normalise_along_a_channel_axis():
    norm = Normalizer([-1.0, 0.0, 1.0], [1.0, 2.0, 3.0], [0.0], [1.0], [0.0], [1.0])
    pts = torch.tensor([[-1.0, 0.0, 1.0], [1.0, 2.0, 3.0], [0.0, 1.0, 2.0]])  # rows: points, xyz last
    want = torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
    torch.testing.assert_close(norm.positions(pts), want)
    maps = pts.T.reshape(1, 3, 3, 1)  # [B, xyz, H, W]
    torch.testing.assert_close(norm.positions(maps, dim=-3), want.T.reshape(1, 3, 3, 1))
    torch.testing.assert_close(norm.unpositions(norm.positions(pts)), pts)


# ---------------------------------------------------------------- generative heads


def test_timestep_embedding_is_sin_then_cos_of_geometric_frequencies():
    emb = timestep_embedding(torch.tensor([0, 3]), 8)
    assert emb.shape == (2, 8)
    torch.testing.assert_close(emb[0], torch.tensor([0.0] * 4 + [1.0] * 4))
    freqs = torch.exp(-math.log(10000.0) * torch.arange(4) / 4)
    torch.testing.assert_close(emb[1], torch.cat([(3 * freqs).sin(), (3 * freqs).cos()]))
    far = timestep_embedding(torch.tensor([997]), 8)[0].double()  # large t: the frequencies must be exact
    f64 = torch.exp(-math.log(10000.0) * torch.arange(4, dtype=torch.float64) / 4)
    torch.testing.assert_close(far, torch.cat([(997 * f64).sin(), (997 * f64).cos()]), atol=2e-4, rtol=0)


class _Oracle(torch.nn.Module):
    """A denoiser that knows the answer: it predicts ``a0`` whatever its input."""

    def __init__(self, a0: torch.Tensor):
        super().__init__()
        self.a0 = a0
        self.calls: list[torch.Tensor] = []

    def forward(self, x, t, cond):
        self.calls.append(t.clone())
        return self.a0.expand_as(x)


@pytest.mark.parametrize("steps", [1, 2, 5, 10])
def test_both_heads_sample_what_a_perfect_denoiser_predicts_in_k_calls(steps):
    a0 = torch.tensor([[0.5, -0.25, 0.9, 0.0]])
    cond = torch.zeros(3, 7)
    for head in (DDPMHead(100), FlowHead(100)):
        oracle = _Oracle(a0)
        out = head.sample(oracle, cond, 4, steps, generator=torch.Generator().manual_seed(0))
        assert out.shape == (3, 4)
        torch.testing.assert_close(out, a0.expand(3, 4), atol=1e-5, rtol=0)
        assert len(oracle.calls) == steps
        first = float(oracle.calls[0][0])
        assert first == pytest.approx(99.0 if head.kind == "ddpm" else 100.0)  # from pure noise
        ts = [float(c[0]) for c in oracle.calls]
        assert ts == sorted(ts, reverse=True) and len(set(ts)) == steps


def test_flow_euler_steps_follow_the_straight_path():
    """With a denoiser that predicts 0, x_t = t * eps: each step scales the sample by t1 / t0."""
    head = FlowHead(100)
    g = torch.Generator().manual_seed(3)
    eps = torch.randn(2, 5, generator=torch.Generator().manual_seed(3))
    out = head.sample(_Oracle(torch.zeros(1, 5)), torch.zeros(2, 1), 5, 4, generator=g)
    torch.testing.assert_close(out, torch.zeros(2, 5))
    oracle = _Oracle(torch.zeros(1, 5))

    class Half(torch.nn.Module):  # predicts x / 2: the velocity is x / (2 t)
        def forward(self, x, t, cond):
            oracle.calls.append(t)
            return x / 2

    out = head.sample(Half(), torch.zeros(2, 1), 5, 2, generator=torch.Generator().manual_seed(3))
    # t: 1 -> 0.5: x += -0.5 * (x / 2) / 1 = 0.75 x; 0.5 -> 0: x += -0.5 * (x / 2) / 0.5 = 0.5 x
    torch.testing.assert_close(out, eps * 0.75 * 0.5)
    torch.testing.assert_close(torch.stack([c[0] for c in oracle.calls]), torch.tensor([100.0, 50.0]))


@pytest.mark.parametrize("head", [DDPMHead(100), FlowHead(100)], ids=["ddpm", "flow"])
def test_unrolled_sampler_is_the_sampler_with_gradients(head):
    """What a distilled student is trained through equals what it samples with (no clipping triggered)."""
    torch.manual_seed(0)
    net = Denoiser(action_dim=6, cond_dim=3, hidden=32, layers=2, time_dim=16)

    class Bounded(torch.nn.Module):  # outputs within (-1, 1): DDIM's clipping never acts
        def forward(self, x, t, cond):
            return 0.9 * torch.tanh(net(x, t, cond))

    cond, z = torch.randn(4, 3), torch.randn(4, 6)
    for steps in (1, 2, 10):
        sampled = head.sample(Bounded(), cond, 6, steps, noise=z)
        net.zero_grad()
        unrolled = head.unrolled(Bounded(), cond, z, steps)
        torch.testing.assert_close(unrolled, sampled, atol=1e-5, rtol=0)
        unrolled.pow(2).sum().backward()
        assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in net.out.parameters())
    assert not torch.equal(head.sample(Bounded(), cond, 6, 1, noise=z), head.sample(Bounded(), cond, 6, 1))


def test_training_pairs_regress_the_clean_action_at_valid_times():
    a0 = torch.rand(4000, 3) * 2 - 1
    torch.manual_seed(0)
    x, t, target = DDPMHead(100).training_pair(a0)
    assert target is a0 and x.shape == a0.shape and t.dtype == torch.long
    assert int(t.min()) == 0 and int(t.max()) == 99
    noise_share = (x - a0).abs().mean(1)  # larger t, noisier input
    assert float(noise_share[t > 80].mean()) > 2 * float(noise_share[t < 20].mean())
    torch.manual_seed(0)
    x, t, target = FlowHead(100).training_pair(a0)
    assert target is a0 and t.dtype == a0.dtype
    assert 0.0 <= float(t.min()) < 1.0 and 99.0 < float(t.max()) <= 100.0
    s = (t / 100)[:, None]
    eps = (x - (1 - s) * a0) / s  # the straight path x_t = (1 - t) a0 + t eps with eps ~ N(0, 1)
    assert abs(float(eps.mean())) < 0.05 and abs(float(eps.std()) - 1) < 0.05


def test_make_head_follows_the_config_and_refuses_unknown_heads():
    assert make_head(preset("lowdim")).kind == "ddpm"
    flow = make_head(preset("lowdim", head="flow", train_timesteps=50))
    assert flow.kind == "flow" and flow.scale == 50.0
    assert make_head(preset("lowdim", train_timesteps=50)).train_timesteps == 50
    with pytest.raises(KStarError, match="unknown head 'ode'; heads: ddpm, flow"):
        make_head(preset("lowdim", head="ode"))


def test_denoiser_maps_actions_to_actions_and_depends_on_all_inputs():
    torch.manual_seed(0)
    net = Denoiser(action_dim=6, cond_dim=5, hidden=32, layers=2, time_dim=16)
    x, t, c = torch.randn(3, 6), torch.tensor([0, 50, 99]), torch.randn(3, 5)
    out = net(x, t, c)
    assert out.shape == (3, 6)
    assert not torch.allclose(out, net(x + 1, t, c))
    assert not torch.allclose(out, net(x, t + 1, c))
    assert not torch.allclose(out, net(x, t, c + 1))


# ---------------------------------------------------------------- kinematics regularizer


def test_regularizer_joints_stay_within_limits_and_references_are_their_fk(panda_pair):
    robot = panda_pair
    lo, hi = torch.as_tensor(robot.lower), torch.as_tensor(robot.upper)
    norm = Normalizer([-1.0, -1.0, 0.5], [1.0, 1.0, 2.0], lo.tolist(), hi.tolist(), [0.0], [1.0])
    torch.manual_seed(0)
    reg = KinematicsRegularizer(robot, in_dim=8, chunk=2, hidden=16).double()
    assert reg.reference_dim == 2 * 2 * 9
    feats = torch.randn(3, 8, dtype=torch.float64) * 50  # saturate the tanh: joints at the limits
    joints_norm, joints, ref = reg(feats, norm)
    assert joints_norm.shape == joints.shape == (3, 2, robot.n_joints) and ref.shape == (3, 36)
    assert float(joints_norm.detach().abs().max()) <= 1.0
    assert torch.all(joints >= lo - 1e-9) and torch.all(joints <= hi + 1e-9)
    torch.testing.assert_close(norm.joints(joints), joints_norm)
    tool = robot.forward_kinematics(joints).tool_poses  # [3, 2, 2, 4, 4]
    ref = ref.reshape(3, 2, 2, 9)
    torch.testing.assert_close(ref[..., :3], norm.positions(tool[..., :3, 3]))
    torch.testing.assert_close(ref[..., 3:], matrix_to_rot6d(tool[..., :3, :3]))
    ref.sum().backward()  # differentiable through FK to the projection
    assert reg.proj[0].weight.grad is not None and float(reg.proj[0].weight.grad.abs().sum()) > 0


# ---------------------------------------------------------------- protocol file names


def test_eval_file_names_encode_steps_and_ik_seed(tmp_path):
    assert eval_file(tmp_path, "push_box", 100000, 50) == tmp_path / "eval_push_box_seed100000_n50.json"
    assert eval_file(tmp_path, "push_box", 7, 5, 2).name == "eval_push_box_seed7_n5_k2.json"
    assert eval_file(tmp_path, "push_box", 7, 5, None, "current").name == "eval_push_box_seed7_n5_ikcurrent.json"
    assert eval_file(str(tmp_path), "t", 1, 1, 10, "current").name == "eval_t_seed1_n1_k10_ikcurrent.json"
    assert eval_file(tmp_path, "t", 1, 1, max_decisions=40).name == "eval_t_seed1_n1_d40.json"
    assert eval_file(tmp_path, "t", 1, 1, max_decisions=25).name == "eval_t_seed1_n1.json"


# ---------------------------------------------------------------- damped-least-squares IK on a 6-DoF toy arm

TOY_ARM = """
<mujoco>
  <compiler angle="radian"/>
  <worldbody>
    <body name="b0">
      <joint name="j0" axis="0 0 1" range="-3 3"/>
      <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.03"/>
      <body name="b1" pos="0 0 0.3">
        <joint name="j1" axis="0 1 0" range="-2 2"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
        <body name="b2" pos="0.3 0 0">
          <joint name="j2" axis="0 1 0" range="-2.5 2.5"/>
          <geom type="capsule" fromto="0 0 0 0.25 0 0" size="0.03"/>
          <body name="b3" pos="0.25 0 0">
            <joint name="j3" axis="1 0 0" range="-3 3"/>
            <geom type="sphere" size="0.02"/>
            <body name="b4">
              <joint name="j4" axis="0 1 0" range="-1.5 1.5"/>
              <geom type="sphere" size="0.02"/>
              <body name="b5">
                <joint name="j5" axis="1 0 0" range="-3 3"/>
                <geom type="box" size="0.02 0.02 0.02" pos="0.05 0 0"/>
                <site name="tip" pos="0.1 0 0"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="module")
def toy_ik():
    from kstar.sim.ik import ArmIK

    model = mujoco.MjModel.from_xml_string(TOY_ARM)
    lo, hi = model.jnt_range[:, 0].copy(), model.jnt_range[:, 1].copy()
    return ArmIK(model, range(6), range(6), model.site("tip").id, lo, hi)


def test_ik_solves_reachable_poses_of_a_toy_arm_within_its_limits(toy_ik):
    rng = np.random.default_rng(0)
    qpos = np.zeros(6)
    for _ in range(5):
        truth = rng.uniform(toy_ik.lower * 0.6, toy_ik.upper * 0.6)
        pos, mat = toy_ik.site_pose(qpos, truth)
        r = toy_ik.solve(qpos, pos, mat, seeds=[truth + rng.normal(0, 0.2, 6)])
        assert r.success and r.pos_error < 1e-3 and r.rot_error < 1e-2
        got_pos, got_mat = toy_ik.site_pose(qpos, r.q)
        np.testing.assert_allclose(got_pos, pos, atol=1e-3)
        assert np.linalg.norm(rotation_error(mat, got_mat)) < 1e-2
        assert np.all(r.q >= toy_ik.lower) and np.all(r.q <= toy_ik.upper)
    # from 0.2 rad away the damped step converges in a few iterations, to well under the success bar
    truth = np.array([0.5, -0.4, 0.9, 0.3, 0.4, -0.2])
    pos, mat = toy_ik.site_pose(qpos, truth)
    quick = toy_ik.solve(qpos, pos, mat, seeds=[truth + 0.2], iterations=8)
    assert quick.pos_error < 1e-4 and quick.rot_error < 1e-3
    # a seed outside the limits starts clipped; an unreachable target returns the closest attempt, in limits
    r = toy_ik.solve(qpos, np.array([3.0, 0.0, 0.3]), np.eye(3), seeds=[toy_ik.upper + 1.0])
    assert not r.success and r.pos_error > 1.5
    assert np.all(r.q >= toy_ik.lower) and np.all(r.q <= toy_ik.upper)


def test_ik_tries_seeds_in_order_keeps_the_best_and_steps_at_most_03_rad(toy_ik):
    qpos, truth = np.zeros(6), np.array([0.4, -0.3, 0.8, 0.2, 0.5, -0.4])
    pos, mat = toy_ik.site_pose(qpos, truth)
    far, farther = truth + 0.5, truth - 1.0
    # no iterations: each seed is judged as it is; the first that is a solution wins
    np.testing.assert_allclose(toy_ik.solve(qpos, pos, mat, seeds=[far, truth], iterations=0).q, truth)
    np.testing.assert_allclose(toy_ik.solve(qpos, pos, mat, seeds=[truth, far], iterations=0).q, truth)
    best = toy_ik.solve(qpos, pos, mat, seeds=[farther, far], iterations=0)  # neither solves: the closer one
    np.testing.assert_allclose(best.q, np.clip(far, toy_ik.lower, toy_ik.upper))
    low = toy_ik.solve(qpos, pos, mat, seeds=[toy_ik.lower - 1.0], iterations=0)
    np.testing.assert_allclose(low.q, toy_ik.lower)  # clipped before any iteration
    p_far, m_far = toy_ik.site_pose(qpos, far)
    assert best.pos_error == pytest.approx(np.linalg.norm(p_far - pos))
    assert best.rot_error == pytest.approx(np.linalg.norm(rotation_error(mat, m_far)))
    one = toy_ik.solve(qpos, pos, mat, seeds=[np.zeros(6)], iterations=1)  # one step from far away
    assert np.max(np.abs(one.q)) <= 0.3 + 1e-9 and np.max(np.abs(one.q)) == pytest.approx(0.3)
    assert toy_ik.solve(qpos, pos, mat, seeds=[np.zeros(6)]).success  # 150 iterations get there


def test_ik_of_some_joints_reads_the_others_from_the_state(toy_ik):
    from kstar.sim.ik import ArmIK

    ik5 = ArmIK(toy_ik.model, range(1, 6), range(1, 6), toy_ik.site, toy_ik.lower[1:], toy_ik.upper[1:])
    q = np.array([0.7, -0.4, 0.9, 0.3, 0.4, -0.2])
    full_pos, full_mat = toy_ik.site_pose(np.zeros(6), q)
    state = np.array([0.7, 9.0, 9.0, 9.0, 9.0, 9.0])  # joint 0 from the state, the rest replaced
    pos, mat = ik5.site_pose(state, q[1:])
    np.testing.assert_allclose(pos, full_pos, atol=1e-12)
    np.testing.assert_allclose(mat, full_mat, atol=1e-12)
    r = ik5.solve(state, full_pos, full_mat, seeds=[q[1:] + 0.1])
    assert r.success and r.q.shape == (5,)


def test_the_config_is_five_parts_of_flat_fields_and_reads_old_keys(tmp_path):
    """Every part of a PolicyConfig holds at most 25 fields, each reachable by its flat name; a config.json of
    an earlier version (``inference_steps``, ``steps``, the retired ``workers``) loads under today's names,
    and ``--set`` takes the old names too. The keyframe recipe's defaults are the data spec's."""
    import dataclasses
    import json

    from kstar.data.spec import DataSpec
    from kstar.policy.config import GROUPS, PolicyConfig, field_defaults, parse_overrides

    cfg = preset("cpu", "dp-ee")
    assert all(len(dataclasses.fields(cls)) <= 25 for cls in GROUPS.values())
    assert sum(len(dataclasses.fields(cls)) for cls in GROUPS.values()) + 4 == len(field_defaults()) == 68
    assert (cfg.vit_layers, cfg.vision.vit_layers, cfg.denoising_steps, cfg.train_steps) == (4, 4, 10, 2000)
    assert (cfg.use_graph, cfg.graph.use_graph, cfg.action_head.head) == (False, False, "ddpm")
    old = {**cfg.to_dict(), "workers": 2}
    old["inference_steps"], old["steps"] = old.pop("denoising_steps"), old.pop("train_steps")
    (tmp_path / "config.json").write_text(json.dumps(old))
    back = PolicyConfig.load(tmp_path / "config.json")
    assert back == cfg and back.to_dict() == cfg.to_dict() and "inference_steps" not in back.to_dict()
    assert parse_overrides(["inference_steps=3", "steps=50", "vit_layers=2"]) == {
        "denoising_steps": 3, "train_steps": 50, "vit_layers": 2}  # fmt: skip
    assert cfg.replace(vit_layers=2).vit_layers == 2 and cfg.vit_layers == 4
    with pytest.raises(AttributeError, match="immutable"):
        cfg.lr = 1.0
    with pytest.raises(KStarError, match="unknown policy config keys: vit_layer"):
        cfg.replace(vit_layer=2)
    spec = DataSpec()
    assert (spec.keyframe_merge, spec.keyframe_samples, spec.keyframe_merge_start) == (
        cfg.keyframe_merge, cfg.keyframe_samples, cfg.keyframe_merge_start) == (0.01, True, True)  # fmt: skip
