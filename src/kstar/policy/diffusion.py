"""The diffusion head (paper Sec. 3.4): a conditional denoiser over the next-best poses of both arms.

The action ``a`` is ``[B, m, 2, 10]``: per keyframe and arm, the tool-tip position (normalised to the
workspace box), its rotation (6-D) and the gripper (+1 open, -1 closed; binarised by sign at
inference, so the gripper is learned by the same denoising objective). Training follows DDPM with
``train_timesteps`` (100) steps and the network predicts ``a_0`` (diffusers' ``prediction_type="sample"``);
inference runs DDIM with ``k`` steps (the paper uses 1; kstar's default is 10) and trailing timestep
spacing, so one step denoises from pure noise at t = 99.

``head: flow`` (:class:`FlowHead`) replaces DDPM by rectified flow / conditional flow matching (Liu et
al. 2023, Lipman et al. 2023) over the same action vector, network and conditioning C: the straight
path x_t = (1 - t) a_0 + t eps with t ~ U(0, 1); the network predicts a_0 as under DDPM (the velocity
is then (x_t - a_0) / t; velocity regression trained ten times slower on the tiny test set), and
sampling integrates the path from t = 1 (noise) to 0 in ``k`` Euler steps. :func:`make_head` picks the
head from the config.

Both heads can also run their sampler *unrolled* (:meth:`DDPMHead.unrolled`, :meth:`FlowHead.unrolled`):
the same ``k`` steps from a given noise, differentiable and without clipping, which is what a student
distilled from a many-step teacher (:mod:`kstar.policy.distill`) is trained through.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from kstar.exceptions import KStarError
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
    from diffusers import DDIMScheduler, DDPMScheduler  # 0.7 s to import: only when a DDPM head is built,
    # not for every `kstar` command (the CLI imports the policy modules to list the policies)

    common = dict(
        num_train_timesteps=train_timesteps,
        beta_schedule="squaredcos_cap_v2",
        prediction_type="sample",
        clip_sample=True,
        clip_sample_range=1.0,
    )
    return DDPMScheduler(**common), DDIMScheduler(**common, timestep_spacing="trailing", set_alpha_to_one=True)


class DDPMHead:
    """DDPM training (``a_0`` prediction) and DDIM sampling (diffusers' schedulers)."""

    kind = "ddpm"

    def __init__(self, train_timesteps: int):
        self.train_timesteps = train_timesteps
        self.train_scheduler, self.sample_scheduler = make_schedulers(train_timesteps)

    def training_pair(self, a0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Network input, timestep and regression target for clean actions ``a0 [B, D]``."""
        noise = torch.randn_like(a0)
        t = torch.randint(0, self.train_timesteps, (a0.shape[0],), device=a0.device)
        return self.train_scheduler.add_noise(a0, noise, t), t, a0

    def sample(self, denoiser: Denoiser, cond: torch.Tensor, action_dim: int, steps: int, generator=None, noise=None):
        return sample(denoiser, self.sample_scheduler, cond, action_dim, steps, generator, noise)

    def unrolled(self, denoiser: Denoiser, cond: torch.Tensor, noise: torch.Tensor, steps: int) -> torch.Tensor:
        """DDIM (eta = 0, trailing spacing) from ``noise`` in ``steps`` steps, with gradients and no clipping:
        x_prev = sqrt(abar_prev) a0_hat + sqrt(1 - abar_prev) eps_hat, abar = 1 past the last step."""
        sched = self.sample_scheduler
        sched.set_timesteps(steps)
        abar = sched.alphas_cumprod.to(device=cond.device, dtype=cond.dtype)
        x, b, jump = noise, cond.shape[0], self.train_timesteps // steps
        for t in (int(t) for t in sched.timesteps):
            a0 = denoiser(x, torch.full((b,), t, device=cond.device, dtype=torch.long), cond)
            a_t = abar[t]
            a_prev = abar[t - jump] if t - jump >= 0 else torch.ones_like(a_t)
            eps = (x - a_t.sqrt() * a0) / (1 - a_t).sqrt()
            x = a_prev.sqrt() * a0 + (1 - a_prev).sqrt() * eps
        return x


class FlowHead:
    """Rectified flow: straight paths from the action (t = 0) to noise (t = 1), ``a_0`` prediction.

    The denoiser's timestep input is ``t * train_timesteps`` so that its sinusoidal embedding covers the
    same range as under DDPM.
    """

    kind = "flow"

    def __init__(self, train_timesteps: int):
        self.scale = float(train_timesteps)

    def training_pair(self, a0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        noise = torch.randn_like(a0)
        t = torch.rand(a0.shape[0], device=a0.device, dtype=a0.dtype)
        x_t = (1 - t[:, None]) * a0 + t[:, None] * noise
        return x_t, t * self.scale, a0

    @torch.no_grad()
    def sample(self, denoiser: Denoiser, cond: torch.Tensor, action_dim: int, steps: int, generator=None, noise=None):
        """Euler steps of the velocity (x_t - a_0_hat) / t from t = 1 to t = 0 in ``steps`` equal steps."""
        if noise is None:
            noise = torch.randn(cond.shape[0], action_dim, generator=generator, device=cond.device, dtype=cond.dtype)
        return self.unrolled(denoiser, cond, noise, steps)

    def unrolled(self, denoiser: Denoiser, cond: torch.Tensor, noise: torch.Tensor, steps: int) -> torch.Tensor:
        """The Euler integration of :meth:`sample` from ``noise``, with gradients."""
        b, x = cond.shape[0], noise
        ts = torch.linspace(1.0, 0.0, steps + 1, device=cond.device, dtype=cond.dtype)
        for t0, t1 in zip(ts[:-1], ts[1:], strict=True):
            a0 = denoiser(x, torch.full((b,), float(t0) * self.scale, device=cond.device), cond)
            x = x + (t1 - t0) * (x - a0) / t0  # t0 >= 1 / steps > 0
        return x


HEADS = {"ddpm": DDPMHead, "flow": FlowHead}


def make_head(config) -> DDPMHead | FlowHead:
    """The generative head a :class:`~kstar.policy.config.PolicyConfig` names (``head``)."""
    if config.head not in HEADS:
        raise KStarError(f"unknown head {config.head!r}; heads: {', '.join(HEADS)}")
    return HEADS[config.head](config.train_timesteps)


@torch.no_grad()
def sample(denoiser: Denoiser, scheduler, cond: torch.Tensor, action_dim: int, steps: int, generator=None, noise=None):
    """Denoise ``[B, action_dim]`` from pure noise (``noise``, or drawn) in ``steps`` scheduler steps
    (a_0 prediction), the result unclamped."""
    b = cond.shape[0]
    if noise is None:
        noise = torch.randn(b, action_dim, generator=generator, device=cond.device, dtype=cond.dtype)
    x = noise
    scheduler.set_timesteps(steps)
    for t in scheduler.timesteps:
        tt = torch.full((b,), int(t), device=cond.device, dtype=torch.long)
        x = scheduler.step(denoiser(x, tt, cond), int(t), x, generator=generator).prev_sample
    return x
