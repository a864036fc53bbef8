"""Preview PNG: the input image beside a shaded render of the reconstruction from the same camera.

The reconstruction (metric gravity frame) is ray cast through every pixel with the record's K and
its camera <-> gravity transform (the toy world's Embree renderer), so a good reconstruction lines
up with the photo pixel for pixel. Pixels that hit nothing are dark grey.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pixarmesh.data.toy.render import render
from pixarmesh.geometry.camera import gravity_from_camera
from pixarmesh.infer.export import class_color
from pixarmesh.io import atomic_write_bytes

__all__ = ["render_reconstruction", "side_by_side", "write_preview"]

BACKGROUND = np.array([40, 40, 40], np.uint8)


def render_reconstruction(objects: list[tuple[np.ndarray, np.ndarray, int]], K: np.ndarray, wrd2cam_rect: np.ndarray,
                          rect_inv: np.ndarray, height: int, width: int) -> np.ndarray:
    """(H, W, 3) uint8 shaded render of (vertices (V, 3) metric gravity frame, faces (F, 3), class id) objects."""
    img = np.broadcast_to(BACKGROUND, (height, width, 3)).copy()
    items = [(np.asarray(v, np.float64), np.asarray(f, np.int64), 1, class_color(c) / 255.0)
             for v, f, c in objects if len(f)]
    if not items:
        return img
    extrinsic = np.linalg.inv(gravity_from_camera(wrd2cam_rect, rect_inv))  # (4, 4) gravity -> OpenCV camera
    rgb, depth, _ = render(items, K, extrinsic, height, width)
    hit = np.isfinite(depth)
    img[hit] = rgb[hit]
    return img


def side_by_side(left: np.ndarray, right: np.ndarray, gap: int = 4) -> np.ndarray:
    """(H, W1 + gap + W2, 3) uint8: two RGB images of the same height with a white gap."""
    if left.shape[0] != right.shape[0]:
        raise ValueError(f"images must share a height, got {left.shape} and {right.shape}")
    bar = np.full((left.shape[0], gap, 3), 255, np.uint8)
    return np.concatenate([left.astype(np.uint8), bar, right.astype(np.uint8)], axis=1)


def write_preview(path: str | Path, image: np.ndarray, render_rgb: np.ndarray) -> None:
    """PNG of `image` (H, W, 3) RGB beside `render_rgb`, written atomically."""
    import cv2

    ok, buf = cv2.imencode(".png", cv2.cvtColor(side_by_side(image, render_rgb), cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError(f"{path}: cannot encode the preview PNG")
    atomic_write_bytes(path, buf.tobytes())
