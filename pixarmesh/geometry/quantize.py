"""Uniform quantization of [-1, 1] into N bins, as the reference implementations do it.

`q = clip(floor((x + 1) / 2 * N), 0, N - 1)`; dequantization returns the bin centre
`(q + 0.5) / N * 2 - 1`, so `quantize(dequantize(q)) == q` for every bin.

`quantize_nearest` is BPT's `discretize`: the nearest bin centre, `clip(round((x + 1) / 2 * N - 0.5))`
with numpy's round half to even. It differs from `quantize` only on bin edges with an odd upper bin
(`(x + 1) / 2 * N` an odd integer k gives k - 1, not k); both invert `dequantize`.

`quantize_float32` is EdgeRunner `meto`'s `Vertex` constructor: x rounded to float32, then
`min(int((x + 1) * N / 2), N - 1)` in float32. It differs from `quantize` only where float32 rounding
moves a coordinate across a bin edge (52 of the 75,093 coordinates of the meto reference inputs); it
inverts `dequantize` too.
"""

from __future__ import annotations

import numpy as np

__all__ = ["quantize", "quantize_nearest", "quantize_float32", "dequantize", "bin_size"]


def quantize(x: np.ndarray, n: int) -> np.ndarray:
    """Bin index in [0, n) of each coordinate in `x` (any shape); raises on NaN or inf."""
    x = np.asarray(x, dtype=np.float64)
    if not np.isfinite(x).all():
        bad = int((~np.isfinite(x)).sum())
        raise ValueError(f"cannot quantize: {bad} coordinate(s) are NaN or infinite")
    return np.clip(np.floor((x + 1.0) * 0.5 * n), 0, n - 1).astype(np.int64)


def quantize_nearest(x: np.ndarray, n: int) -> np.ndarray:
    """Bin index in [0, n) of the nearest bin centre of each coordinate, ties to even; raises on NaN or inf."""
    x = np.asarray(x, dtype=np.float64)
    if not np.isfinite(x).all():
        bad = int((~np.isfinite(x)).sum())
        raise ValueError(f"cannot quantize: {bad} coordinate(s) are NaN or infinite")
    # the reference's operation order: (x - lo) / (hi - lo) * n - 0.5, then np.round (half to even)
    return np.clip(np.round((x + 1.0) / 2.0 * n - 0.5), 0, n - 1).astype(np.int64)


def quantize_float32(x: np.ndarray, n: int) -> np.ndarray:
    """Bin index in [0, n) of each coordinate, computed in float32 and truncated as meto does; raises on
    NaN or inf. Clipped below too (meto clamps only above: the same on [-1, 1])."""
    x = np.asarray(x, dtype=np.float64)
    if not np.isfinite(x).all():
        bad = int((~np.isfinite(x)).sum())
        raise ValueError(f"cannot quantize: {bad} coordinate(s) are NaN or infinite")
    x = x.astype(np.float32)  # pybind11 hands meto float32
    q = np.trunc((x + np.float32(1)) * np.float32(n) / np.float32(2))
    return np.clip(q, 0, n - 1).astype(np.int64)


def dequantize(q: np.ndarray, n: int) -> np.ndarray:
    """Centre of bin `q` in [-1, 1] (float64, same shape as `q`)."""
    return (np.asarray(q, dtype=np.float64) + 0.5) / n * 2.0 - 1.0


def bin_size(n: int) -> float:
    """Width of one bin: 2 / n."""
    return 2.0 / n
