"""The backbone (paper Sec. 3.1, appendix B.1): vision or low-dim state, fused with text by FiLM -> H_B.

``VisionBackbone``: a ViT trained from scratch over each camera's RGB + world XYZ point map (6
channels, ``patch x patch`` patches, one transformer over the tokens of all views, with view and
position embeddings; dropout 0.1 and leaky-ReLU MLPs as in appendix B.1); a view is one camera at one
time step, so ``image_history`` earlier frames add views. The fusion module then upsamples each view's
token map with a transposed convolution and modulates it with the text features (FiLM),
``film_layers`` times, and pools to H_B. With ``proprio_dim > 0`` an MLP encoding of the robot's own
state (joints, grippers, tool poses: what Diffusion Policy gives its image policies) joins the pooled
views before the output layer.

With ``keypoints = K > 0`` (``vit_keypoints``, an addition to the paper) each view's final FiLM map
is also read out as K spatial-softmax keypoints (Levine et al. 2016, as robomimic and Diffusion Policy
read their ResNet maps): a 1x1 convolution gives K attention maps, and each keypoint is the
attention-weighted mean of the view's image coordinates *and* of its world XYZ point map, so the
policy gets object positions in the world frame instead of the spatial mean that pooling leaves.
The FiLM map is upsampled from 16-px tokens, so its attention cannot single out an object's pixels
within a token; ``keypoint_pixels`` adds a two-layer convolution over the RGB + XYZ pixels (stride
2 to the map's resolution) to the attention logits, so a keypoint can attend to, say, the box's own
pixels and read their mean XYZ. The point map is averaged down to the map, so XYZ is resolved to a map
cell (2 px in ``cpu``: about 2.5 cm in gym-aloha's views, where the 4 cm cube is 2-3 px wide);
``keypoint_stride = s > 0`` computes the pixel logits at ``1/s`` of the image instead (``1``: every
pixel, a 3x3 convolution to 16 channels then a 1x1 to the K logits, the FiLM logits upsampled
bilinearly), so the readout averages the XYZ of the attended pixels themselves.
``foreground_keypoints = F`` restricts the last F keypoints of every view to the scene's foreground,
the cells that are neither robot nor table nor outside the workspace
(:func:`kstar.policy.foreground.foreground_mask`, from the point maps and the robot's FK), so that they
read out the objects' mean position with no object label. ``keypoint_temperature`` starts the
softmax's (learned) temperature below 1, so that sharp maps need smaller weights; ``keypoint_norm``
batch-normalises the keypoint features, whose variation with a small object is ~1e-3 of the point
maps' scale; ``last_keypoints`` keeps the last pass's keypoints for the keypoint supervision
(``aux_keypoints``, :class:`kstar.policy.kstar.KStarPolicy`).

``LowdimBackbone``: the same FiLM fusion over an MLP encoding of the low-dim state vector.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class FiLM(nn.Module):
    """Feature-wise linear modulation (Perez et al. 2018): ``x * (1 + gamma(t)) + beta(t)``."""

    def __init__(self, cond_dim: int, channels: int):
        super().__init__()
        self.proj = nn.Linear(cond_dim, 2 * channels)
        nn.init.normal_(self.proj.weight, std=0.01)  # near the identity, yet with gradient to the condition
        nn.init.zeros_(self.proj.bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        gamma, beta = self.proj(cond).chunk(2, dim=-1)
        shape = (x.shape[0], -1) + (1,) * (x.ndim - 2)
        return x * (1 + gamma.reshape(shape)) + beta.reshape(shape)


ACTIVATIONS = {"leaky_relu": nn.functional.leaky_relu, "relu": nn.functional.relu, "gelu": nn.functional.gelu}
FOREGROUND_BIAS = -30.0  # added to a foreground keypoint's scaled logits off the foreground (e^-30: none)
KEYPOINT_DIM = 5  # per keypoint: world x, y, z (as the point maps are normalised) and image u, v in [-1, 1]


def spatial_keypoints(
    logits: torch.Tensor, points: torch.Tensor, temperature: torch.Tensor, bias: torch.Tensor | None = None
) -> torch.Tensor:
    """``logits [N, K, h, w]``, ``points [N, 3, H, W]`` -> ``[N, K, 5]``: the softmax-weighted mean XYZ
    (the point map averaged down to ``h x w``) and image coordinates of each of the K attention maps.
    ``bias [N, K, h, w]`` is added after the temperature (the foreground restriction)."""
    n, k, h, w = logits.shape
    scaled = logits / temperature
    if bias is not None:
        scaled = scaled + bias
    att = torch.softmax(scaled.flatten(2), dim=-1)  # [N, K, h*w]
    xyz = nn.functional.adaptive_avg_pool2d(points, (h, w)).flatten(2).transpose(1, 2)  # [N, h*w, 3]
    v, u = torch.meshgrid(
        torch.linspace(-1, 1, h, device=logits.device), torch.linspace(-1, 1, w, device=logits.device), indexing="ij"
    )
    uv = torch.stack([u.flatten(), v.flatten()], dim=-1).to(logits.dtype)  # [h*w, 2]
    return torch.cat([att @ xyz.to(logits.dtype), att @ uv], dim=-1)


class VisionBackbone(nn.Module):
    """``rgb, points [B, V, 3, H, W]`` (+ ``proprio [B, P]``) + text ``[B, D_t]`` -> H_B ``[B, out_dim]``."""

    def __init__(
        self,
        cameras: int,
        image_size: int,
        patch: int,
        hidden: int,
        layers: int,
        heads: int,
        mlp: int,
        film_layers: int,
        text_dim: int,
        out_dim: int,
        dropout: float = 0.0,
        activation: str = "relu",
        proprio_dim: int = 0,
        attention_dropout: float | None = None,
        keypoints: int = 0,
        keypoint_pixels: bool = False,
        keypoint_stride: int = 0,
        keypoint_temperature: float = 1.0,
        keypoint_norm: bool = False,
        foreground_keypoints: int = 0,
    ):
        super().__init__()
        if foreground_keypoints > keypoints:
            raise ValueError(f"{foreground_keypoints} foreground keypoints of {keypoints}: set vit_keypoints higher")
        self.foreground_keypoints = foreground_keypoints
        if activation not in ACTIVATIONS:
            raise ValueError(f"unknown ViT activation {activation!r}; use one of {', '.join(ACTIVATIONS)}")
        if image_size % patch:
            raise ValueError(f"image size {image_size} is not a multiple of the patch size {patch}")
        self.grid = image_size // patch
        self.embed = nn.Conv2d(6, hidden, patch, stride=patch)
        self.pos = nn.Parameter(torch.zeros(1, 1, self.grid * self.grid, hidden))
        self.cam = nn.Parameter(torch.zeros(1, cameras, 1, hidden))
        nn.init.trunc_normal_(self.pos, std=0.02)
        nn.init.trunc_normal_(self.cam, std=0.02)
        layer = nn.TransformerEncoderLayer(
            hidden, heads, mlp, dropout=dropout, activation=ACTIVATIONS[activation], batch_first=True, norm_first=True
        )
        if attention_dropout is not None:  # dropout on the attention weights, apart from the hidden states'
            layer.self_attn.dropout = attention_dropout
        self.vit = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.ups = nn.ModuleList(nn.ConvTranspose2d(hidden, hidden, 2, stride=2) for _ in range(film_layers))
        self.films = nn.ModuleList(FiLM(text_dim, hidden) for _ in range(film_layers))
        self.proprio_dim = proprio_dim
        if proprio_dim:
            self.proprio = nn.Sequential(nn.Linear(proprio_dim, out_dim), nn.Mish(), nn.Linear(out_dim, out_dim))
        self.keypoints = keypoints
        self.last_keypoints: torch.Tensor | None = None  # [B, views, K, 5] of the last forward pass
        if keypoints:
            self.kp = nn.Conv2d(hidden, keypoints, 1)
            self.kp_log_temperature = nn.Parameter(torch.full((), math.log(keypoint_temperature)))
        self.kp_pixels = None
        self.kp_size: int | None = None  # the keypoint maps' size when it is not the FiLM map's
        if keypoints and keypoint_pixels and keypoint_stride > 0:
            if image_size % keypoint_stride:
                raise ValueError(f"image size {image_size} is not a multiple of the keypoint stride {keypoint_stride}")
            s = keypoint_stride
            self.kp_size = image_size // s
            self.kp_pixels = nn.Sequential(
                nn.Conv2d(6, 16, 2 * s + 1, stride=s, padding=s), nn.LeakyReLU(), nn.Conv2d(16, keypoints, 1)
            )
        elif keypoints and keypoint_pixels:
            self.map_size = self.grid * 2**film_layers
            if image_size % self.map_size:
                raise ValueError(f"image size {image_size} is not a multiple of the FiLM map's {self.map_size}")
            stride = image_size // self.map_size
            self.kp_pixels = nn.Sequential(
                nn.Conv2d(6, 32, 2 * stride + 1, stride=stride, padding=stride),
                nn.LeakyReLU(),
                nn.Conv2d(32, keypoints, 3, padding=1),
            )
        per_view = hidden + keypoints * KEYPOINT_DIM
        # one running mean / variance per view and keypoint feature (views differ: a wrist view moves)
        self.kp_norm = nn.BatchNorm1d(cameras * keypoints * KEYPOINT_DIM) if keypoints and keypoint_norm else None
        self.out = nn.Linear(cameras * per_view + (out_dim if proprio_dim else 0), out_dim)
        self.hidden = hidden

    @classmethod
    def from_config(cls, c, text_dim: int, proprio_dim: int = 0, views: int | None = None) -> VisionBackbone:
        """The backbone a :class:`~kstar.policy.config.PolicyConfig` describes (views, ViT sizes, FiLM)."""
        return cls(
            views or len(c.cameras) * (c.image_history + 1),
            c.image_size,
            c.patch,
            c.vit_hidden,
            c.vit_layers,
            c.vit_heads,
            c.vit_mlp,
            c.film_layers,
            text_dim,
            c.backbone_dim,
            dropout=c.vit_dropout,
            attention_dropout=c.vit_attention_dropout,
            activation=c.vit_activation,
            proprio_dim=proprio_dim if c.proprioception else 0,
            keypoints=c.vit_keypoints,
            keypoint_pixels=c.vit_keypoint_pixels,
            keypoint_stride=c.vit_keypoint_stride,
            keypoint_temperature=c.vit_keypoint_temperature,
            keypoint_norm=c.vit_keypoint_norm,
            foreground_keypoints=c.vit_keypoint_foreground,
        )

    @property
    def keypoint_map_size(self) -> int:
        """Side of the keypoint attention maps (where :func:`kstar.policy.foreground.foreground_mask` is read)."""
        if self.kp_size is not None:
            return self.kp_size
        return self.grid * 2 ** len(self.ups)

    def read_keypoints(
        self, tok: torch.Tensor, x: torch.Tensor, foreground: torch.Tensor | None = None
    ) -> torch.Tensor:
        """FiLM maps ``tok [N, D, h, w]`` and pixels ``x [N, 6, H, W]`` (RGB, XYZ) -> keypoints ``[N, K, 5]``.

        ``foreground [N, h', w']`` bool at the keypoint maps' size: the last ``foreground_keypoints``
        keypoints attend only to those cells (a view without any attends as if unrestricted)."""
        logits = self.kp(tok)
        if self.kp_size is not None:
            logits = nn.functional.interpolate(logits, size=(self.kp_size,) * 2, mode="bilinear")
        if self.kp_pixels is not None:
            logits = logits + self.kp_pixels(x)
        bias = None
        if self.foreground_keypoints and foreground is not None:
            f = self.foreground_keypoints
            bias = torch.zeros_like(logits)
            bias[:, -f:] = FOREGROUND_BIAS * (~foreground).to(logits.dtype).unsqueeze(1)
        return spatial_keypoints(logits, x[:, 3:], self.kp_log_temperature.exp(), bias)

    def forward(
        self,
        rgb: torch.Tensor,
        points: torch.Tensor,
        text: torch.Tensor,
        proprio: torch.Tensor | None = None,
        foreground: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``foreground [B, V, h, w]`` bool at :attr:`keypoint_map_size` (with ``foreground_keypoints``)."""
        b, c = rgb.shape[:2]
        x = torch.cat([rgb, points], dim=2).flatten(0, 1)  # [B*C, 6, H, W]
        tok = self.embed(x).flatten(2).transpose(1, 2).reshape(b, c, -1, self.hidden)  # [B, C, P, D]
        tok = (tok + self.pos + self.cam).reshape(b, -1, self.hidden)
        tok = self.vit(tok).reshape(b * c, self.grid, self.grid, self.hidden).permute(0, 3, 1, 2)
        cond = text.repeat_interleave(c, dim=0)
        for up, film in zip(self.ups, self.films, strict=True):
            tok = torch.relu(film(up(tok), cond))
        pooled = tok.mean(dim=(2, 3)).reshape(b, c, -1)  # [B, C, D]
        if self.keypoints:
            fg = foreground.flatten(0, 1) if foreground is not None else None
            kp = self.read_keypoints(tok, x, fg)  # [B*C, K, 5]
            self.last_keypoints = kp.reshape(b, c, self.keypoints, KEYPOINT_DIM)  # for aux_keypoints' loss
            kp = kp.reshape(b, -1)  # [B, C*K*5]
            if self.kp_norm is not None:
                kp = self.kp_norm(kp)
            pooled = torch.cat([pooled, kp.reshape(b, c, -1)], dim=-1)
        pooled = pooled.reshape(b, -1)
        if self.proprio_dim:
            pooled = torch.cat([pooled, self.proprio(proprio[:, : self.proprio_dim])], dim=-1)
        return self.out(pooled)


class LowdimBackbone(nn.Module):
    """``state [B, S]`` + text ``[B, D_t]`` -> H_B ``[B, out_dim]``."""

    def __init__(self, state_dim: int, hidden: int, film_layers: int, text_dim: int, out_dim: int):
        super().__init__()
        self.inp = nn.Sequential(nn.Linear(state_dim, hidden), nn.Mish())
        self.layers = nn.ModuleList(nn.Linear(hidden, hidden) for _ in range(film_layers))
        self.films = nn.ModuleList(FiLM(text_dim, hidden) for _ in range(film_layers))
        self.out = nn.Linear(hidden, out_dim)

    def forward(self, state: torch.Tensor, text: torch.Tensor) -> torch.Tensor:
        h = self.inp(state)
        for layer, film in zip(self.layers, self.films, strict=True):
            h = h + torch.nn.functional.mish(film(layer(h), text))
        return self.out(h)
