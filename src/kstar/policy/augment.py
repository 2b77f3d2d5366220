"""Training-time augmentation: the random shift of DrQ (Kostrikov et al. 2020) for images. (Gaussian
noise on the low-dim state, ``PolicyConfig.state_noise``, is the observation processor's:
:func:`kstar.data.observation.state_noise`.)

Each view is padded by ``shift`` pixels (edge values repeated) and cropped back to its size at a
random offset, the RGB image and its XYZ point map by the same offset, so that colour and geometry
stay aligned. Diffusion Policy's random crop plays the same role. Applied only in training
(``PolicyConfig.augment_shift``; 0 switches it off); evaluation sees the unshifted images. Offsets
come from torch's global generator, so a resumed run draws the same ones.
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
