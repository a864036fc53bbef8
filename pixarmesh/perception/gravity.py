"""Camera pitch and roll from the floor plane, and statistical outlier removal of object points (open3d).

The floor is found by RANSAC plane fits (open3d `segment_plane`) on the back-projected depth points in
the OpenCV camera frame: up to `max_planes` planes are peeled off one after another; each plane's
normal is turned towards the camera, and a plane counts as floor when that normal is within
`max_tilt_deg` of the camera's up direction (0, -1, 0) (the camera is on its upper side: the plane is
below the camera; a ceiling's normal points down and a wall's sideways). The floor is the candidate
with the most inliers; its plane is then refined by least squares on its inliers.

The floor normal n (unit, pointing up) written in the flipped camera frame (x left, y up, z forward;
`geometry.camera.FLIP`) is the gravity frame's Y axis seen from the camera, i.e. the second column of
``rect_inv`` (gravity -> flipped camera). With ``rect_inv = R_z(roll) R_x(pitch)``,

    R_x(p) = [[1, 0, 0], [0, cos p, sin p], [0, -sin p, cos p]],
    R_z(r) = [[cos r, -sin r, 0], [sin r, cos r, 0], [0, 0, 1]],

the second column is (-sin r cos p, cos r cos p, -sin p), so pitch = asin(-n_z) (> 0: looking down,
as in `camera_from_pose`) and roll = atan2(-n_x, n_y). The gravity frame's yaw is that of the camera
(its Z axis is the optical axis made horizontal). For a single photo there is no world frame: the
world is taken to be the gravity frame itself, with its origin at the camera centre, so
``wrd2cam_rect`` is the identity and ``gravity_from_camera(I, rect_inv)`` maps camera points to it.

When no floor is found a `GravityWarning` is issued and pitch = roll = 0 (``rect_inv`` = identity).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from pixarmesh.geometry.camera import FLIP, backproject, gravity_from_camera

__all__ = ["GravityWarning", "Gravity", "FloorSettings", "rect_from_pitch_roll", "pitch_roll_from_rect",
           "rect_from_up", "fit_floor", "estimate_gravity", "statistical_inliers"]

CAMERA_UP = np.array([0.0, -1.0, 0.0])  # image "up" in the OpenCV camera frame


class GravityWarning(UserWarning):
    """No floor plane was found: pitch and roll are set to zero."""


@dataclass(frozen=True)
class FloorSettings:
    distance: float = 0.04  # RANSAC inlier distance (metres)
    max_tilt_deg: float = 50.0  # largest angle between the floor normal and the camera's up direction
    max_planes: int = 4  # planes peeled off by RANSAC
    min_fraction: float = 0.03  # a floor holds at least this fraction of the points ...
    min_points: int = 200  # ... and at least this many
    iterations: int = 1000  # RANSAC iterations per plane
    max_points: int = 60000  # points subsampled for the fit
    seed: int = 0


@dataclass
class Gravity:
    pitch_deg: float
    roll_deg: float
    rect_inv: np.ndarray  # (3, 3) gravity -> flipped camera
    wrd2cam_rect: np.ndarray  # (4, 4) identity: the gravity frame is the world (origin at the camera)
    floor_found: bool
    floor_normal: np.ndarray | None = None  # (3,) unit, OpenCV camera frame, pointing up
    camera_height: float | None = None  # distance from the camera centre to the floor plane (metres)
    floor_inliers: int = 0  # RANSAC inliers of the floor among the fitted points
    fitted_points: int = 0
    message: str = ""

    def to_json(self) -> dict:
        rectify = gravity_from_camera(self.wrd2cam_rect, self.rect_inv)  # (4, 4) OpenCV camera -> gravity
        return {"pitch_deg": self.pitch_deg, "roll_deg": self.roll_deg, "rect_inv": self.rect_inv.tolist(),
                "wrd2cam_rect": self.wrd2cam_rect.tolist(), "camera_to_gravity": rectify[:3, :3].tolist(),
                "floor_found": self.floor_found,
                "floor_normal_cv": None if self.floor_normal is None else self.floor_normal.tolist(),
                "camera_height": self.camera_height, "floor_inliers": self.floor_inliers,
                "fitted_points": self.fitted_points, "message": self.message}


def rect_from_pitch_roll(pitch: float, roll: float) -> np.ndarray:
    """(3, 3) rect_inv = R_z(roll) R_x(pitch) (radians)."""
    cp, sp, cr, sr = math.cos(pitch), math.sin(pitch), math.cos(roll), math.sin(roll)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cp, sp], [0.0, -sp, cp]])
    rz = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
    return rz @ rx


def pitch_roll_from_rect(rect_inv) -> tuple[float, float]:
    """(pitch, roll) radians of a rect_inv, from its second column (gravity up in the flipped camera)."""
    up = np.asarray(rect_inv, np.float64).reshape(3, 3)[:, 1]
    up = up / np.linalg.norm(up)
    return math.asin(float(np.clip(-up[2], -1.0, 1.0))), math.atan2(-up[0], up[1])


def rect_from_up(normal_cv) -> np.ndarray:
    """(3, 3) rect_inv whose gravity Y axis is the up direction `normal_cv` (3,) given in the OpenCV frame."""
    n = FLIP @ np.asarray(normal_cv, np.float64).reshape(3)
    pitch, roll = pitch_roll_from_rect(np.stack([np.zeros(3), n, np.zeros(3)], axis=1))
    return rect_from_pitch_roll(pitch, roll)


def _plane_lstsq(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Unit normal n (3,) and offset d of the least-squares plane n.p + d = 0 of points (N, 3)."""
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    n = vt[-1]
    return n, -float(n @ c)


def _towards_camera(n: np.ndarray, d: float) -> tuple[np.ndarray, float]:
    """The plane (n, d) oriented so the camera centre (origin) is on its positive side (d > 0)."""
    return (-n, -d) if d < 0 else (n, d)


def fit_floor(points_cv: np.ndarray, settings: FloorSettings = FloorSettings()):
    """(normal (3,) up, offset d > 0, inlier indices into points_cv) of the floor, or None (module docstring)."""
    import open3d as o3d

    pts = np.asarray(points_cv, np.float64).reshape(-1, 3)
    pts_idx = np.flatnonzero(np.isfinite(pts).all(axis=1))
    rng = np.random.default_rng(settings.seed)
    if len(pts_idx) > settings.max_points:
        pts_idx = np.sort(rng.choice(pts_idx, settings.max_points, replace=False))
    need = max(settings.min_points, int(math.ceil(settings.min_fraction * len(pts_idx))))
    if len(pts_idx) < max(need, 3):
        return None
    o3d.utility.random.seed(int(settings.seed))
    cos_tilt = math.cos(math.radians(settings.max_tilt_deg))
    remaining = pts_idx
    best = None
    for _ in range(settings.max_planes):
        if len(remaining) < need:
            break
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[remaining]))
        plane, inl = pcd.segment_plane(settings.distance, 3, settings.iterations)
        inl = np.asarray(inl, np.int64)
        if len(inl) < need:
            break
        n = np.asarray(plane[:3], np.float64)
        norm = np.linalg.norm(n)
        n, d = _towards_camera(n / norm, float(plane[3]) / norm)
        if n @ CAMERA_UP >= cos_tilt and (best is None or len(inl) > len(best)):
            best = remaining[inl]
        remaining = np.delete(remaining, inl)
    if best is None:
        return None
    n, d = _towards_camera(*_plane_lstsq(pts[best]))
    for _ in range(2):  # refine: re-collect inliers of the least-squares plane among the fitted points
        inl = pts_idx[np.abs(pts[pts_idx] @ n + d) <= settings.distance]
        if len(inl) < 3:
            break
        n, d = _towards_camera(*_plane_lstsq(pts[inl]))
        best = inl
    return n, d, best


def estimate_gravity(depth: np.ndarray, K: np.ndarray, settings: FloorSettings = FloorSettings(),
                     where: str = "image") -> Gravity:
    """Pitch, roll and the gravity rotation of a camera from its metric depth (H, W) and intrinsics K."""
    depth = np.asarray(depth, np.float64)
    rows, cols = np.nonzero(np.isfinite(depth) & (depth > 0))
    pts = backproject(K, rows, cols, depth[rows, cols])  # (N, 3) OpenCV camera frame
    found = fit_floor(pts, settings)
    n_fit = min(len(pts), settings.max_points)
    if found is None:
        msg = (f"{where}: no floor plane found (no near-horizontal plane below the camera holding "
               f">= {settings.min_fraction:.0%} of {n_fit} points); pitch and roll set to 0")
        warnings.warn(msg, GravityWarning, stacklevel=2)
        return Gravity(0.0, 0.0, np.eye(3), np.eye(4), False, fitted_points=n_fit, message=msg)
    n, d, inl = found
    rect = rect_from_up(n)
    pitch, roll = pitch_roll_from_rect(rect)
    return Gravity(math.degrees(pitch), math.degrees(roll), rect, np.eye(4), True, n, d, len(inl), n_fit)


def statistical_inliers(points: np.ndarray, neighbours: int = 20, std_ratio: float = 2.0) -> np.ndarray:
    """(N,) bool: points (N, 3) kept by open3d's statistical outlier removal (mean neighbour distance
    within `std_ratio` standard deviations); all kept when there are no more points than `neighbours`."""
    import open3d as o3d

    pts = np.asarray(points, np.float64).reshape(-1, 3)
    keep = np.ones(len(pts), bool)
    if len(pts) <= neighbours:
        return keep
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    _, idx = pcd.remove_statistical_outlier(nb_neighbors=neighbours, std_ratio=std_ratio)
    keep[:] = False
    keep[np.asarray(idx, np.int64)] = True
    return keep
