"""The diffusion head (paper Sec. 3.4): a conditional denoiser over the next-best poses of both arms.

The action ``a`` is ``[B, m, 2, 10]``: per keyframe and arm, the tool-tip position (normalised to the
workspace box), its rotation (6-D) and the gripper (+1 open, -1 closed; binarised by sign at
inference, so the gripper is learned by the same denoising objective). Training follows DDPM with
``train_timesteps`` (100) steps and the network predicts ``a_0`` (diffusers' ``prediction_type="sample"``);
inference runs DDIM with ``k`` steps (1 by default, as in the paper) and trailing timestep spacing, so
one step denoises from pure noise at t = 99.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from kstar.policy.backbone import FiLM


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    args = t.float()[:, None] * freqs[None]
    return torch.cat([args.sin(), args.cos()], dim=-1)


class ResidualFiLMBlock(nn.Module):
    def __init__(self, hidden: int, cond_dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(hidden)
        self.film = FiLM(cond_dim, hidden)
        self.mlp = nn.Sequential(nn.Linear(hidden, hidden), nn.Mish(), nn.Linear(hidden, hidden))

    def forward(self, h: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        return h + self.mlp(self.film(self.norm(h), cond))


class Denoiser(nn.Module):
    """``pi_phi(a_k, k, C) -> a_0``: an MLP with FiLM conditioning on C and the timestep."""

    def __init__(self, action_dim: int, cond_dim: int, hidden: int = 512, layers: int = 3, time_dim: int = 128):
        super().__init__()
        self.time_dim = time_dim
        self.cond = nn.Sequential(nn.Linear(cond_dim + time_dim, hidden), nn.Mish(), nn.Linear(hidden, hidden))
        self.inp = nn.Linear(action_dim, hidden)
        self.blocks = nn.ModuleList(ResidualFiLMBlock(hidden, hidden) for _ in range(layers))
        self.out = nn.Sequential(nn.LayerNorm(hidden), nn.Linear(hidden, action_dim))

    def forward(self, noisy: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        c = self.cond(torch.cat([cond, timestep_embedding(t, self.time_dim)], dim=-1))
        h = self.inp(noisy)
        for block in self.blocks:
            h = block(h, c)
        return self.out(h)


def make_schedulers(train_timesteps: int):
    """The DDPM scheduler used for training and the DDIM scheduler used for inference."""
    from diffusers import DDIMScheduler, DDPMScheduler

    common = dict(
        num_train_timesteps=train_timesteps,
        beta_schedule="squaredcos_cap_v2",
        prediction_type="sample",
        clip_sample=True,
        clip_sample_range=1.0,
    )
    return DDPMScheduler(**common), DDIMScheduler(**common, timestep_spacing="trailing", set_alpha_to_one=True)


@torch.no_grad()
def sample(denoiser: Denoiser, scheduler, cond: torch.Tensor, action_dim: int, steps: int, generator=None):
    """Denoise ``[B, action_dim]`` from pure noise in ``steps`` scheduler steps (a_0 prediction), unclamped."""
    b = cond.shape[0]
    x = torch.randn(b, action_dim, generator=generator, device=cond.device, dtype=cond.dtype)
    scheduler.set_timesteps(steps)
    for t in scheduler.timesteps:
        tt = torch.full((b,), int(t), device=cond.device, dtype=torch.long)
        x = scheduler.step(denoiser(x, tt, cond), int(t), x, generator=generator).prev_sample
    return x
