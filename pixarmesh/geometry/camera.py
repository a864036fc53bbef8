"""Camera frames of the packed 3D-FRONT data: back-projection, the gravity frame, projection to pixels.

Frames (exactly as the reference code):

- pixel (row r, col c) with metric depth d back-projects to the OpenCV camera frame (x right, y down,
  z forward) as ``p_cv = d * K^-1 [c, r, 1]`` (the pixel centre sits at the integer index);
- the gravity frame (Y up, Z forward, X left; no pitch or roll) is
  ``p_grav = T_g^-1 * F * p_cv`` with ``F = diag(-1, -1, 1)``,
  ``T_g = [[rect_inv, t - rect_inv t], [0, 1]]`` and ``t = wrd2cam_rect[:3, 3]``;
- an object's local vertices reach the same frame by ``wrd2cam_rect * transforms[i]``.

A camera that satisfies both (derivation used by the toy world, `camera_from_pose`): world Y up,
camera centre C (world), yaw psi (horizontal forward f = (sin psi, 0, cos psi)) and pitch phi (down
positive). Let ``R_w`` be the world -> gravity rotation with rows (X = up x f, Y = up, Z = f) and
``P = [[1, 0, 0], [0, cos phi, sin phi], [0, -sin phi, cos phi]]`` the gravity -> flipped-camera
rotation (the camera's axes written in the gravity frame). The flipped camera coordinates of a world
point are ``q = F p_cv = P R_w (p - C)``. Take

    wrd2cam_rect = [[R_w, t], [0, 1]],  t = -P R_w C,   rect_inv = P.

Then ``T_g (wrd2cam_rect p) = P (R_w p + t - t) + t = P R_w p - P R_w C = q``: the two routes agree.
(The gravity frame's origin is the point (I - P) R_w C, not the camera centre; it is still gravity
aligned, which is all the model needs.)
"""

from __future__ import annotations

import numpy as np

__all__ = ["FLIP", "gravity_to_camera", "backproject", "pixel_rays", "camera_to_gravity", "gravity_from_camera",
           "depth_to_gravity", "object_to_gravity", "project_to_pixels", "camera_from_pose", "padded_size",
           "uv_for_grid_sample", "pad_offset"]

FLIP = np.diag([-1.0, -1.0, 1.0])  # OpenCV camera <-> flipped camera (x left, y up, z forward)


def gravity_to_camera(wrd2cam_rect, rect_inv) -> np.ndarray:
    """(4, 4) T_g: gravity frame -> flipped camera frame, ``[[rect_inv, t - rect_inv t], [0, 1]]``."""
    rect_inv = np.asarray(rect_inv, dtype=np.float64).reshape(3, 3)
    t = np.asarray(wrd2cam_rect, dtype=np.float64).reshape(4, 4)[:3, 3]
    tg = np.eye(4)
    tg[:3, :3] = rect_inv
    tg[:3, 3] = t - rect_inv @ t
    return tg


def gravity_from_camera(wrd2cam_rect, rect_inv) -> np.ndarray:
    """(4, 4) OpenCV camera frame -> gravity frame: ``T_g^-1 * diag(-1, -1, 1, 1)``."""
    flip4 = np.eye(4)
    flip4[:3, :3] = FLIP
    return np.linalg.inv(gravity_to_camera(wrd2cam_rect, rect_inv)) @ flip4


def pixel_rays(K, rows, cols) -> np.ndarray:
    """(N, 3) camera-frame directions ``K^-1 [c, r, 1]`` (z = 1) of pixels (rows (N,), cols (N,))."""
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    pix = np.stack([np.asarray(cols, np.float64), np.asarray(rows, np.float64), np.ones(len(rows))], axis=1)
    return pix @ np.linalg.inv(K).T


def backproject(K, rows, cols, depth) -> np.ndarray:
    """(N, 3) OpenCV camera-frame points ``d * K^-1 [c, r, 1]``."""
    return pixel_rays(K, rows, cols) * np.asarray(depth, np.float64)[:, None]


def camera_to_gravity(points_cv, wrd2cam_rect, rect_inv) -> np.ndarray:
    """(N, 3) gravity-frame points from OpenCV camera-frame points (N, 3)."""
    m = gravity_from_camera(wrd2cam_rect, rect_inv)
    return np.asarray(points_cv, np.float64) @ m[:3, :3].T + m[:3, 3]


def depth_to_gravity(depth, K, wrd2cam_rect, rect_inv, mask=None) -> tuple[np.ndarray, np.ndarray]:
    """Back-project a metric depth map (H, W) (NaN/<=0 invalid) to the gravity frame.

    Returns (points (N, 3) float64, pixels (N, 2) int64 as (row, col)) for valid pixels inside `mask`.
    """
    depth = np.asarray(depth, np.float64)
    ok = np.isfinite(depth) & (depth > 0)
    if mask is not None:
        ok &= np.asarray(mask, bool)
    rows, cols = np.nonzero(ok)
    p_cv = backproject(K, rows, cols, depth[rows, cols])
    return camera_to_gravity(p_cv, wrd2cam_rect, rect_inv), np.stack([rows, cols], axis=1)


def object_to_gravity(vertices, transform, wrd2cam_rect) -> np.ndarray:
    """(V, 3) gravity-frame vertices of an object: ``wrd2cam_rect * transforms[i] * v_local``."""
    m = np.asarray(wrd2cam_rect, np.float64).reshape(4, 4) @ np.asarray(transform, np.float64).reshape(4, 4)
    return np.asarray(vertices, np.float64) @ m[:3, :3].T + m[:3, 3]


def project_to_pixels(points_grav, K, wrd2cam_rect, rect_inv) -> tuple[np.ndarray, np.ndarray]:
    """Gravity-frame points (N, 3) -> (pixels (N, 2) float as (row, col), depth (N,) camera z)."""
    m = np.linalg.inv(gravity_from_camera(wrd2cam_rect, rect_inv))
    p_cv = np.asarray(points_grav, np.float64) @ m[:3, :3].T + m[:3, 3]  # (N, 3)
    z = p_cv[:, 2]
    pix = p_cv @ np.asarray(K, np.float64).reshape(3, 3).T  # (N, 3) = (c z, r z, z)
    with np.errstate(divide="ignore", invalid="ignore"):
        col, row = pix[:, 0] / z, pix[:, 1] / z
    return np.stack([row, col], axis=1), z


def camera_from_pose(position, yaw: float, pitch: float, focal: float, height: int, width: int):
    """(K (3, 3), wrd2cam_rect (4, 4), rect_inv (3, 3), world->OpenCV extrinsic (4, 4)) of a pinhole camera.

    World frame is Y up; `yaw` turns the horizontal forward direction (sin yaw, 0, cos yaw) about +Y,
    `pitch` > 0 looks down (radians). The principal point is the image centre. See the module docstring
    for why these matrices make both routes to the gravity frame agree.
    """
    c = np.asarray(position, np.float64).reshape(3)
    up = np.array([0.0, 1.0, 0.0])
    fwd = np.array([np.sin(yaw), 0.0, np.cos(yaw)])
    r_w = np.stack([np.cross(up, fwd), up, fwd])  # (3, 3) world -> gravity
    cp, sp = np.cos(pitch), np.sin(pitch)
    p = np.array([[1.0, 0.0, 0.0], [0.0, cp, sp], [0.0, -sp, cp]])  # gravity -> flipped camera
    t = -p @ r_w @ c
    wrd2cam_rect = np.eye(4)
    wrd2cam_rect[:3, :3] = r_w
    wrd2cam_rect[:3, 3] = t
    extrinsic = np.eye(4)  # world -> OpenCV camera
    extrinsic[:3, :3] = FLIP @ p @ r_w
    extrinsic[:3, 3] = FLIP @ t
    K = np.array([[focal, 0.0, (width - 1) / 2], [0.0, focal, (height - 1) / 2], [0.0, 0.0, 1.0]])
    return K, wrd2cam_rect, p, extrinsic


def padded_size(height: int, width: int, multiple: int = 28) -> tuple[int, int]:
    """(H_pad, W_pad): the image size rounded up to a multiple of `multiple`."""
    return -(-height // multiple) * multiple, -(-width // multiple) * multiple


def pad_offset(height: int, width: int, pad: str, multiple: int = 28) -> tuple[int, int]:
    """(top, left) zero rows/columns before the image when padding it to a multiple of `multiple`:
    none for ``bottom_right``, floor(pad / 2) for ``center`` (the DPT image processor's centring)."""
    if pad not in ("bottom_right", "center"):
        raise ValueError(f"image pad must be 'bottom_right' or 'center', got {pad!r}")
    if pad == "bottom_right":
        return 0, 0
    return (-height % multiple) // 2, (-width % multiple) // 2


def uv_for_grid_sample(pixels, height: int, width: int, multiple: int = 28, frame: str = "bottom_right") -> np.ndarray:
    """(N, 2) float32 (u, v) for ``grid_sample(align_corners=False)`` on the padded image.

    `pixels` (N, 2) are (row, col). `frame` is the image padding (``bottom_right`` or ``center``):
    u = (col + left + 0.5) / W_pad * 2 - 1, v = (row + top + 0.5) / H_pad * 2 - 1; or ``unpadded``,
    the released EdgeRunner inference's uv, u = (col + 0.5) / W * 2 - 1 (off by up to the padding at
    the borders against its centre-padded feature map, exact at the centre; official-weights.md §3.5 I4).
    """
    px = np.asarray(pixels, np.float64)
    if frame == "unpadded":
        hp, wp, top, left = height, width, 0, 0
    else:
        hp, wp = padded_size(height, width, multiple)
        top, left = pad_offset(height, width, frame, multiple)
    u = (px[:, 1] + left + 0.5) / wp * 2 - 1
    v = (px[:, 0] + top + 0.5) / hp * 2 - 1
    return np.stack([u, v], axis=1).astype(np.float32)
