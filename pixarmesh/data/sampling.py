"""Point sampling from depth maps: eroded masks, fixed-size index draws, and normals two ways.

Normals (`data.normal_estimator`): `depth_normals` differentiates the (smoothed) depth map and faces
every normal to the camera; `knn_normals` is the official PixARMesh code's estimate (OFF:
src/data/utils.py `estimate_point_cloud_normals`): Open3D `estimate_normals` with KNN-30 on the sampled
points themselves, left unoriented.
"""

from __future__ import annotations

import numpy as np

__all__ = ["erode3x3", "draw", "depth_normals", "knn_normals", "smooth_depth", "normal_scales", "KNN_NORMALS"]

KNN_NORMALS = 30  # the official code's `KDTreeSearchParamKNN(knn=30)`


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


def smooth_depth(depth: np.ndarray, size: int) -> np.ndarray:
    """(H, W) float32 mean of the valid depths in a size x size window (NaN stays NaN); size 1 = identity.

    Removes the staircase of the 8-bit packed depth (3.9 cm steps) before normals are estimated.
    """
    import cv2

    d = np.asarray(depth, np.float32)
    if size <= 1:
        return d
    ok = np.isfinite(d)
    num = cv2.boxFilter(np.where(ok, d, 0).astype(np.float32), -1, (size, size), normalize=False)
    den = cv2.boxFilter(ok.astype(np.float32), -1, (size, size), normalize=False)
    out = num / np.maximum(den, 1e-6)
    out[~ok] = np.nan
    return out


def normal_scales(width: int) -> tuple[int, int]:
    """(smoothing window, difference span) in pixels for an image `width` wide: (9, 2) at 648, (1, 1) at 96.

    Chosen on the toy world at 484 x 648: median |cos| to the true face normals 0.69 with neither,
    0.998 with these.
    """
    return 2 * (width // 160) + 1, max(1, width // 320)


def depth_normals(points_cv: np.ndarray, span: int = 1) -> np.ndarray:
    """(H, W, 3) unit normals of a camera-frame point map (H, W, 3) (NaN where invalid), facing the camera.

    Central differences over `span` pixels along rows and columns (one-pixel one-sided differences at
    borders and next to invalid pixels);
    pixels without a usable neighbour pair get the direction back to the camera.
    """
    p = np.asarray(points_cv, np.float64)
    dc = np.full_like(p, np.nan)
    dr = np.full_like(p, np.nan)
    k = int(span)
    dc[:, k:-k] = p[:, 2 * k:] - p[:, : -2 * k]
    dr[k:-k] = p[2 * k:] - p[: -2 * k]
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


def knn_normals(points: np.ndarray, k: int = KNN_NORMALS) -> np.ndarray:
    """(N, 3) float32 unit normals of a point cloud (N, 3) by Open3D `estimate_normals` (KNN-k).

    Each normal is that of the least-squares plane through the point's k nearest points (itself
    included); the sign is whatever Open3D returns, as in the official code (no orientation step).
    """
    import open3d as o3d

    p = np.asarray(points, np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"points must have shape (N, 3) with N > 0, got {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError(f"{int((~np.isfinite(p)).any(axis=1).sum())} point(s) have NaN or infinite coordinates")
    if k < 3:
        raise ValueError(f"a plane needs at least 3 neighbours, got k={k}")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    cloud.estimate_normals(search_param=o3d.geometry.KDTreeSearchParamKNN(knn=int(k)))
    return np.asarray(cloud.normals, np.float32)
