"""Closed-loop evaluation of a trained run: feasibility figures, workers, IK seeding, sampling steps, refusals."""

from __future__ import annotations

import shutil
import subprocess
import sys

import pytest

from kstar.exceptions import CheckpointError, KStarError
from kstar.policy import load_policy, preset
from kstar.train import train
from tiny import TINY


@pytest.fixture(scope="module")
def trained(store, tmp_path_factory):
    run = tmp_path_factory.mktemp("trained") / "run"
    train(preset("lowdim", "kstar", **TINY), store, run, steps=30, progress=False)
    return run


@pytest.mark.slow
def test_eval_reports_feasibility_and_workers_agree(trained):
    from kstar.evaluate import evaluate

    one = evaluate(trained, "lift_ball", episodes=4, workers=1, max_decisions=8)
    two = evaluate(trained, "lift_ball", episodes=4, workers=2, max_decisions=8)  # this process and one spawned worker
    for key in ("success_rate", "episodes", "ik_failure_rate", "arm_contact_rate", "ms_per_decision"):
        assert key in one
    assert one["episodes"] == 4 and 1 <= one["decisions_per_episode"] <= 8
    from kstar.protocol import EVAL_SEED

    assert (
        [e["seed"] for e in one["per_episode"]]
        == list(range(EVAL_SEED, EVAL_SEED + 4))
        == [e["seed"] for e in two["per_episode"]]
    )
    for a, b in zip(one["per_episode"], two["per_episode"], strict=True):  # same up to float summation order
        for key in ("seed", "success", "decisions", "ik_failures", "arm_contact_decisions", "invalid_decisions"):
            assert a[key] == b[key]
        # the processes may run other torch thread counts (every evaluation process uses one): float
        # sums in another order move a joint margin by about 1e-6 rad on seeds 100000+, by 7.3e-4 rad on one
        # contact-rich episode of the development band's first four (150000+), never an outcome
        assert a["min_joint_margin"] == pytest.approx(b["min_joint_margin"], abs=2e-3)


@pytest.mark.slow
def test_an_evaluation_worker_takes_seeds_until_none_are_left_and_reports_its_failure(trained):
    import multiprocessing as mp
    import queue

    from kstar.evaluate import _worker

    counter, out, seeds = mp.get_context("spawn").Value("i", 1), queue.Queue(), [100000, 100001, 100002]
    _worker(str(trained), "lift_ball", None, "predicted", 25, "dls", seeds, counter, out)  # seed 100000 was taken
    done = [out.get_nowait() for _ in range(out.qsize())]
    assert [r.seed for r in done] == [100001, 100002] and counter.value > len(seeds)
    _worker(str(trained / "missing"), "lift_ball", None, "predicted", 25, "dls", seeds, counter, out)
    assert "evaluation worker failed" in out.get_nowait()


@pytest.mark.slow
def test_eval_ik_seed_current_keeps_the_predicted_joints_out_of_the_ik(trained, monkeypatch):
    from kstar.evaluate import evaluate
    from kstar.sim.executor import PoseExecutor

    seeds = []
    real = PoseExecutor.execute

    def spy(self, commands, joint_seed=None):  # records what the evaluation hands the executor
        seeds.append(joint_seed)
        return real(self, commands, joint_seed=joint_seed)

    monkeypatch.setattr(PoseExecutor, "execute", spy)
    fair = evaluate(trained, "lift_ball", episodes=1, ik_seed="current", max_decisions=3)
    assert fair["ik_seed"] == "current" and fair["results_file"].endswith("_n1_ikcurrent_d3.json")
    assert seeds and all(s is None for s in seeds)
    seeds.clear()
    own = evaluate(trained, "lift_ball", episodes=1, max_decisions=3)
    assert own["ik_seed"] == "predicted" and seeds and all(s is not None and len(s) == 14 for s in seeds)
    with pytest.raises(KStarError, match="unknown --ik-seed"):
        evaluate(trained, "lift_ball", episodes=1, ik_seed="random")


@pytest.mark.slow
def test_eval_denoising_steps_override(trained):
    from kstar.evaluate import evaluate

    s = evaluate(trained, "lift_ball", episodes=1, denoising_steps=3, max_decisions=3)
    assert s["denoising_steps"] == 3 and s["results_file"].endswith("_n1_k3_d3.json")
    own = preset("lowdim", "kstar").denoising_steps
    assert load_policy(trained).config.denoising_steps == own  # the run's own config is untouched
    with pytest.raises(CheckpointError, match="denoising steps must be within 1..100"):
        load_policy(trained, denoising_steps=0)


@pytest.mark.slow
def test_eval_refuses_bad_checkpoints(trained, tmp_path):
    def run(*args):
        return subprocess.run(
            [sys.executable, "-m", "kstar.cli", "eval", *args, "--episodes", "1", "--quiet"],
            capture_output=True,
            text=True,
        )

    proc = run("--checkpoint", str(trained), "--task", "push_box")
    assert proc.returncode == 2 and "trained on lift_ball, not push_box" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    proc = run("--checkpoint", str(tmp_path / "none"), "--task", "lift_ball")
    assert proc.returncode == 2 and "does not exist" in proc.stderr

    broken = tmp_path / "broken"
    shutil.copytree(trained, broken)
    (broken / "model.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(CheckpointError, match="corrupt"):
        load_policy(broken)
