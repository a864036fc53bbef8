"""Sinusoidal codes of token positions, to start coordinate-token embeddings from (`model.coordinate_init`).

A vertex or corner token stands for a position (a bin centre, a block, an offset). Randomly
initialised, its embedding and output row know nothing of that position, and a small model spends
most of a short run learning that bin 31 lies between bins 30 and 32. Starting both rows from a
multi-frequency sine/cosine code of the value gives neighbouring bins similar rows from step 0, and
lets the output layer score bins by how well the hidden state matches their code.

`coordinate_codes(values, dim, bins)`: values (n, k) in [-1, 1] -> (n, dim) codes. Each of the k
axes gets dim // k channels: sin and cos at frequencies spaced geometrically from pi/2 (half a
period over the whole range) to pi * bins / 2 (one period over two bins); channels left over stay 0. Rows
are scaled to the norm a N(0, 0.02^2) row has on average, so the usual initial logit scale is kept.
"""

from __future__ import annotations

import math

import torch

__all__ = ["coordinate_codes"]


def coordinate_codes(values: torch.Tensor, dim: int, bins: int, std: float = 0.02) -> torch.Tensor:
    """(n, dim) float32 codes of `values` (n, k) in [-1, 1]; `bins`: distinct values per axis."""
    values = torch.as_tensor(values, dtype=torch.float64)
    if values.ndim != 2:
        raise ValueError(f"values must have shape (n, k), got {tuple(values.shape)}")
    n, k = values.shape
    pairs = dim // k // 2  # sin/cos pairs per axis
    if pairs < 1:
        raise ValueError(f"an embedding of width {dim} has no room for codes of {k} axes")
    top = math.pi * max(bins, 2) / 2
    freqs = (math.pi / 2) * (top / (math.pi / 2)) ** (torch.arange(pairs, dtype=torch.float64) / max(pairs - 1, 1))
    ang = values[:, :, None] * freqs  # (n, k, pairs)
    code = torch.cat([ang.sin(), ang.cos()], dim=-1).reshape(n, k * 2 * pairs)  # (n, k * 2 * pairs)
    out = torch.zeros(n, dim, dtype=torch.float64)
    out[:, : code.shape[1]] = code
    out *= std * math.sqrt(dim) / out.norm(dim=1, keepdim=True)
    return out.float()
