"""Mesh primitives for the toy world: boxes, frusta (cylinders, cones), part merging, SDF meshing.

Every primitive returns (vertices (V, 3) float64, faces (F, 3) int64) with outward-facing triangles.
`sdf_mesh` runs marching cubes (scikit-image) over a signed distance function to make the
high-poly variants that give preprocessing real work.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["box", "frustum", "merge", "sdf_mesh", "sdf_round_box", "Mesh"]

Mesh = tuple[np.ndarray, np.ndarray]

# the 8 corners of the unit cube [0, 1]^3 (bit 0 = x, bit 1 = y, bit 2 = z) and its 12 outward triangles
_CUBE_V = np.array([[i & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], dtype=np.float64)
_CUBE_F = np.array([
    [0, 2, 3], [0, 3, 1],  # z = 0 (normal -z)
    [4, 5, 7], [4, 7, 6],  # z = 1
    [0, 1, 5], [0, 5, 4],  # y = 0
    [2, 6, 7], [2, 7, 3],  # y = 1
    [0, 4, 6], [0, 6, 2],  # x = 0
    [1, 3, 7], [1, 7, 5],  # x = 1
], dtype=np.int64)


def box(lo, hi) -> Mesh:
    """Axis-aligned box [lo, hi] (8 vertices, 12 faces)."""
    lo = np.asarray(lo, np.float64)
    hi = np.asarray(hi, np.float64)
    return lo + _CUBE_V * (hi - lo), _CUBE_F.copy()


def frustum(center_xz, y0: float, y1: float, r0: float, r1: float, sections: int = 12) -> Mesh:
    """Capped frustum about the vertical axis through `center_xz`, radius r0 at y0 and r1 at y1.

    r1 = 0 gives a cone (apex), r0 = r1 a cylinder.
    """
    a = np.linspace(0, 2 * np.pi, sections, endpoint=False)
    cx, cz = center_xz
    ring = np.stack([np.cos(a), np.zeros_like(a), -np.sin(a)], axis=1)  # counter-clockwise seen from +Y
    bottom = ring * r0 + [cx, y0, cz]
    top = ring * r1 + [cx, y1, cz]
    n = sections
    i = np.arange(n)
    j = (i + 1) % n
    if r1 == 0:  # cone: bottom ring, apex, bottom centre
        v = np.concatenate([bottom, [[cx, y1, cz], [cx, y0, cz]]])
        f = np.concatenate([np.stack([i, j, np.full(n, n)], 1), np.stack([np.full(n, n + 1), j, i], 1)])
        return v, f.astype(np.int64)
    v = np.concatenate([bottom, top, [[cx, y0, cz], [cx, y1, cz]]])
    side = np.concatenate([np.stack([i, j, n + j], 1), np.stack([i, n + j, n + i], 1)])
    cap_bottom = np.stack([np.full(n, 2 * n), j, i], 1)
    cap_top = np.stack([np.full(n, 2 * n + 1), n + i, n + j], 1)
    f = np.concatenate([side, cap_bottom, cap_top])
    return v, f.astype(np.int64)


def merge(parts: list[Mesh]) -> Mesh:
    """One mesh from several parts (vertex indices offset, nothing welded)."""
    vs, fs, off = [], [], 0
    for v, f in parts:
        vs.append(v)
        fs.append(f + off)
        off += len(v)
    return np.concatenate(vs), np.concatenate(fs)


def sdf_round_box(center, half, radius: float) -> Callable[[np.ndarray], np.ndarray]:
    """Signed distance (N,) of points (N, 3) to a box of half extents `half` with rounded edges."""
    center = np.asarray(center, np.float64)
    inner = np.asarray(half, np.float64) - radius

    def sdf(p: np.ndarray) -> np.ndarray:
        q = np.abs(p - center) - inner
        outside = np.linalg.norm(np.maximum(q, 0), axis=-1)
        inside = np.minimum(q.max(axis=-1), 0)
        return outside + inside - radius

    return sdf


def sdf_mesh(sdf: Callable[[np.ndarray], np.ndarray], lo, hi, resolution: int = 40) -> Mesh:
    """Marching-cubes mesh of the zero level set of `sdf` inside the box [lo, hi] (padded by one cell)."""
    from skimage.measure import marching_cubes

    lo = np.asarray(lo, np.float64)
    hi = np.asarray(hi, np.float64)
    step = (hi - lo).max() / resolution
    lo, hi = lo - 1.5 * step, hi + 1.5 * step
    axes = [np.arange(lo[k], hi[k] + step / 2, step) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)  # (X, Y, Z, 3)
    values = sdf(grid.reshape(-1, 3)).reshape(grid.shape[:3])
    verts, faces, _, _ = marching_cubes(values, level=0.0, spacing=(step, step, step))
    return verts + lo, faces.astype(np.int64)  # already outward for an SDF that is negative inside
