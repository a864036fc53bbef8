"""Scene context aggregation: each object's latents attend to its scene's latents, with a residual.

z_agg = z_obj + MHA(q = LN(z_obj), k = v = LN(z_scene)), on the latent channels. Objects of one image
share that image's scene latents (chosen by `image_index`).
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["ContextAggregator"]


class ContextAggregator(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        if dim % heads:
            raise ValueError(f"latent_dim {dim} is not divisible by context_heads {heads}")
        self.ln_q = nn.LayerNorm(dim)
        self.ln_kv = nn.LayerNorm(dim)
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)

    def forward(self, z_obj: torch.Tensor, z_scene: torch.Tensor, image_index: torch.Tensor) -> torch.Tensor:
        """`z_obj` (B, L, D), `z_scene` (I, L_s, D), `image_index` (B,) -> (B, L, D)."""
        kv = self.ln_kv(z_scene)[image_index]  # (B, L_s, D)
        return z_obj + self.attn(self.ln_q(z_obj), kv, kv, need_weights=False)[0]
