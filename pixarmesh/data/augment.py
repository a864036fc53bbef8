"""Scene normalization and training augmentation (yaw, scale via the bound b, shift, depth jitter).

The scene transform maps gravity-frame metres to the normalized frame:
``normalized = (R_y(yaw) p - centre) * scale``. It is computed from the observed depth points only
(never from ground-truth boxes): after the yaw, the points' AABB is centred and its largest half
extent scaled to the bound b; a training shift U(-s, s) per axis is then clipped so the
observations stay inside [-1, 1]^3 (the quantization range), and folded into `centre`. The same
transform moves object points, box corners and (rotation only) normals, so they stay consistent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pixarmesh.geometry.boxes import rotation_y

__all__ = ["SceneTransform", "fit_scene_transform", "transform_from_extent", "jitter_depth"]


@dataclass(frozen=True)
class SceneTransform:
    centre: np.ndarray  # (3,) in the yawed gravity frame, metres
    scale: float  # normalized units per metre
    yaw: float = 0.0  # radians about +Y, applied before centring

    @property
    def rotation(self) -> np.ndarray:
        return rotation_y(self.yaw)

    def points(self, p: np.ndarray) -> np.ndarray:
        """(N, 3) normalized points from gravity-frame points (N, 3)."""
        return (np.asarray(p, np.float64) @ self.rotation.T - self.centre) * self.scale

    def normals(self, n: np.ndarray) -> np.ndarray:
        """(N, 3) normals rotated with the scene (scale and shift leave directions alone)."""
        return np.asarray(n, np.float64) @ self.rotation.T

    def inverse_points(self, q: np.ndarray) -> np.ndarray:
        """(N, 3) gravity-frame metres from normalized points."""
        return (np.asarray(q, np.float64) / self.scale + self.centre) @ self.rotation

    def matrix(self) -> np.ndarray:
        """(4, 4) homogeneous form of `points`."""
        m = np.eye(4)
        m[:3, :3] = self.rotation * self.scale
        m[:3, 3] = -self.centre * self.scale
        return m


def fit_scene_transform(points: np.ndarray, bound: float, yaw: float = 0.0, shift: np.ndarray | None = None) -> SceneTransform:
    """Fit the normalization to observed gravity-frame points (N, 3): they end up inside [-bound, bound]^3.

    `shift` (3,) in normalized units is clipped per axis so the points stay inside [-1, 1].
    """
    p = np.asarray(points, np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"need observed points (N, 3) with N > 0, got shape {p.shape}")
    q = p @ rotation_y(yaw).T
    return transform_from_extent(q.min(axis=0), q.max(axis=0), bound, yaw, shift)


def transform_from_extent(lo, hi, bound: float, yaw: float = 0.0, shift: np.ndarray | None = None) -> SceneTransform:
    """The same fit from the AABB [lo, hi] of the points already turned by `yaw`."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    centre = (lo + hi) / 2
    half = float((hi - lo).max()) / 2
    if not half > 0:
        raise ValueError("observed points all coincide; cannot normalize the scene")
    scale = bound / half
    if shift is not None:
        ext = (hi - lo) / 2 * scale  # (3,) normalized half extents, the largest equals bound
        s = np.clip(np.asarray(shift, np.float64), -(1 - ext), 1 - ext)
        centre = centre - s / scale
    return SceneTransform(centre, scale, float(yaw))


def jitter_depth(depth: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """(H, W) float32 depth plus N(0, sigma) metres on valid pixels (finite, > 0); stays positive."""
    d = np.array(depth, np.float32, copy=True)
    ok = np.isfinite(d) & (d > 0)
    noise = rng.standard_normal(int(ok.sum()), dtype=np.float32) * np.float32(sigma)
    d[ok] = np.maximum(d[ok] + noise, np.float32(1e-3))
    return d
