"""The paper's own terms pinned to values, and what a reported figure is made of (issue 60's items 2-3)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from kstar.data.collect import collect
from kstar.data.dataset import KeyframeDataset
from kstar.data.dense import DenseJointDataset
from kstar.graph import SpatialTemporalGraph
from kstar.policy import preset
from kstar.policy.diffusion import make_schedulers
from kstar.policy.text import TextEncoder
from kstar.train import build_policy
from tiny import TINY


@pytest.fixture(scope="module")
def text():
    return TextEncoder()


def _batch(ds, n=8):
    return next(iter(torch.utils.data.DataLoader(ds, batch_size=n, shuffle=False)))


def _demo_store(task: str, lift_store, tmp_path):
    """The module's lift_ball store, or one demonstration of ``task`` collected for the test."""
    if task == "lift_ball":
        return lift_store
    out = tmp_path / task
    collect(task, 1, out, seed=0, cameras=())
    return out


def test_the_loss_is_lambda_l_ee_plus_one_minus_lambda_l_joint_computed_by_hand(store, panda_pair, text):
    """Paper Eq. 9 with L_EE the denoising MSE of the action and L_joint the MSE of the regularizer's
    normalised joints against the demonstrated ones; L_joint alone reaches the regularizer's projection."""
    for lam in (0.9, 0.3):
        torch.manual_seed(0)
        cfg = preset("lowdim", "kstar", **TINY, lam=lam)
        ds = KeyframeDataset(store, cfg.data_spec(), panda_pair)
        model = build_policy(cfg, ds, text.dim).eval()  # eval: no dropout, no state noise
        batch = _batch(ds)
        feats = text.encode(list(batch["instruction"]))
        torch.manual_seed(1)
        losses = model.loss(batch, feats)
        torch.manual_seed(1)  # the same noise and timesteps, drawn by hand
        cond, joints_norm, _ = model.condition(batch, feats)
        grip = batch["target_gripper"].unsqueeze(-1) * 2 - 1
        a0 = torch.cat([batch["target_pos"], batch["target_rot6d"], grip], dim=-1).flatten(1)
        noisy, t, target = model.head.training_pair(a0)
        l_ee = ((model.denoiser(noisy, t, cond) - a0) ** 2).mean()
        l_joint = ((joints_norm - batch["target_joints"]) ** 2).mean()
        assert torch.equal(target, a0)  # a_0 prediction (Sec. 3.4)
        torch.testing.assert_close(losses["loss_ee"], l_ee)
        torch.testing.assert_close(losses["loss_joint"], l_joint)
        torch.testing.assert_close(losses["loss"], lam * l_ee + (1 - lam) * l_joint)
        assert l_joint.item() > 1e-3 and abs(l_ee.item() - l_joint.item()) > 1e-4  # the weights matter
    model.zero_grad()
    losses["loss_joint"].backward()
    assert model.regularizer.proj[-1].weight.grad.abs().sum() > 0


def test_the_graph_is_undirected_and_each_time_step_informs_the_others(panda_pair):
    graph = SpatialTemporalGraph(panda_pair, history=3)
    edges = {tuple(e) for e in graph.edge_index.t().tolist()}
    assert edges == {(j, i) for i, j in edges}  # every edge in both directions
    j = panda_pair.n_joints
    # node t * J + k is joint k at time t; each joint is linked to itself at every other time step
    for k in (0, 7, 13):
        for t in range(3):
            for u in range(3):
                if t != u:
                    assert (t * j + k, u * j + k) in edges
    from kstar.graph import RobotGraphEncoder

    torch.manual_seed(0)
    enc = RobotGraphEncoder(graph, hidden=16, layers=2)
    hist = torch.tensor(panda_pair.start_joints, dtype=torch.float32).repeat(1, 3, 1)
    base = enc(hist)[0].reshape(3, j, -1)
    for changed in range(3):  # a change at any one time step reaches the features of the other two
        moved = hist.clone()
        moved[0, changed, 3] += 0.3
        out = enc(moved)[0].reshape(3, j, -1)
        for other in set(range(3)) - {changed}:
            assert (out[other] - base[other]).abs().max() > 1e-4, (changed, other)


def test_the_noise_schedule_is_the_squared_cosine_of_improved_ddpm():
    """alpha_bar(t) = f(t) / f(0), f(t) = cos((t / T + s) / (1 + s) * pi / 2)^2, s = 0.008, beta capped at
    0.999 (Nichol & Dhariwal 2021; diffusers' squaredcos_cap_v2), T = 100."""
    train, sample = make_schedulers(100)

    def f(t):
        return math.cos((t / 100 + 0.008) / 1.008 * math.pi / 2) ** 2

    betas = [min(1 - f(i + 1) / f(i), 0.999) for i in range(100)]
    abar = np.cumprod([1 - b for b in betas])
    for t in (0, 10, 50, 90, 99):
        assert train.alphas_cumprod[t].item() == pytest.approx(abar[t], rel=1e-4)  # float32 products
        assert sample.alphas_cumprod[t].item() == pytest.approx(abar[t], rel=1e-4)
    assert abar[0] == pytest.approx(0.999369, abs=1e-6) and abar[99] < 1e-4


@pytest.mark.parametrize("policy", ["kstar", "dp-ee", "dp-j"])
def test_sampling_calls_the_denoiser_exactly_k_times(store, panda_pair, text, policy):
    for k in (1, 3, 7):
        torch.manual_seed(0)
        cfg = preset("lowdim", policy, **TINY, denoising_steps=k)
        if policy == "dp-j":
            ds = DenseJointDataset(store, cfg.data_spec(), panda_pair)
        else:
            ds = KeyframeDataset(store, cfg.data_spec(), panda_pair)
        model = build_policy(cfg, ds, text.dim).eval()
        batch = _batch(ds, 2)
        calls: list[int] = []
        handle = model.denoiser.register_forward_hook(lambda *_, calls=calls: calls.append(1))
        model.predict_action(batch, text.encode(list(batch["instruction"])))
        handle.remove()
        assert len(calls) == k, (policy, k, len(calls))


def test_evaluation_runs_consecutive_seeds_on_different_scenes():
    from kstar.sim.tasks import make_env

    env = make_env("handover_item_easy", seed=150000, image_size=32)
    try:
        poses = []
        for s in range(150000, 150004):
            env.reset(s)
            poses.append(env.object_poses()["item"].copy())
        env.reset(150001)
        again = env.object_poses()["item"].copy()
    finally:
        env.close()
    np.testing.assert_array_equal(again, poses[1])  # a seed is its scene
    assert min(np.linalg.norm(a[:3] - b[:3]) for i, a in enumerate(poses) for b in poses[i + 1 :]) > 1e-3


def test_a_success_once_reached_stays_reached():
    """lift_ball: the ball raised 20 cm by hand (it falls about 1 cm in a
    control step) is a success at the next control step; put back down, the
    task's success() is false again but the episode's succeeded stays true (as RLBench2 ends the episode)."""
    from kstar.sim.tasks import make_env

    env = make_env("lift_ball", seed=150000, image_size=32)
    try:
        q, grip = env.joint_positions(), np.ones(2, dtype=bool)
        env.step_joints(q, grip)
        assert not env.succeeded and not env.success()
        rest = env.object_poses()["ball"][:3].copy()
        env.set_free_pose(env.ball, rest + np.array([0, 0, 0.2]))
        info = env.step_joints(q, grip)
        assert info.success and env.succeeded
        env.set_free_pose(env.ball, rest)
        info = env.step_joints(q, grip)
        assert not env.success() and info.success and env.succeeded
        env.reset(150001)
        assert not env.succeeded  # a new episode starts unsolved
    finally:
        env.close()


class OracleAgent:
    """The demonstration's next keyframe as the action: what a perfect keyframe policy would answer."""

    action_space = "keyframe_pose"

    def __init__(self, episode, env, swap_arms: bool = False):
        self.ep, self.env, self.i, self.swap = episode, env, 0, swap_arms
        self.targets: list[np.ndarray] = []
        self.reached: list[np.ndarray] = []  # each arm's tool pose when asked: where the last decision ended

    def reset(self, instruction, seed):
        self.i = 0

    def decision_budget(self, max_decisions):
        return max_decisions

    def select_action(self, obs):
        self.reached.append(np.asarray(obs.state["tool_poses"]).copy())
        keyframes = self.ep.keyframes
        k = int(keyframes[min(self.i, len(keyframes) - 1)])
        self.i += 1
        tool = self.ep.steps["commanded_tool_poses"][k].astype(np.float32)  # [2, 7] position + wxyz
        grip = self.ep.steps["gripper_open"][k].astype(bool)
        if self.swap:
            tool, grip = tool[::-1].copy(), grip[::-1].copy()
        self.targets.append(tool)
        return {"pos": tool[:, :3], "quat": tool[:, 3:], "gripper_open": grip, "joints": None}


@pytest.mark.parametrize("task", ["lift_ball", "aloha_transfer_cube"])
def test_the_demonstrations_next_keyframes_through_the_rollout_redo_the_demonstration(store, task, tmp_path):
    """An oracle that answers each decision with the demonstration's next keyframe (per arm: position,
    quaternion wxyz, gripper) solves the scene through the real rollout and IK, and the first decision in
    free space leaves each arm's tool at its own target (later ones press on objects, where the measured
    pose stops short); the same oracle with the arms swapped fails. Panda pair (7 joints an arm), ALOHA (6)."""
    from kstar.data.store import EpisodeStore
    from kstar.rollout import rollout
    from kstar.sim.tasks import make_env

    store = _demo_store(task, store, tmp_path)
    st = EpisodeStore.open(store)
    ep = st.read(st.episode_names()[0], cameras=False)
    env = make_env(task, seed=ep.seed, image_size=32)
    try:
        oracle = OracleAgent(ep, env)
        ev = rollout(oracle, env, ep.seed, ik_seed="current")
        assert ev.success and ev.ik_failures == 0 and ev.decisions <= len(ep.keyframes)
        # the first decision that moves the tools (the approach, in free space; the demo's first keyframe is
        # the arms settling 1 mm from the start) ends with each arm's tool at its own target
        start = oracle.reached[0]
        j = next(
            i for i, t in enumerate(oracle.targets) if np.linalg.norm(t[:, :3] - start[:, :3], axis=1).min() > 0.05
        )
        target, reached = oracle.targets[j], oracle.reached[j + 1]
        for arm in range(2):
            assert np.linalg.norm(reached[arm, :3] - target[arm, :3]) < 0.01, arm
            assert abs(np.dot(reached[arm, 3:], target[arm, 3:])) > np.cos(0.05 / 2), arm  # within 0.05 rad
        swapped = OracleAgent(ep, env, swap_arms=True)
        ev = rollout(swapped, env, ep.seed, ik_seed="current")
        assert not ev.success
    finally:
        env.close()


def _quat_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (rad) between unit quaternions ``[..., 4]`` (either sign)."""
    return 2 * np.arccos(np.clip(np.abs((a * b).sum(-1)), 0, 1))


@pytest.mark.parametrize("task", ["lift_ball", "aloha_transfer_cube"])
def test_a_policy_overfit_on_one_demo_predicts_its_next_keyframes_in_world_coordinates(store, task, tmp_path):
    """KStar trained on one demonstration (lowdim, tiny, 600 steps) predicts, at each of its decision states,
    the demonstration's next keyframe in world coordinates per arm and field: the commanded tool position
    (within 4 cm), orientation (0.15 rad) and gripper (exact), and its regularizer the commanded joints
    (0.1 rad); the first prediction executed through the rollout leaves each arm's tool at it (1 cm).
    Measured here, largest over the decisions: Panda pair 7 mm, 0.014 rad, joints 0.001 rad; ALOHA (15
    keyframes) 33 mm, 0.036 rad, 0.043 rad. Swapped arms, normalised positions or the other quaternion
    convention are off by tenths of a metre or a radian."""
    from kstar.data.store import EpisodeStore
    from kstar.policy import load_policy
    from kstar.policy.agent import KeyframeAgent
    from kstar.rollout import rollout
    from kstar.sim.tasks import make_env
    from kstar.train import train

    store = _demo_store(task, store, tmp_path)
    from kstar.sim.tasks import task_robot

    cfg = preset("lowdim", "kstar", **{**TINY, "warmup_steps": 20, "batch_size": 8, "ema_decay": 0.99},
                 robot=task_robot(task))  # fmt: skip
    train(cfg, store, tmp_path / "run", steps=600, progress=False, threads=1, episodes=[0])
    policy = load_policy(tmp_path / "run")
    st = EpisodeStore.open(store)
    ep = st.read(st.episode_names()[0], cameras=False)
    ds = KeyframeDataset(store, policy.config.data_spec(), policy.robot, normalizer=policy.normalizer, episodes=[0])
    batch = _batch(ds, n=len(ds))
    feats = policy.text.encode(list(batch["instruction"]))
    pred = policy.model.predict_action(batch, feats, generator=torch.Generator().manual_seed(0))
    keyframes = ds.episodes[0].keyframes  # as the recipe merges them (the demo's step-2 settle stop dropped)
    nxt = [int(next(k for k in keyframes if k > s)) for s in batch["step"].tolist()]
    want = ep.steps["commanded_tool_poses"][nxt]  # [N, 2, 7] world frame, wxyz
    pos, quat = pred["pos"][:, 0].numpy(), pred["quat"][:, 0].numpy()  # the next keyframe: [N, 2, 3], [N, 2, 4]
    for arm in range(2):
        assert np.abs(pos[:, arm] - want[:, arm, :3]).max() < 0.04, arm
        assert _quat_angle(quat[:, arm], want[:, arm, 3:]).max() < 0.15, arm
        assert np.array_equal(pred["gripper_open"][:, 0, arm].numpy(), ep.steps["gripper_open"][nxt][:, arm]), arm
    assert np.abs(pred["joints"][:, 0].numpy() - ep.steps["commanded_joints"][nxt]).max() < 0.1

    env = make_env(task, seed=ep.seed, image_size=32)
    try:  # the first decision in closed loop, executed: each arm's tool ends where the policy put it
        agent = KeyframeAgent(policy)
        first = {}
        select = agent.select_action

        def record(obs):
            first["action"] = select(obs)
            return first["action"]

        agent.select_action = record
        rollout(agent, env, ep.seed, ik_seed="current", max_decisions=1)
        reached = env.tool_poses()
        target = first["action"]
        for arm in range(2):
            assert np.linalg.norm(reached[arm, :3] - target["pos"][arm]) < 0.01, arm
    finally:
        env.close()


def test_the_instruction_conditions_the_policy(store, panda_pair, text):
    """FiLM (paper Sec. 3.3): the same state under two instructions gives two conditions C, and the same
    instruction the same C."""
    cfg = preset("lowdim", "kstar", **TINY)
    ds = KeyframeDataset(store, cfg.data_spec(), panda_pair)
    model = build_policy(cfg, ds, text.dim).eval()
    batch = _batch(ds, n=4)
    a, b = text.encode(["lift the ball"] * 4), text.encode(["push the box to the red area"] * 4)
    with torch.no_grad():
        ca, cb, ca2 = model.condition(batch, a)[0], model.condition(batch, b)[0], model.condition(batch, a)[0]
    assert torch.equal(ca, ca2)
    assert (ca - cb).abs().max() > 1e-3


def test_the_exported_weights_are_the_ema_not_the_raw_weights(store, tmp_path):
    """The run's exported policy (top level and checkpoint) is the EMA of the step it names, which differs
    from the raw weights of that step (the train state keeps both)."""
    import json

    from safetensors.torch import load_file

    from kstar.train import train

    run = tmp_path / "run"
    cfg = preset("lowdim", "kstar", **{**TINY, "checkpoint_every": 20, "ema_decay": 0.9})
    train(cfg, store, run, steps=20, progress=False, threads=1)
    trainer = json.loads((run / "train_state" / "trainer.json").read_text())
    assert trainer["step"] == json.loads((run / "run.json").read_text())["step"] == 20
    exported = load_file(str(run / "model.safetensors"))
    ema, raw = (
        load_file(str(run / "train_state" / "ema.safetensors")),
        load_file(str(run / "train_state" / "model.safetensors")),
    )
    step = load_file(str(run / "checkpoints" / "step_0000020" / "model.safetensors"))
    assert exported.keys() == ema.keys() == step.keys()
    assert all(torch.equal(exported[k], ema[k]) and torch.equal(step[k], ema[k]) for k in ema)
    assert any(not torch.equal(ema[k], raw[k]) for k in ema if ema[k].is_floating_point())


class FixedVerdicts:
    """A validator whose verdicts are given (step -> success rate) in place of rollouts, with the real
    Validator's choice of the best record: the export logic under test is the real Checkpointer's."""

    def __init__(self, rates: dict[int, float]):
        from kstar.evaluate import Validator

        self.rates, self.records, self._best = rates, [], Validator.best

    def __call__(self, step, export):
        record = {"step": step, "success_rate": self.rates[step], "decisions_per_episode": 10.0, "episodes": 1}
        self.records.append(record)
        return record

    def best(self):
        return self._best(self)


def test_a_best_step_before_the_last_is_the_exported_one(store, tmp_path):
    """Validation that prefers step 10 to step 20 leaves step 10's weights at the run's top level and run.json
    naming step 10, though step 20 came later."""
    import json
    from types import SimpleNamespace

    from safetensors.torch import load_file

    from kstar.policy.checkpoint import load_export
    from kstar.robots import load_robot
    from kstar.train import Checkpointer, RunLog

    cfg = preset("lowdim", "kstar", **TINY)
    ds = KeyframeDataset(store, cfg.data_spec(), load_robot("panda_pair"))
    out = tmp_path / "run"
    out.mkdir()
    optim = SimpleNamespace(ema=build_policy(cfg, ds, TextEncoder().dim))  # what the Checkpointer exports
    checkpoint = Checkpointer(out, cfg, ds.normalizer, {"tasks": ["lift_ball"]}, FixedVerdicts({10: 1.0, 20: 0.0}),
                              RunLog(out, enabled=False), say=lambda _: None)  # fmt: skip
    checkpoint(10, optim)
    with torch.no_grad():
        for p in optim.ema.parameters():
            p.add_(1.0)  # step 20's weights differ from step 10's
    checkpoint(20, optim)
    folders = (out, out / "checkpoints/step_0000010", out / "checkpoints/step_0000020")
    top, s10, s20 = (load_file(str(p / "model.safetensors")) for p in folders)
    assert all(torch.equal(top[k], s10[k]) for k in top) and any(not torch.equal(top[k], s20[k]) for k in top)
    assert json.loads((out / "run.json").read_text())["step"] == 10 == load_export(out)[3]["step"]


def test_an_unstable_episode_is_no_success_even_after_reaching_it():
    """An episode whose simulation became unstable (it ends with a reason) does not count as a success, though
    success was reached before."""
    import time

    from kstar.protocol import EpisodeEval
    from kstar.rollout import finish_episode
    from kstar.sim.tasks import make_env

    env = make_env("lift_ball", seed=150000, image_size=32)
    try:
        q, grip = env.joint_positions(), np.ones(2, dtype=bool)
        env.step_joints(q, grip)
        env.set_free_pose(env.ball, env.object_poses()["ball"][:3] + np.array([0, 0, 0.2]))
        env.step_joints(q, grip)
        assert env.succeeded
        ok = finish_episode(EpisodeEval(150000, decisions=1), env, 0.0, time.perf_counter())
        assert ok.success
        bad = EpisodeEval(150000, decisions=1)
        bad.reason = "simulation unstable: NaN in qacc"
        assert not finish_episode(bad, env, 0.0, time.perf_counter()).success
    finally:
        env.close()


def test_altered_step_values_are_refused_on_read(store, tmp_path):
    """A step array rewritten with other values (valid zarr, every chunk present: the cheap check passes)
    is refused when the episode is read, by its digest."""
    import shutil

    import zarr

    from kstar.data.store import EpisodeStore
    from kstar.exceptions import DatasetError

    copy = tmp_path / "copy"
    shutil.copytree(store, copy)
    st = EpisodeStore.open(copy)
    name = st.episode_names()[0]
    arr = zarr.open_array(str(copy / "episodes" / name / "joint_positions"), mode="r+")
    values = arr[:]
    values[5, 3] += 0.01
    arr[:] = values
    st.verify(name)  # chunks and lengths are fine
    with pytest.raises(DatasetError, match=f"episode {name} array 'joint_positions' does not match its digest"):
        st.read(name)


@pytest.mark.parametrize("task", ["lift_ball", "aloha_transfer_cube"])
def test_dpj_overfit_on_one_demo_predicts_its_joint_trajectory_and_executes_it_in_order(store, task, tmp_path):
    """DP-J trained on one demonstration (lowdim, tiny, 800 steps) predicts from its states the commanded
    joints of the next 16 steps (mean error under 0.12 rad over every 20th step; measured 0.077 Panda pair,
    0.040 ALOHA) and the gripper commands (over 95% of them; measured 100% and 99%, flipped would be about
    0%), and its rollout executes the first decision's rows 0..7, in order, as the joint targets."""
    from kstar.data.store import EpisodeStore
    from kstar.policy import load_policy
    from kstar.policy.dp_joint import JointChunkAgent, dense_observation
    from kstar.rollout import rollout
    from kstar.sim.tasks import make_env, task_robot
    from kstar.train import train

    store = _demo_store(task, store, tmp_path)
    cfg = preset("lowdim", "dp-j", **{**TINY, "warmup_steps": 20, "batch_size": 16, "ema_decay": 0.99},
                 robot=task_robot(task))  # fmt: skip
    train(cfg, store, tmp_path / "run", steps=800, progress=False, threads=1, episodes=[0])
    policy = load_policy(tmp_path / "run")
    st = EpisodeStore.open(store)
    ep = st.read(st.episode_names()[0], cameras=False)
    ds = DenseJointDataset(store, policy.config.data_spec(), policy.robot, normalizer=policy.normalizer, episodes=[0])
    picks = list(range(0, len(ds), 20))
    batch = _batch(torch.utils.data.Subset(ds, picks), n=len(picks))
    feats = policy.text.encode(list(batch["instruction"]))
    pred = policy.model.predict_action(batch, feats, generator=torch.Generator().manual_seed(0))
    steps = batch["step"].numpy()
    act = np.minimum(steps[:, None] + np.arange(1, 17)[None], ep.length - 1)  # [N, 16]
    err = np.abs(pred["joints"].numpy() - ep.steps["commanded_joints"][act])
    agree = (pred["gripper_open"].numpy() == ep.steps["gripper_command"][act]).mean()
    assert err.mean() < 0.12
    assert agree > 0.95

    env = make_env(task, seed=ep.seed, image_size=32)
    try:
        env.reset(ep.seed)
        first = policy.model.predict_action(
            dense_observation(policy, env.observation(), []), policy.text.encode([env.instruction]),
            generator=torch.Generator().manual_seed(ep.seed),
        )["joints"][0].double().numpy()  # fmt: skip

        class Targets:
            executed: list = []

            def capture(self, info):
                self.executed.append(env.q_target.copy())

        targets = Targets()
        rollout(JointChunkAgent(policy), env, ep.seed, recorder=targets)
        n = policy.config.action_horizon
        assert np.allclose(np.stack(targets.executed[:n]), first[:n], atol=1e-6)
    finally:
        env.close()


def test_the_closed_loop_observation_is_the_training_sample_at_the_same_state(store, panda_pair):
    """At every decision state of a demonstration, the rollout's observation built from the joints of the
    previous decisions (oldest first, as the rollout keeps them) equals the training sample's: the same
    state vector and the same joint history, in the same order."""
    from kstar.data.store import EpisodeStore
    from kstar.policy.agent import snapshot_observation

    cfg = preset("lowdim", "kstar", **TINY)
    ds = KeyframeDataset(store, cfg.data_spec(), panda_pair, episodes=[0])
    ep = EpisodeStore.open(store).read(EpisodeStore.open(store).episode_names()[0], cameras=False)
    steps = [int(ds.index[i][1]) for i in range(len(ds))]  # the decision states: step 0 and the keyframes
    assert steps == sorted(steps) and len(steps) >= 3
    for i, step in enumerate(steps):
        snap = {k: ep.steps[k][step] for k in ("joint_positions", "gripper_open", "tool_poses", "object_state")}
        history = [ep.steps["joint_positions"][s] for s in steps[:i]]
        obs = snapshot_observation(cfg, snap, None, history)
        sample = ds[i]
        assert torch.equal(obs["joint_history"][0], torch.as_tensor(sample["joint_history"])), step
        assert torch.allclose(obs["state"][0], torch.as_tensor(sample["state"])), step
