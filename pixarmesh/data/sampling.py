"""Point sampling from depth maps: eroded masks, fixed-size index draws, normals from a depth map."""

from __future__ import annotations

import numpy as np

__all__ = ["erode3x3", "draw", "depth_normals"]


def erode3x3(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool mask eroded by a 3 x 3 square (pixels at the image border count as outside)."""
    import cv2

    m = np.asarray(mask, np.uint8)
    return cv2.erode(m, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)


def draw(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """(k,) int64 indices into range(n).

    n >= 8k: independent uniform draws (cheap; few repeats); k <= n < 8k: without replacement;
    n < k: every index once, then random repeats.
    """
    if n <= 0:
        raise ValueError("cannot draw from an empty set")
    if n >= 8 * k:  # fast path (a permutation of n costs ms): iid draws, expected repeats k / 2n <= 6 %
        return rng.integers(0, n, k, dtype=np.int64)
    if n >= k:
        return rng.choice(n, k, replace=False, shuffle=False).astype(np.int64)
    return np.concatenate([rng.permutation(n), rng.integers(0, n, k - n)]).astype(np.int64)


def depth_normals(points_cv: np.ndarray) -> np.ndarray:
    """(H, W, 3) unit normals of a camera-frame point map (H, W, 3) (NaN where invalid), facing the camera.

    Central differences along rows and columns (one-sided at borders and next to invalid pixels);
    pixels without a usable neighbour pair get the direction back to the camera.
    """
    p = np.asarray(points_cv, np.float64)
    dc = np.full_like(p, np.nan)
    dr = np.full_like(p, np.nan)
    dc[:, 1:-1] = p[:, 2:] - p[:, :-2]
    dr[1:-1] = p[2:] - p[:-2]
    for d, fwd, bwd in ((dc, (slice(None), slice(1, None)), (slice(None), slice(None, -1))),
                        (dr, (slice(1, None),), (slice(None, -1),))):
        one = np.full_like(p, np.nan)
        one[bwd] = p[fwd] - p[bwd]  # forward difference
        bad = ~np.isfinite(d).all(-1)
        d[bad] = one[bad]
        back = np.full_like(p, np.nan)
        back[fwd] = p[fwd] - p[bwd]  # backward difference
        bad = ~np.isfinite(d).all(-1)
        d[bad] = back[bad]
    n = np.cross(dc, dr)  # (H, W, 3)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    ok = np.isfinite(norm[..., 0]) & (norm[..., 0] > 1e-12)
    view = -p / np.maximum(np.linalg.norm(p, axis=-1, keepdims=True), 1e-12)  # toward the camera
    n = np.where(ok[..., None], n / np.where(ok[..., None], norm, 1), view)
    flip = np.einsum("hwc,hwc->hw", n, view) < 0
    n[flip] *= -1
    return n
