"""Pixel-aligned point-cloud encoder: points (+ image features at their pixels) -> latent tokens.

Per point: Fourier features of xyz (F frequencies 2^k * pi per axis, sin and cos, plus xyz itself:
3 + 6F = 51 dims for F = 8), plus the normal when the data has normals, -> Linear(width). With
`image_features`, the DINOv2 feature map is sampled bilinearly at the point's pixel
(`grid_sample(align_corners=False)` on the padded image's normalized uv, outside the map: the border
value or zeros, `model.grid_padding`) and added through a learned Linear(C_img -> width). Then
LayerNorm.

Learned queries (num_latents, width) read the point features through one cross-attention block with
a GEGLU feed-forward, optional self-attention layers follow (0 EdgeRunner, 8 BPT), and a final
[LayerNorm +] Linear(width -> latent_dim) gives the latent code (B, num_latents, latent_dim).
The encoder takes the ``model`` config section; `model.encoder_kv_norm` and `model.encoder_out_norm`
drop the cross-attention's LayerNorm on the points and the output LayerNorm (the released
EdgeRunner encoder has neither: one LayerNorm on the point features in all).

The released BPT encoder (Michelangelo's perceiver, official-weights.md §3.4) is the same tree under
four more switches: `model.fourier_include_pi` off (frequencies 2^k), `model.encoder_ff: gelu` (plain
GELU MLPs), `model.encoder_kv_norm` off (its one LayerNorm on the points is ``ln_in``) and
`model.latent_proj` off (the condition is the 768-d output of ``ln_out``, Michelangelo's ``ln_post``).
Its attention has no q/k/v biases; the importer fills ``in_proj_bias`` with zeros, which is exact.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from pixarmesh.models.decoder import MLP

__all__ = ["FourierEmbedding", "PointEncoder", "AttentionBlock", "sample_image_features"]


class FourierEmbedding(nn.Module):
    """xyz (..., 3) -> (..., 3 + 6F): [xyz, sin(2^k pi x), cos(2^k pi x)] per axis and frequency
    (without the pi when `include_pi` is off, as Michelangelo's embedder)."""

    def __init__(self, frequencies: int, include_pi: bool = True):
        super().__init__()
        freqs = 2.0 ** torch.arange(frequencies)
        self.register_buffer("freqs", freqs * math.pi if include_pi else freqs, persistent=False)
        self.out_dim = 3 + 6 * frequencies

    def forward(self, xyz: torch.Tensor) -> torch.Tensor:
        ang = (xyz[..., :, None] * self.freqs.to(xyz.dtype)).flatten(-2)  # (..., 3F) axis-major
        return torch.cat([xyz, ang.sin(), ang.cos()], dim=-1)


def sample_image_features(feat: torch.Tensor, image_index: torch.Tensor, uv: torch.Tensor,
                          padding: str = "border") -> torch.Tensor:
    """Bilinear features (B, N, C) at `uv` (B, N, 2) in [-1, 1] from `feat` (I, C, h, w) of each row's image."""
    grid = uv[:, :, None, :].to(feat.dtype)  # (B, N, 1, 2)
    rows = feat[image_index]  # (B, C, h, w)
    out = F.grid_sample(rows, grid, mode="bilinear", padding_mode=padding, align_corners=False)  # (B, C, N, 1)
    return out[..., 0].transpose(1, 2)  # (B, N, C)


class AttentionBlock(nn.Module):
    """Pre-LN (cross- or self-) attention + feed-forward: x = x + attn(LN x, LN kv); x = x + ff(LN x).

    The feed-forward is the decoder's `MLP` with GELU: gated (``geglu``) or plain (``gelu``)."""

    def __init__(self, d: int, heads: int, ff_ratio: float, cross: bool, kv_norm: bool = True, ff: str = "geglu"):
        super().__init__()
        self.cross = cross
        self.ln_q = nn.LayerNorm(d)
        self.ln_kv = nn.LayerNorm(d) if cross and kv_norm else None
        self.attn = nn.MultiheadAttention(d, heads, batch_first=True)
        self.ln_ff = nn.LayerNorm(d)
        self.ff = MLP(d, ff, "gelu", ff_ratio, 0.0)

    def forward(self, x: torch.Tensor, kv: torch.Tensor | None = None) -> torch.Tensor:
        q = self.ln_q(x)
        if not self.cross:
            kv = q
        elif self.ln_kv is not None:
            kv = self.ln_kv(kv)
        x = x + self.attn(q, kv, kv, need_weights=False)[0]
        return x + self.ff(self.ln_ff(x))


class PointEncoder(nn.Module):
    def __init__(self, cfg, normals: bool = False):
        """`cfg`: the ``model`` config section (`ModelConfig`); `normals`: points carry normals (data.point_normals)."""
        super().__init__()
        width, heads, ratio = cfg.encoder_width, cfg.encoder_heads, cfg.encoder_ff_ratio
        self.fourier = FourierEmbedding(cfg.fourier_frequencies, cfg.fourier_include_pi)
        self.normals = normals
        self.grid_padding = cfg.grid_padding
        self.input_proj = nn.Linear(self.fourier.out_dim + (3 if normals else 0), width)
        self.image_proj = nn.Linear(cfg.image_channels, width) if cfg.image_features else None
        self.ln_in = nn.LayerNorm(width)
        self.queries = nn.Parameter(torch.randn(cfg.num_latents, width) * 0.02)
        ff = cfg.encoder_ff
        self.cross = AttentionBlock(width, heads, ratio, cross=True, kv_norm=cfg.encoder_kv_norm, ff=ff)
        self.layers = nn.ModuleList(AttentionBlock(width, heads, ratio, cross=False, ff=ff)
                                    for _ in range(cfg.encoder_self_layers))
        self.ln_out = nn.LayerNorm(width) if cfg.encoder_out_norm else None
        self.latent_proj = nn.Linear(width, cfg.latent_dim) if cfg.latent_proj else None

    def forward(self, points: torch.Tensor, normals: torch.Tensor | None = None,
                image_feat: torch.Tensor | None = None, image_index: torch.Tensor | None = None,
                uv: torch.Tensor | None = None) -> torch.Tensor:
        """`points` (B, N, 3) [+ `normals` (B, N, 3)], image map (I, C, h, w) + index (B,) + uv (B, N, 2)
        -> latents (B, num_latents, latent_dim)."""
        f = self.fourier(points)  # (B, N, 51)
        if self.normals:
            if normals is None:  # callers that have no normals (PixARMesh.encode requires them for objects and scene)
                normals = torch.zeros_like(points)
            f = torch.cat([f, normals.to(f.dtype)], dim=-1)  # (B, N, 54)
        x = self.input_proj(f)  # (B, N, W)
        if self.image_proj is not None:
            if image_feat is None or uv is None or image_index is None:
                raise ValueError("image_features is on: the encoder needs the image feature map, uv and image_index")
            feat = sample_image_features(image_feat, image_index, uv, self.grid_padding)
            x = x + self.image_proj(feat.to(x.dtype))
        x = self.ln_in(x)
        q = self.queries.to(x.dtype).expand(points.shape[0], -1, -1)  # (B, L, W)
        z = self.cross(q, x)
        for layer in self.layers:
            z = layer(z)
        if self.ln_out is not None:
            z = self.ln_out(z)
        return self.latent_proj(z) if self.latent_proj is not None else z  # (B, L, latent_dim)
