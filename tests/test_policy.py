"""The policy, its training loop, checkpoints and closed-loop evaluation."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

import kstar.train
from kstar.data.dataset import KeyframeDataset
from kstar.data.store import EpisodeStore
from kstar.exceptions import CheckpointError, DatasetError, KStarError
from kstar.policy import load_policy, preset
from kstar.policy.text import TextEncoder
from kstar.train import TrainingDiverged, build_policy, train
from tiny import TINY


@pytest.fixture(scope="module")
def text():
    return TextEncoder()


def _batch(ds, n=16):
    loader = torch.utils.data.DataLoader(ds, batch_size=n, shuffle=False)
    return next(iter(loader))


def test_tiny_kstar_overfits_a_tiny_dataset(store, tmp_path):
    losses = []
    cfg = preset("lowdim", "kstar", **TINY)
    train(cfg, store, tmp_path / "run", steps=400, on_step=lambda s, m: losses.append(m["loss"]), progress=False)
    first, last = np.mean(losses[:10]), np.mean(losses[-20:])
    assert last < first / 10, f"loss {first:.4f} -> {last:.4f}"


@pytest.mark.parametrize("policy", ["kstar", "dp-j"])
def test_flow_head_overfits_samples_finite_actions_and_round_trips(store, tmp_path, text, policy):
    losses = []
    cfg = preset("lowdim", policy, **{**TINY, "head": "flow"})
    run = tmp_path / "flow"
    train(cfg, store, run, steps=300, on_step=lambda s, m: losses.append(m["loss"]), progress=False)
    first, last = np.mean(losses[:10]), np.mean(losses[-20:])
    assert last < first / 10, f"loss {first:.4f} -> {last:.4f}"
    policy_ = load_policy(run)
    assert policy_.config.head == "flow" and json.loads((run / "config.json").read_text())["head"] == "flow"
    from kstar.policy import make_dataset

    ds = make_dataset(policy_.config, store, policy_.robot, normalizer=policy_.normalizer)
    batch = _batch(ds, 4)
    feats = text.encode(list(batch["instruction"]))
    key = "pos" if policy == "kstar" else "joints"
    for steps in (1, 10):
        out = policy_.model.predict_action(batch, feats, steps=steps, generator=torch.Generator().manual_seed(0))
        assert torch.isfinite(out[key]).all()
    again = load_policy(run).model.predict_action(batch, feats, steps=10, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(again[key], out[key])
    with pytest.raises(KStarError, match="unknown head 'gan'"):
        build_policy(preset("lowdim", "kstar", **{**TINY, "head": "gan"}), ds, text.dim)


def test_distilled_student_reproduces_its_teacher_in_one_step(store, tmp_path, text):
    """kstar distill: the student's 1-step sample from noise z lands where the teacher's 10 steps take z."""
    from kstar.policy import make_dataset
    from kstar.policy.distill import student_config, teacher_data

    teacher_run, student_run = tmp_path / "teacher", tmp_path / "student"
    train(preset("lowdim", "kstar", **TINY), store, teacher_run, steps=50, progress=False)
    config = student_config(teacher_run, student_steps=1, teacher_steps=10, train_steps=120, lr=1e-3, warmup_steps=10)
    data, episodes = teacher_data(teacher_run)
    losses = []
    record = lambda s, m: losses.append(m["loss_ee"])  # noqa: E731
    train(config, data, student_run, episodes=episodes, progress=False, on_step=record)
    saved = json.loads((student_run / "config.json").read_text())
    assert saved["denoising_steps"] == 1 and saved["distill_teacher_steps"] == 10
    assert saved["distill_teacher"] == str(teacher_run.resolve())
    assert (student_run / "stats.json").read_text() == (teacher_run / "stats.json").read_text()
    assert np.mean(losses[-20:]) < np.mean(losses[:10])
    teacher, student = load_policy(teacher_run), load_policy(student_run)
    ds = make_dataset(teacher.config, store, teacher.robot, normalizer=teacher.normalizer)
    batch = _batch(ds, 16)
    feats = text.encode(list(batch["instruction"]))
    b = len(batch["instruction"])  # up to 16 (the tiny store has fewer keyframe samples)
    z = torch.randn(b, teacher.model.action_dim, generator=torch.Generator().manual_seed(1))
    target = teacher.model.sample_action(batch, feats, steps=10, noise=z)[0].clamp(-1, 1)
    before = (teacher.model.sample_action(batch, feats, steps=1, noise=z)[0].clamp(-1, 1) - target).pow(2).mean()
    after = (student.model.sample_action(batch, feats, noise=z)[0].clamp(-1, 1) - target).pow(2).mean()
    assert after < before / 2, f"1-step gap to the teacher {before:.5f} -> {after:.5f}"
    with pytest.raises(KStarError, match="fewer than the teacher's"):
        student_config(teacher_run, student_steps=10, teacher_steps=10)
    (tmp_path / "dpj").mkdir()
    preset("lowdim", "dp-j").save(tmp_path / "dpj" / "config.json")
    with pytest.raises(KStarError, match="distillation is for the keyframe policies"):
        student_config(tmp_path / "dpj")
    with pytest.raises(CheckpointError, match="not a trained run"):
        student_config(tmp_path / "nothing")


def test_ee_loss_reaches_the_projection_through_fk(store, panda_pair, text):
    torch.manual_seed(0)
    cfg = preset("lowdim", "kstar", **TINY)
    ds = KeyframeDataset(store, cfg.data_spec(), panda_pair)
    model = build_policy(cfg, ds, text.dim)
    batch = _batch(ds)
    feats = text.encode(list(batch["instruction"]))
    model.loss(batch, feats)["loss_ee"].backward()
    grad = model.regularizer.proj[0].weight.grad
    assert grad is not None and grad.abs().sum() > 0  # L_EE alone: only the path through H_R = DFK(joints)
    ablated = build_policy(preset("lowdim", "dp-ee", **TINY), ds, text.dim)
    assert not hasattr(ablated, "regularizer") and not hasattr(ablated, "graph")
    st_only = build_policy(preset("lowdim", "st-only", **TINY), ds, text.dim)
    assert hasattr(st_only, "graph") and not hasattr(st_only, "regularizer")


def test_state_noise_perturbs_the_condition_in_training_only(store, panda_pair, text):
    ds = KeyframeDataset(store, preset("lowdim", "kstar", **TINY).data_spec(), panda_pair)
    batch = _batch(ds, 8)
    feats = text.encode(list(batch["instruction"]))
    for policy in ("kstar", "dp-ee"):
        model = build_policy(preset("lowdim", policy, **TINY, state_noise=0.1), ds, text.dim)
        model.eval()
        clean = model.condition(batch, feats)[0]
        torch.testing.assert_close(model.condition(batch, feats)[0], clean)  # evaluation: no noise
        model.train()
        noisy = model.condition(batch, feats)[0]
        assert (noisy - clean).abs().max() > 1e-3
        quiet = build_policy(preset("lowdim", policy, **TINY), ds, text.dim)
        quiet.load_state_dict(model.state_dict())  # the same weights, state_noise 0: training is clean
        quiet.train()
        torch.testing.assert_close(quiet.condition(batch, feats)[0], clean)
    from kstar.data.observation import state_noise

    torch.manual_seed(0)
    big = {"state": torch.zeros(4000, 3), "joint_history": torch.zeros(4000, 3, 2), "target_pos": torch.ones(2)}
    out = state_noise(big, 0.1, torch.tensor([1.0, 0.5]))
    assert abs(out["state"].std().item() - 0.1) < 0.005
    np.testing.assert_allclose(out["joint_history"].std(dim=(0, 1)).numpy(), [0.1, 0.05], rtol=0.05)
    assert out["target_pos"] is big["target_pos"]  # targets stay clean


def test_checkpoint_round_trip_and_exact_resume(store, tmp_path, text):
    cfg = preset("lowdim", "kstar", **{**TINY, "checkpoint_every": 5})
    train(cfg, store, tmp_path / "a", steps=10, progress=False)

    def interrupt(step, _metrics):  # killed after the checkpoint of step 5, in the middle of step 7
        if step == 7:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(cfg, store, tmp_path / "b", steps=10, on_step=interrupt, progress=False)
    seen: list[int] = []
    report = train(
        cfg, store, tmp_path / "b", steps=10, resume=True, progress=False, on_step=lambda s, m: seen.append(s)
    )
    # the resumed run starts after the last checkpoint, not from scratch (which would reach the same weights)
    assert report.resumed_from == 5 and seen == [6, 7, 8, 9, 10]
    pa, pb = load_policy(tmp_path / "a"), load_policy(tmp_path / "b")
    for (na, wa), (nb, wb) in zip(pa.model.state_dict().items(), pb.model.state_dict().items(), strict=True):
        assert na == nb
        torch.testing.assert_close(wa, wb, msg=f"resumed weights differ at {na}")
    ds = KeyframeDataset(store, pa.config.data_spec(), pa.robot, normalizer=pa.normalizer)
    batch = _batch(ds, 4)
    feats = text.encode(list(batch["instruction"]))
    again = load_policy(tmp_path / "a")
    out1 = pa.model.predict_action(batch, feats, generator=torch.Generator().manual_seed(1))
    out2 = again.model.predict_action(batch, feats, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(out1["pos"], out2["pos"])
    assert out1["pos"].shape == (4, 2, 2, 3) and out1["quat"].shape == (4, 2, 2, 4)
    assert out1["joints"].shape == (4, 2, 14) and out1["gripper_open"].dtype == torch.bool
    assert not list((tmp_path / "a").glob("*.pt")) and not list((tmp_path / "a").glob("*.pkl"))


def test_interrupted_run_loses_only_the_steps_since_its_last_state_and_logs_each_step_once(
    store, tmp_path, monkeypatch
):
    monkeypatch.setattr(kstar.train, "LOG_EVERY", 1)
    cfg = preset("lowdim", "kstar", **{**TINY, "checkpoint_every": 6})
    train(cfg, store, tmp_path / "a", steps=8, progress=False, state_every=2)

    def interrupt(step, _metrics):  # killed in step 5: the state of step 4 is saved, no checkpoint is
        if step == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(cfg, store, tmp_path / "b", steps=8, on_step=interrupt, progress=False, state_every=2)
    assert not (tmp_path / "b" / "checkpoints").exists()
    report = train(cfg, store, tmp_path / "b", steps=8, resume=True, progress=False, state_every=2)
    assert report.resumed_from == 4
    logged = [json.loads(line)["step"] for line in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()]
    assert logged == list(range(1, 9))  # step 5, logged before the interruption, is not logged twice
    pa, pb = load_policy(tmp_path / "a"), load_policy(tmp_path / "b")
    for (na, wa), (_, wb) in zip(pa.model.state_dict().items(), pb.model.state_dict().items(), strict=True):
        torch.testing.assert_close(wa, wb, msg=f"resumed weights differ at {na}")
    with pytest.raises(KStarError, match="state_every"):
        train(cfg, store, tmp_path / "c", steps=2, progress=False, state_every=0)


def test_data_of_another_task_and_missing_statistics(store, tmp_path):
    cfg = preset("lowdim", "kstar", tasks=("push_box",), **TINY)
    with pytest.raises(DatasetError, match="push_box"):
        train(cfg, store, tmp_path / "x", steps=2, progress=False)
    run = tmp_path / "ok"
    train(preset("lowdim", "kstar", **TINY), store, run, steps=2, progress=False)
    (run / "stats.json").unlink()
    with pytest.raises(CheckpointError, match="lacks stats.json"):
        load_policy(run)


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(store, tmp_path):
    run = tmp_path / "nan"
    cfg = preset("lowdim", "kstar", **{**TINY, "checkpoint_every": 2})

    def corrupt(step, _metrics):  # a weight turns NaN after step 3, as a bad update would leave it
        if step == 3:
            with torch.no_grad():
                next(p for p in model_params[0]).fill_(float("nan"))

    model_params = []
    import kstar.train as train_module

    original = train_module.build_policy

    def capture(*args, **kwargs):
        model = original(*args, **kwargs)
        model_params.append(list(model.parameters()))
        return model

    train_module.build_policy = capture
    try:
        with pytest.raises(TrainingDiverged, match="last good checkpoint"):
            train(cfg, store, run, steps=10, on_step=corrupt, progress=False)
    finally:
        train_module.build_policy = original
    policy = load_policy(run)
    assert json.loads((run / "run.json").read_text())["step"] == 2
    assert all(torch.isfinite(p).all() for p in policy.model.parameters())


def test_dense_dataset_serves_the_commanded_joint_trajectory(store, panda_pair):
    from kstar.data.dense import DenseJointDataset
    from kstar.policy import make_dataset

    cfg = preset("lowdim", "dp-j")
    ds = make_dataset(cfg, store, panda_pair)
    assert isinstance(ds, DenseJointDataset)
    ep = EpisodeStore.open(store).read(EpisodeStore.open(store).episode_names()[0], cameras=False)
    assert len([i for i in ds.index if i[0] == 0]) == ep.length - 1  # every step but the last
    for step in (0, 5, ep.length - 3):
        sample = ds[[i for i, (e, s) in enumerate(ds.index) if e == 0 and s == step][0]]
        assert sample["state_history"].shape == (2, len(ds.normalizer.state_mean))
        assert sample["target_joints"].shape == (16, 14) and sample["target_gripper"].shape == (16, 2)
        want = [min(step + k, ep.length - 1) for k in range(1, 17)]
        joints = ds.normalizer.unjoints(sample["target_joints"]).numpy()
        np.testing.assert_allclose(joints, ep.steps["commanded_joints"][want], atol=1e-5)
        np.testing.assert_array_equal(sample["target_gripper"].numpy(), ep.steps["gripper_command"][want])
    first = ds[0]["state_history"]
    torch.testing.assert_close(first[0], first[1])  # start-padded with step 0


def test_tiny_dp_j_overfits_and_round_trips(store, tmp_path, text):
    losses = []
    cfg = preset("lowdim", "dp-j", **TINY)
    run = tmp_path / "dpj"
    train(cfg, store, run, steps=300, on_step=lambda s, m: losses.append(m["loss"]), progress=False)
    first, last = np.mean(losses[:10]), np.mean(losses[-20:])
    assert last < first / 10, f"loss {first:.4f} -> {last:.4f}"
    policy = load_policy(run)
    from kstar.policy import make_dataset

    ds = make_dataset(policy.config, store, policy.robot, normalizer=policy.normalizer)
    batch = _batch(ds, 4)
    feats = text.encode(list(batch["instruction"]))
    a = policy.model.predict_action(batch, feats, generator=torch.Generator().manual_seed(0))
    b = load_policy(run).model.predict_action(batch, feats, generator=torch.Generator().manual_seed(0))
    assert a["joints"].shape == (4, 16, 14) and a["gripper_open"].shape == (4, 16, 2)
    torch.testing.assert_close(a["joints"], b["joints"])
    lo, hi = torch.as_tensor(policy.robot.lower), torch.as_tensor(policy.robot.upper)
    assert bool(((a["joints"] >= lo.float() - 1e-5) & (a["joints"] <= hi.float() + 1e-5)).all())


def test_dp_j_evaluates_in_receding_horizon(store, tmp_path):
    from kstar.evaluate import evaluate
    from kstar.policy.dp_joint import dense_budget

    run = tmp_path / "dpj_eval"
    train(preset("lowdim", "dp-j", **TINY), store, run, steps=20, progress=False)
    summary = evaluate(run, "lift_ball", episodes=1)
    policy = load_policy(run)
    ep = summary["per_episode"][0]
    assert summary["policy"] == "dp-j" and summary["ik_failure_rate"] == 0.0
    assert dense_budget(policy) * policy.config.action_horizon >= 1.5 * policy.info["max_demo_steps"]
    assert not ep["success"] and ep["decisions"] == dense_budget(policy)  # 20 steps of training: no success

    class StepCounter:  # counts the control steps the episode executes
        steps = 0

        def capture(self, info) -> None:
            self.steps += 1

    from kstar.evaluate import run_policy_episode
    from kstar.sim.tasks import make_env

    counter, env = StepCounter(), make_env("lift_ball")
    try:
        result = run_policy_episode(policy, env, 100_000, recorder=counter)
    finally:
        env.close()
    # receding horizon: each decision executes action_horizon (8) control steps of its 16 predicted
    assert result.decisions == ep["decisions"] and counter.steps == result.decisions * policy.config.action_horizon


def test_validator_prefers_success_then_fewer_decisions_then_the_later_step(tmp_path):
    from kstar.evaluate import Validator

    def rec(step, success, decisions):
        return json.dumps({"step": step, "success_rate": success, "decisions_per_episode": decisions, "episodes": 10})

    lines = [rec(10, 0.9, 9.0), rec(20, 0.5, 6.0), rec(30, 0.9, 7.0), rec(40, 0.9, 7.0), rec(50, 0.2, 5.0)]
    (tmp_path / "validation.jsonl").write_text("\n".join(lines) + "\n")
    assert Validator(tmp_path, ["lift_ball"], 10).best()["step"] == 40
    (tmp_path / "validation.jsonl").write_text("\n".join(lines[:2] + lines[4:]) + "\n")
    assert Validator(tmp_path, ["lift_ball"], 10).best()["step"] == 10  # an earlier checkpoint really is better
    assert Validator(tmp_path / "none", ["lift_ball"], 10).best() is None
    with pytest.raises(KStarError, match="unknown --ik-seed 'random'"):
        Validator(tmp_path, ["lift_ball"], 10, ik_seed="random")


@pytest.mark.slow
def test_validation_exports_the_best_checkpoint(store, tmp_path):
    run = tmp_path / "val"
    cfg = preset("lowdim", "kstar", **{**TINY, "checkpoint_every": 10})
    report = train(cfg, store, run, steps=20, progress=False, validate=1, validate_ik_seed="current")
    records = [json.loads(line) for line in (run / "validation.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records] == [10, 20] and all(r["episodes"] == 1 for r in records)
    assert all(r["ik_seed"] == "current" for r in records)  # validated as `--ik-seed current` evaluates
    best = max(records, key=lambda r: (r["success_rate"], -r["decisions_per_episode"], r["step"]))
    info = json.loads((run / "run.json").read_text())
    assert info["step"] == best["step"] == report.selected_step
    assert info["selected_by"]["validation"]["success_rate"] == best["success_rate"]
    chosen = (run / "checkpoints" / f"step_{best['step']:07d}" / "model.safetensors").read_bytes()
    from safetensors.torch import load_file

    a, b = (
        load_file(str(run / "model.safetensors")),
        load_file(str(run / "checkpoints" / f"step_{best['step']:07d}" / "model.safetensors")),
    )
    assert chosen and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.slow
def test_two_accelerate_processes_train_on_gloo(store, tmp_path):
    """DDP through accelerate: two CPU processes (gloo) train a few steps with a finite loss."""
    import os

    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    run = tmp_path / "ddp"
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29517",
        "-m", "kstar.cli", "train", "--task", "lift_ball", "--data", str(store), "--config", "lowdim",
        "--out", str(run), "--steps", "6", "--batch-size", "8", "--quiet", "--json",
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    reports = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    assert len(reports) == 2 and all(np.isfinite(r["final_loss"]) and r["steps"] == 6 for r in reports)
    assert json.loads((run / "run.json").read_text())["world_size"] == 2
    assert not (tmp_path / ".ddp.lock").exists()  # rank 0 claimed the run for both ranks and released it
    metrics = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert metrics and all(np.isfinite(m["loss"]) for m in metrics)


@pytest.mark.slow
def test_ddp_gradients_equal_the_single_process_gradients_of_the_same_batch(store, tmp_path):
    """Two gloo processes through kstar's training path, each on half a batch, end their backward pass with
    the gradients one process gets for the whole batch (the mean of the halves): DDP synchronises them."""
    import os

    script = os.path.join(os.path.dirname(__file__), "ddp_gradients.py")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    one, two = tmp_path / "one.pt", tmp_path / "two.pt"
    run = subprocess.run([sys.executable, script, str(store), str(one)], capture_output=True, text=True, env=env,
                         timeout=600)  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29519",
           script, str(store), str(two)]  # fmt: skip
    run = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    a, b = torch.load(one), torch.load(two)
    assert a.keys() == b.keys() and len(a) > 10
    for k in a:
        assert torch.allclose(a[k], b[k], rtol=1e-4, atol=1e-7), k
    assert any(a[k].abs().max() > 1e-4 for k in a)  # the gradients are not all zero
