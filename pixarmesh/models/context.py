"""Scene context aggregation: each object's latents attend to its scene's latents, with a residual.

z_agg = z_obj + MHA(q = LN(z_obj), k = v = LN(z_scene)), on the latent channels; with
`model.context_norm` off (the released EdgeRunner) z_agg = z_obj + MHA(z_obj, z_scene, z_scene).
Objects of one image share that image's scene latents (chosen by `image_index`). With
`model.context_skip_first` (the released BPT) latent 0, Michelangelo's shape embedding, passes
unchanged and latents 1.. attend to the scene's latents 1.. only.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["ContextAggregator"]


class ContextAggregator(nn.Module):
    def __init__(self, cfg):
        """`cfg`: the ``model`` config section (`latent_dim`, `context_heads`, `context_norm`)."""
        super().__init__()
        dim, heads = cfg.latent_dim, cfg.context_heads
        if dim % heads:
            raise ValueError(f"latent_dim {dim} is not divisible by context_heads {heads}")
        self.ln_q = nn.LayerNorm(dim) if cfg.context_norm else None
        self.ln_kv = nn.LayerNorm(dim) if cfg.context_norm else None
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.skip = 1 if cfg.context_skip_first else 0

    def forward(self, z_obj: torch.Tensor, z_scene: torch.Tensor, image_index: torch.Tensor) -> torch.Tensor:
        """`z_obj` (B, L, D), `z_scene` (I, L_s, D), `image_index` (B,) -> (B, L, D)."""
        head, z = z_obj[:, :self.skip], z_obj[:, self.skip:]
        q, kv = z, z_scene[:, self.skip:]
        if self.ln_q is not None:
            q, kv = self.ln_q(q), self.ln_kv(kv)
        kv = kv[image_index]  # (B, L_s, D)
        return torch.cat([head, z + self.attn(q, kv, kv, need_weights=False)[0]], dim=1)
