"""Box overlap and non-maximum suppression, the Grounded-SAM way (class-agnostic, then per class).

Boxes are continuous ``[x0, y0, x1, y1]`` pixel corners (x = column, y = row) with area
``(x1 - x0) * (y1 - y0)``. Suppression follows the usual rule: boxes are visited by score, highest first
(equal scores: lower index first), and a box is dropped when its IoU with an already kept box is
strictly greater than the threshold.
"""

from __future__ import annotations

import numpy as np

__all__ = ["box_iou", "nms", "per_class_nms", "grounded_nms"]


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) IoU of boxes a (N, 4) and b (M, 4); 0 where the union is empty."""
    a = np.asarray(a, np.float64).reshape(-1, 4)
    b = np.asarray(b, np.float64).reshape(-1, 4)
    area_a = np.clip(a[:, 2] - a[:, 0], 0, None) * np.clip(a[:, 3] - a[:, 1], 0, None)  # (N,)
    area_b = np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)  # (M,)
    lo = np.maximum(a[:, None, :2], b[None, :, :2])  # (N, M, 2)
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])  # (N, M, 2)
    inter = np.prod(np.clip(hi - lo, 0, None), axis=2)  # (N, M)
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """(K,) int64 indices of the kept boxes (N, 4), by decreasing score."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    scores = np.asarray(scores, np.float64).reshape(-1)
    if len(boxes) != len(scores):
        raise ValueError(f"nms: {len(boxes)} boxes but {len(scores)} scores")
    order = np.argsort(-scores, kind="stable")
    iou = box_iou(boxes, boxes)  # (N, N)
    keep: list[int] = []
    suppressed = np.zeros(len(boxes), bool)
    for i in order:
        if suppressed[i]:
            continue
        keep.append(int(i))
        suppressed |= iou[i] > iou_threshold
    return np.asarray(keep, np.int64)


def per_class_nms(boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray, iou_threshold: float) -> np.ndarray:
    """(K,) int64 kept indices when only boxes of the same class suppress each other, by decreasing score."""
    classes = np.asarray(classes).reshape(-1)
    scores = np.asarray(scores, np.float64).reshape(-1)
    keep = []
    for c in np.unique(classes):
        idx = np.flatnonzero(classes == c)
        keep.append(idx[nms(np.asarray(boxes)[idx], scores[idx], iou_threshold)])
    keep = np.concatenate(keep) if keep else np.zeros(0, np.int64)
    return keep[np.lexsort((keep, -scores[keep]))].astype(np.int64)  # by score, then index


def grounded_nms(boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray,
                 agnostic_iou: float = 0.8, class_iou: float = 0.6) -> np.ndarray:
    """(K,) int64 kept indices: class-agnostic NMS at `agnostic_iou`, then per-class NMS at `class_iou`."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    scores = np.asarray(scores, np.float64).reshape(-1)
    classes = np.asarray(classes).reshape(-1)
    first = nms(boxes, scores, agnostic_iou)
    second = per_class_nms(boxes[first], scores[first], classes[first], class_iou)
    return first[second]
