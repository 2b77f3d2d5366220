"""Training-time augmentation: the random shift of DrQ (Kostrikov et al. 2020) for images, and
Gaussian noise on the low-dim state.

Each view is padded by ``shift`` pixels (edge values repeated) and cropped back to its size at a
random offset, the RGB image and its XYZ point map by the same offset, so that colour and geometry
stay aligned. Diffusion Policy's random crop plays the same role. Applied only in training
(``PolicyConfig.augment_shift``; 0 switches it off); evaluation sees the unshifted images. Offsets
come from torch's global generator, so a resumed run draws the same ones.

:func:`state_noise` (``PolicyConfig.state_noise``, 0 = off) adds noise of that many standard
deviations to every entry of the standardised state and to the joint history (scaled by each joint's
std), the usual remedy for a behaviour-cloned low-dim policy that memorises its demonstrations (with
keyframe samples only, 100 sweep demos are 900 states, fitted to a loss of 2e-6) and meets states
slightly off them in closed loop. The targets stay clean.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F


def random_shift(rgb: torch.Tensor, points: torch.Tensor, shift: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``rgb, points [B, V, 3, H, W]`` shifted by up to ``shift`` pixels per view (the same for both)."""
    b, v, _, h, w = rgb.shape
    x = F.pad(torch.cat([rgb, points], dim=2).flatten(0, 1), (shift, shift, shift, shift), mode="replicate")
    offsets = torch.randint(0, 2 * shift + 1, (x.shape[0], 2), device=x.device).tolist()
    out = torch.stack([x[i, :, dy : dy + h, dx : dx + w] for i, (dy, dx) in enumerate(offsets)])  # [N, 6, H, W]
    out = out.reshape(b, v, 6, h, w)
    return out[:, :, :3], out[:, :, 3:]


def state_noise(batch: dict, std: float, joint_std: torch.Tensor) -> dict:
    """``batch`` (after the :class:`~kstar.data.observation.ObservationProcessor`) with Gaussian noise:
    ``std`` on the standardised ``state`` / ``state_history``, ``std * joint_std`` rad on ``joint_history``."""
    out = dict(batch)
    for key in ("state", "state_history"):
        if key in batch:
            out[key] = batch[key] + std * torch.randn_like(batch[key])
    if "joint_history" in batch:
        h = batch["joint_history"]
        out["joint_history"] = h + std * joint_std.to(h) * torch.randn_like(h)
    return out
