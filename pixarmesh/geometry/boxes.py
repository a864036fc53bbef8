"""Box geometry for poses: corner order, box fits (mesh frame -> scene frame) and oriented-box IoU.

Corner order (DESIGN §3), in the box's own axes, (x, y, z) each at its min or max:

    0 (max,max,min)  1 (min,max,min)  2 (min,min,min)  3 (max,min,min)
    4 (max,max,max)  5 (min,max,max)  6 (min,min,max)  7 (max,min,max)

Boxes are gravity-aligned: the only rotation is a yaw about +Y,
`R_y(yaw) = [[c, 0, s], [0, 1, 0], [-s, 0, c]]`.

- `aabb_corners`, `box_corners`: the 8 corners of an axis-aligned / yawed box;
- `box_params`: (center, size, yaw) back from 8 corners;
- `transform_points`: apply a (4, 4) transform to (N, 3) points;
- `fit_box_transform`: the gravity-aligned fit (yaw, three scales, translation) of DESIGN §3 that
  maps a mesh's local corners onto predicted scene corners;
- `fit_affine_transform`: the plain least-squares affine fit of the paper's equation;
- `grow_box_to_points`: the smallest box with the same yaw that holds a box and (a central quantile
  range of) points on the object's visible surface;
- `box_iou`: exact IoU of two gravity-aligned oriented boxes (XZ footprint intersection times
  Y overlap), with a small convex-polygon clipper.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CORNER_SIGNS", "aabb_corners", "box_corners", "box_params", "rotation_y", "transform_points",
           "fit_box_transform", "fit_affine_transform", "check_grow_quantile", "grow_box_to_points", "box_iou", "box_volume", "polygon_area",
           "convex_hull_2d", "clip_convex_polygons"]

# (8, 3): +1 where the corner takes the max of that axis, 0 where it takes the min
CORNER_SIGNS = np.array([
    [1, 1, 0], [0, 1, 0], [0, 0, 0], [1, 0, 0],
    [1, 1, 1], [0, 1, 1], [0, 0, 1], [1, 0, 1],
], dtype=np.float64)

_EPS = 1e-12


def aabb_corners(lo, hi) -> np.ndarray:
    """(8, 3) float64 corners of the axis-aligned box [lo, hi] in the DESIGN corner order."""
    lo = np.asarray(lo, dtype=np.float64).reshape(3)
    hi = np.asarray(hi, dtype=np.float64).reshape(3)
    return lo + CORNER_SIGNS * (hi - lo)


def rotation_y(yaw: float) -> np.ndarray:
    """(3, 3) rotation by `yaw` radians about +Y: [[c, 0, s], [0, 1, 0], [-s, 0, c]]."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def box_corners(center, size, yaw: float = 0.0) -> np.ndarray:
    """(8, 3) corners of a gravity-aligned box: full extents `size` (3,), yawed about +Y, at `center`."""
    center = np.asarray(center, dtype=np.float64).reshape(3)
    half = np.asarray(size, dtype=np.float64).reshape(3) / 2
    local = aabb_corners(-half, half)  # (8, 3)
    return local @ rotation_y(yaw).T + center


def transform_points(transform, points) -> np.ndarray:
    """(N, 3) points mapped by the (4, 4) homogeneous `transform` (last row assumed [0, 0, 0, 1])."""
    t = np.asarray(transform, dtype=np.float64)
    if t.shape != (4, 4):
        raise ValueError(f"transform must have shape (4, 4), got {t.shape}")
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {p.shape}")
    return p @ t[:3, :3].T + t[:3, 3]


def _check_corners(corners, what: str) -> np.ndarray:
    c = np.asarray(corners, dtype=np.float64)
    if c.shape == (24,):
        c = c.reshape(8, 3)
    if c.shape != (8, 3):
        raise ValueError(f"{what} must have shape (8, 3), got {c.shape}")
    if not np.isfinite(c).all():
        raise ValueError(f"{what} contain NaN or infinite values")
    return c


def fit_box_transform(local_corners, scene_corners) -> np.ndarray:
    """(4, 4) gravity-aligned transform T = [R_y(θ)·diag(s) | t] with T(local) ≈ scene.

    DESIGN §3: centre both corner sets; the XZ least squares gives A = R_y(θ)·diag(sx, sz) =
    [[a, b], [c, d]], so sx = hypot(a, c), sz = hypot(b, d) and θ is the circular mean of
    atan2(-c, a) and atan2(b, d) (weighted by each axis's squared scene extent, so a thin box's
    short axis does not spoil the yaw); sy is the 1-D least squares on Y; t = μQ − R_y(θ)(s ⊙ μP).
    An axis along which the local box is flat (no extent) gets scale 1 and does not vote on θ.
    """
    p = _check_corners(local_corners, "local corners")
    q = _check_corners(scene_corners, "scene corners")
    mu_p, mu_q = p.mean(axis=0), q.mean(axis=0)
    pc, qc = p - mu_p, q - mu_q  # (8, 3) centred
    pxz, qxz = pc[:, [0, 2]], qc[:, [0, 2]]  # (8, 2)
    # qxz ≈ pxz @ A.T  ->  A.T = lstsq(pxz, qxz)
    at, *_ = np.linalg.lstsq(pxz, qxz, rcond=None)
    (a, b), (c, d) = at.T  # A = [[a, b], [c, d]]
    extent = np.ptp(pc, axis=0)  # (3,)
    flat = extent < 1e-9 * max(1.0, float(extent.max()))
    sx, sz = np.hypot(a, c), np.hypot(b, d)
    # circular mean of the two yaw estimates, each weighted by its squared scene extent (s · extent)²:
    # the angle read off a short axis is the noisier one (equal weights for equal extents)
    votes, weights = [], []
    if not flat[0] and sx > _EPS:
        votes.append(np.arctan2(-c, a))
        weights.append((sx * extent[0]) ** 2)
    if not flat[2] and sz > _EPS:
        votes.append(np.arctan2(b, d))
        weights.append((sz * extent[2]) ** 2)
    w = np.asarray(weights)
    theta = float(np.arctan2(w @ np.sin(votes), w @ np.cos(votes))) if votes else 0.0
    py, qy = pc[:, 1], qc[:, 1]
    sy = float(py @ qy / (py @ py)) if not flat[1] else 1.0
    scale = np.array([1.0 if flat[0] else sx, sy, 1.0 if flat[2] else sz])
    rot = rotation_y(theta)
    out = np.eye(4)
    out[:3, :3] = rot * scale  # R @ diag(s)
    out[:3, 3] = mu_q - rot @ (scale * mu_p)
    return out


def fit_affine_transform(local_points, scene_points) -> np.ndarray:
    """(4, 4) least-squares affine map: argmin_T Σ ‖T(p_i) − q_i‖² (the paper's box-fit equation)."""
    p = np.asarray(local_points, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(scene_points, dtype=np.float64).reshape(-1, 3)
    if p.shape != q.shape or len(p) < 4:
        raise ValueError(f"need matching point sets of at least 4 points, got {p.shape} and {q.shape}")
    ph = np.concatenate([p, np.ones((len(p), 1))], axis=1)  # (N, 4)
    x, *_ = np.linalg.lstsq(ph, q, rcond=None)  # (4, 3)
    out = np.eye(4)
    out[:3, :3] = x[:3].T
    out[:3, 3] = x[3]
    return out


_UNIT_CORNERS = aabb_corners([-0.5] * 3, [0.5] * 3)


def box_params(corners) -> tuple[np.ndarray, np.ndarray, float]:
    """(center (3,), size (3,), yaw) of the gravity-aligned box best fitting 8 corners."""
    t = fit_box_transform(_UNIT_CORNERS, corners)
    size = np.linalg.norm(t[:3, :3], axis=0)  # columns of R·diag(s)
    yaw = float(np.arctan2(t[0, 2], t[2, 2]) if size[0] < _EPS else np.arctan2(-t[2, 0], t[0, 0]))
    return t[:3, 3].copy(), size, yaw


def check_grow_quantile(quantile: float) -> None:
    """ValueError unless `quantile` is a valid `grow_box_to_points` quantile, in [0, 0.5)."""
    if not 0.0 <= quantile < 0.5:
        raise ValueError(f"grow_boxes is a quantile in [0, 0.5), got {quantile}")


def grow_box_to_points(corners, points, quantile: float = 0.0) -> np.ndarray:
    """(8, 3) corners of the box fitted to `corners` (8, 3), grown along its own axes to hold `points` (N, 3).

    The points are observed on the object's surface, so its box holds them. In the fitted box's frame
    (same centre and yaw) each axis's range becomes the union of the box's range and the points'
    range between their `quantile` and `1 - quantile` quantiles (0: all points; a little more is
    robust to mask and depth outliers). Yaw is kept; a box never shrinks. No points: the fitted box.
    """
    check_grow_quantile(quantile)
    centre, size, yaw = box_params(_check_corners(corners, "corners"))
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return box_corners(centre, size, yaw)
    rot = rotation_y(yaw)
    local = (p - centre) @ rot  # (N, 3) in the box's axes: R^T (p - centre)
    lo = np.minimum(-size / 2, np.quantile(local, quantile, axis=0))
    hi = np.maximum(size / 2, np.quantile(local, 1.0 - quantile, axis=0))
    return box_corners(centre + rot @ ((lo + hi) / 2), hi - lo, yaw)


# --- IoU --------------------------------------------------------------------------------------------

def polygon_area(poly: np.ndarray) -> float:
    """Signed area (shoelace) of a 2-D polygon (K, 2); positive when counter-clockwise."""
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def convex_hull_2d(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull (K, 2) of 2-D points (N, 2) (Andrew's monotone chain)."""
    pts = sorted(set(map(tuple, np.asarray(points, dtype=np.float64).tolist())))
    if len(pts) < 3:
        return np.asarray(pts, dtype=np.float64).reshape(-1, 2)

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.asarray(lower[:-1] + upper[:-1], dtype=np.float64)


def clip_convex_polygons(subject: np.ndarray, clip: np.ndarray) -> np.ndarray:
    """Intersection (K, 2) of two counter-clockwise convex polygons (Sutherland–Hodgman)."""
    out = np.asarray(subject, dtype=np.float64)
    clip = np.asarray(clip, dtype=np.float64)
    n = len(clip)
    for i in range(n):
        if len(out) == 0:
            break
        a, b = clip[i], clip[(i + 1) % n]
        edge = b - a
        # side > 0: left of the edge a->b, i.e. inside a CCW polygon
        side = edge[0] * (out[:, 1] - a[1]) - edge[1] * (out[:, 0] - a[0])  # (K,)
        kept = []
        for j in range(len(out)):
            cur, nxt = out[j], out[(j + 1) % len(out)]
            sc, sn = side[j], side[(j + 1) % len(out)]
            if sc >= 0:
                kept.append(cur)
            if (sc >= 0) != (sn >= 0):
                kept.append(cur + (nxt - cur) * (sc / (sc - sn)))
        out = np.asarray(kept, dtype=np.float64).reshape(-1, 2)
    return out


def _footprint_and_height(corners: np.ndarray) -> tuple[np.ndarray, float, float]:
    hull = convex_hull_2d(corners[:, [0, 2]])  # (K, 2) in (x, z)
    return hull, float(corners[:, 1].min()), float(corners[:, 1].max())


def box_volume(corners) -> float:
    """Volume of a gravity-aligned box given by its 8 corners: footprint area times height."""
    c = _check_corners(corners, "box corners")
    hull, lo, hi = _footprint_and_height(c)
    return abs(polygon_area(hull)) * (hi - lo)


def box_iou(corners_a, corners_b) -> float:
    """Exact IoU of two gravity-aligned oriented boxes given as (8, 3) corners (0 if both are empty)."""
    a = _check_corners(corners_a, "box A corners")
    b = _check_corners(corners_b, "box B corners")
    ha, a_lo, a_hi = _footprint_and_height(a)
    hb, b_lo, b_hi = _footprint_and_height(b)
    vol_a = abs(polygon_area(ha)) * (a_hi - a_lo)
    vol_b = abs(polygon_area(hb)) * (b_hi - b_lo)
    dy = min(a_hi, b_hi) - max(a_lo, b_lo)
    if dy <= 0 or len(ha) < 3 or len(hb) < 3:
        return 0.0
    inter = abs(polygon_area(clip_convex_polygons(ha, hb))) * dy
    union = vol_a + vol_b - inter
    return float(min(1.0, max(0.0, inter / union))) if union > _EPS else 0.0
