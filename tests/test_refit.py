"""The head refit (kstar.policy.refit): a fresh denoiser on the frozen encoder's conditioning."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest
import torch
from safetensors.torch import load_file

from kstar.data.collect import collect
from kstar.exceptions import KStarError
from kstar.policy import preset
from kstar.policy.diffusion import DDPMHead, Denoiser
from kstar.policy.refit import fit_denoiser
from kstar.train import refit_run, train
from tiny import TINY, TINY_VIT

CAMS = ("front", "wrist_left")
SIZE = 32


def test_a_refit_head_follows_the_condition_a_fresh_one_ignores():
    """Actions that are a function of C alone (as the first grasp is of the item's place): after the refit
    the sampled actions track it (slope ~1, error ~0.03), a fresh head's do not."""
    g = torch.Generator().manual_seed(0)
    cond = torch.randn(128, 8, generator=g)
    actions = torch.tanh(cond[:, :4] @ torch.randn(4, 4, generator=g) / 2)
    model = SimpleNamespace(
        denoiser=Denoiser(4, 8, hidden=64, layers=2),
        config=SimpleNamespace(head_hidden=64, head_layers=2, weight_decay=1e-6),
        head=DDPMHead(100),
    )
    den, loss = fit_denoiser(model, cond, actions, steps=1500, batch=64, lr=2e-3, seed=0)
    rng_before = torch.get_rng_state()
    fit_denoiser(model, cond[:8], actions[:8], steps=2, batch=4, lr=1e-3, seed=1)
    assert torch.equal(torch.get_rng_state(), rng_before)  # the caller's random stream is untouched
    with torch.no_grad():
        fitted = model.head.sample(den, cond, 4, 10, torch.Generator().manual_seed(1))
        fresh = model.head.sample(model.denoiser, cond, 4, 10, torch.Generator().manual_seed(1))
    err = (fitted - actions).abs().mean().item()
    slope = torch.linalg.lstsq(actions[:, :1], fitted[:, :1]).solution.item()
    assert err < 0.06 and 0.85 < slope < 1.15, (err, slope)
    assert (fresh - actions).abs().mean().item() > 0.3
    assert loss < 0.01


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """Two lift_ball demonstrations as a robot records them (no object state)."""
    out = tmp_path_factory.mktemp("refit") / "lift"
    collect("lift_ball", 2, out, seed=0, image_size=SIZE, cameras=CAMS, frame_stride=10, robot_only=True)
    return out


def _config(**kw):
    return preset("cpu", "kstar", **{**TINY, "checkpoint_every": 2}, **TINY_VIT, cameras=CAMS, image_size=SIZE, **kw)


def test_refitting_a_trained_run_changes_only_its_head_and_equals_training_with_the_refit(store, tmp_path):
    plain, refit, trained = tmp_path / "plain", tmp_path / "refit", tmp_path / "trained"
    train(_config(), store, plain, steps=4, seed=3, progress=False)
    before = {s: load_file(str(plain / "checkpoints" / f"step_000000{s}" / "model.safetensors")) for s in (2, 4)}
    train(_config(), store, refit, steps=4, seed=3, progress=False)
    refit_run(refit, head_refit_steps=30, head_refit_batch=8, say=lambda _: None)
    train(_config(head_refit_steps=30, head_refit_batch=8), store, trained, steps=4, seed=3, progress=False)
    assert json.loads((refit / "config.json").read_text())["head_refit_steps"] == 30
    for s in (2, 4):
        name = f"checkpoints/step_000000{s}/model.safetensors"
        after, direct = load_file(str(refit / name)), load_file(str(trained / name))
        assert after.keys() == before[s].keys() == direct.keys()
        head = [k for k in after if k.startswith("denoiser.")]
        assert head and all(not torch.equal(after[k], before[s][k]) for k in head if after[k].dim() > 1)
        assert all(torch.equal(after[k], before[s][k]) for k in after if not k.startswith("denoiser."))
        assert all(torch.equal(after[k], direct[k]) for k in after)  # refit afterwards = trained with it
    top = load_file(str(refit / "model.safetensors"))
    first = load_file(str(refit / "checkpoints/step_0000004/model.safetensors"))
    assert all(torch.equal(top[k], first[k]) for k in top)  # no validation: the last step is the run's export
    refit_run(refit, head_refit_steps=30, head_refit_batch=8, say=lambda _: None)  # a second refit: the same
    again = load_file(str(refit / "checkpoints/step_0000004/model.safetensors"))
    assert all(torch.equal(first[k], again[k]) for k in first)
    with pytest.raises(KStarError, match="no trained checkpoints"):
        refit_run(tmp_path / "nothing", head_refit_steps=30)
    with pytest.raises(KStarError, match="positive number"):
        refit_run(refit, head_refit_steps=0)
    with pytest.raises(KStarError, match="augmented copies"):
        refit_run(refit, head_refit_steps=30, head_refit_augment=-1)


def test_augmented_conditioning_repeats_the_samples_shifted_and_leaves_the_plain_pass_as_it_was(store, tmp_path):
    """``head_refit_augment = 2``: three passes over the same samples; the first is the eval-mode C the
    closed loop computes, the other two differ from it (image shift, state noise) and from each other, the
    same seed draws the same copies, and the caller's random stream is untouched."""
    from kstar.policy import load_policy, make_dataset
    from kstar.policy.refit import cached_conditions
    from kstar.policy.text import TextEncoder

    config = _config(state_noise=0.1)
    train(config, store, tmp_path / "run", steps=2, seed=0, progress=False)
    policy_model = load_policy(tmp_path / "run").model
    data = make_dataset(config, [store], policy_model.robot, normalizer=policy_model.normalizer)
    text = TextEncoder(config.text_encoder)
    plain, a_plain = cached_conditions(policy_model, data, text, seed=5)
    rng_before = torch.get_rng_state()
    aug, a_aug = cached_conditions(policy_model, data, text, seed=5, augment=2)
    assert torch.equal(torch.get_rng_state(), rng_before)
    n = len(data)
    assert plain.shape[0] == n and aug.shape == (3 * n, plain.shape[1]) and a_aug.shape == (3 * n, a_plain.shape[1])
    assert torch.equal(aug[:n], plain)  # the first pass: no augmentation
    assert all(torch.equal(a_aug[k * n : (k + 1) * n], a_plain) for k in range(3))  # the same recorded actions
    first, second = aug[n : 2 * n], aug[2 * n :]
    assert (first - plain).abs().mean() > 1e-3 and (second - first).abs().mean() > 1e-3
    again, _ = cached_conditions(policy_model, data, text, seed=5, augment=2)
    assert torch.equal(again, aug)
    assert not policy_model.training  # eval mode kept (dropout off in every pass)
