"""High-poly test shapes: marching cubes (scikit-image) of analytic signed distance functions.

Used by the preprocessing tests and benchmark as stand-ins for scanned/high-poly assets. Each shape is
a closed, smooth surface; `resolution` (grid samples per axis) sets the face count (roughly
`6 * resolution**2` for a sphere filling the grid).
"""

from __future__ import annotations

import numpy as np

__all__ = ["SDF_SHAPES", "sdf_mesh"]


def _sphere(p: np.ndarray) -> np.ndarray:  # p (..., 3) -> (...)
    return np.linalg.norm(p, axis=-1) - 0.8


def _rounded_box(p: np.ndarray) -> np.ndarray:
    half, radius = np.array([0.7, 0.45, 0.35]), 0.15
    q = np.abs(p) - (half - radius)
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0.0)
    return outside + inside - radius


def _torus(p: np.ndarray) -> np.ndarray:
    major, minor = 0.6, 0.25
    ring = np.linalg.norm(p[..., [0, 2]], axis=-1) - major
    return np.hypot(ring, p[..., 1]) - minor


SDF_SHAPES = {"sphere": _sphere, "rounded_box": _rounded_box, "torus": _torus}


def sdf_mesh(name: str, resolution: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, faces (F, 3) int64) of shape `name` sampled on a `resolution`^3 grid."""
    from skimage.measure import marching_cubes

    if name not in SDF_SHAPES:
        raise ValueError(f"unknown SDF shape {name!r}; available: {', '.join(sorted(SDF_SHAPES))}")
    xs = np.linspace(-1.0, 1.0, resolution)
    grid = np.stack(np.meshgrid(xs, xs, xs, indexing="ij"), axis=-1)  # (R, R, R, 3)
    field = SDF_SHAPES[name](grid)  # (R, R, R)
    step = xs[1] - xs[0]
    verts, faces, _, _ = marching_cubes(field, level=0.0, spacing=(step, step, step))
    verts = verts.astype(np.float64) - 1.0  # grid index space -> [-1, 1]
    return verts, faces.astype(np.int64)
