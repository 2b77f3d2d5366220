"""Head refit: the diffusion head retrained on the frozen encoder's conditioning (a recipe step).

Trained jointly with the encoder, the denoiser can lag behind it. The measured case (the v2 handover,
``cpu`` + four foreground keypoints, 2000 steps, ``docs/results/search/``): the encoder's output H_B
predicts the first grasp's position linearly with a held-out R^2 of 0.999, yet the trained head's
prediction moves 0.06 m per metre the item moves (it answers the demonstrations' mean grasp), on the
training scenes as on new ones. The loss hardly notices: the first decision is one sample in nine, its
position two of forty action dimensions, so ignoring the item costs ~1e-4 of a ~2e-4 loss while the
encoder is still moving. A fresh head trained on the final encoder's C (frozen, eval mode: what the
closed loop sees) learns the dependence in a minute of CPU (slope 1.0, 1 cm held-out error).

So, with ``head_refit_steps > 0``, every checkpoint's exported weights are the EMA weights with the
denoiser replaced by one trained from a fresh initialisation for ``head_refit_steps`` steps of
``head_refit_batch`` samples on the cached ``(C, a_0)`` of the training samples, with the run's learning
rate (10% warm-up, cosine) and the policy's own denoising loss (:meth:`training_pair` of its head). Its
LayerNorm gains start at zero: with PyTorch's default initialisation the refit head's first-grasp slope was
0.49 / 0.90 (KStar, x / y) and 0.12 / 0.52 (DP-EE) on held-out demonstrations, with zero gains 0.95 / 1.00
and 0.49 / 0.99 (same data, steps and schedule). The
encoder, the graph and the kinematics regularizer keep their jointly trained weights, and only what the
policy trains on anyway (observations and recorded actions) enters. Not in the paper, whose training
is joint (Eq. 9); ``head_refit_steps = 0`` keeps that. ``head_refit_augment = K`` adds K passes of the
training samples with the training's image shift and state noise to the cached conditioning, so the
refit head also sees C where the closed loop's will lie off the recorded frames.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.utils.data import default_collate

REFIT_MAX_SAMPLES = 4096  # C is cached for at most this many training samples (DP-J's dense samples: a subset)
CACHE_BATCH = 50


def _condition(model: nn.Module, batch: dict, text: torch.Tensor, augment: bool = False) -> torch.Tensor:
    out = model.condition(batch, text, augment=augment)
    return out[0] if isinstance(out, tuple) else out  # KStar: (C, joints_norm, joints); DP-J: C


@torch.no_grad()
def cached_conditions(
    model: nn.Module, dataset, text, seed: int, augment: int = 0
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(C [N, cond_dim], a_0 [N, action_dim])`` of the training samples under ``model`` in eval mode
    (no augmentation, no dropout: what the closed loop computes); at most :data:`REFIT_MAX_SAMPLES`,
    drawn with ``seed`` when the dataset has more. ``augment`` > 0 appends that many more passes over
    the same samples with the training's augmentation (image shift, state noise; dropout stays off),
    drawn from ``seed``: N grows ``augment + 1``-fold."""
    n = len(dataset)
    order = list(range(n))
    if n > REFIT_MAX_SAMPLES:
        g = torch.Generator().manual_seed(seed)
        order = sorted(torch.randperm(n, generator=g)[:REFIT_MAX_SAMPLES].tolist())
    was_training = model.training
    model.eval()
    device = next(model.parameters()).device
    conds, actions = [], []
    try:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            for copy in range(augment + 1):
                for start in range(0, len(order), CACHE_BATCH):
                    idx = order[start : start + CACHE_BATCH]
                    batch = default_collate([dataset.item(i) for i in idx])
                    if dataset.spec.obs_mode == "rgbd":
                        batch.update(dataset.images(idx))
                    batch = {k: (v.to(device) if torch.is_tensor(v) else v) for k, v in batch.items()}
                    feats = text.encode(list(batch["instruction"])).to(device)
                    conds.append(_condition(model, batch, feats, augment=copy > 0).float())
                    actions.append(model._target_action(batch).float())
    finally:
        model.train(was_training)
    return torch.cat(conds), torch.cat(actions)


def fit_denoiser(
    model: nn.Module, cond: torch.Tensor, actions: torch.Tensor, steps: int, batch: int, lr: float, seed: int
) -> tuple[nn.Module, float]:
    """A fresh copy of ``model.denoiser`` trained for ``steps`` on ``(cond, actions)`` with the model's
    denoising loss; the trained denoiser and its last loss. Uses its own generator: the caller's random
    state is left as it was."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        den = type(model.denoiser)(
            actions.shape[1], cond.shape[1], model.config.head_hidden, model.config.head_layers
        ).to(cond.device)
        for module in den.modules():  # residual branches start as the identity, the output at zero (DiT's
            if isinstance(module, nn.LayerNorm):  # adaLN-Zero idea): measured, the head then follows C
                nn.init.zeros_(module.weight)
        opt = torch.optim.AdamW(den.parameters(), lr=lr, weight_decay=model.config.weight_decay)
        warm = max(1, steps // 10)

        def factor(i: int) -> float:
            if i < warm:
                return (i + 1) / warm
            return 0.5 * (1 + math.cos(math.pi * (i - warm) / max(1, steps - warm)))

        sched = torch.optim.lr_scheduler.LambdaLR(opt, factor)
        loss = torch.zeros(())
        for _ in range(steps):
            i = torch.randint(0, len(cond), (batch,), device=cond.device)
            noisy, t, target = model.head.training_pair(actions[i])
            loss = nn.functional.mse_loss(den(noisy, t, cond[i]), target)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
    return den.requires_grad_(False).eval(), float(loss.item())


def refit_head(model: nn.Module, dataset, text, seed: int) -> dict[str, torch.Tensor]:
    """``model``'s state dict with its denoiser refit on its own frozen conditioning (module docstring);
    ``model`` itself is left unchanged."""
    c = model.config
    cond, actions = cached_conditions(model, dataset, text, seed, c.head_refit_augment)
    den, _ = fit_denoiser(model, cond, actions, c.head_refit_steps, c.head_refit_batch, c.lr, seed)
    state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    for k, v in den.state_dict().items():
        state[f"denoiser.{k}"] = v.detach().clone()
    return state
