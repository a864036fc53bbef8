"""Layout accuracy: 3D box IoU with Hungarian matching (as MIDI and the paper's layout table do).

Per scene: the IoU matrix between predicted and GT gravity-aligned boxes, a one-to-one assignment
maximizing the summed IoU, and the score = sum of matched IoUs / number of GT boxes. A GT box left
unmatched (fewer predictions, or a failed object) contributes 0.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from pixarmesh.geometry.boxes import box_iou

__all__ = ["iou_matrix", "match_boxes", "scene_layout_iou"]


def iou_matrix(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(P, G) IoU of each predicted box (P, 8, 3) with each GT box (G, 8, 3)."""
    pred = np.asarray(pred, dtype=np.float64).reshape(-1, 8, 3)
    gt = np.asarray(gt, dtype=np.float64).reshape(-1, 8, 3)
    return np.array([[box_iou(p, g) for g in gt] for p in pred]).reshape(len(pred), len(gt))


def match_boxes(pred: np.ndarray, gt: np.ndarray) -> tuple[list[tuple[int, int]], np.ndarray]:
    """Hungarian matching maximizing summed IoU: ([(pred index, gt index)], (P, G) IoU matrix)."""
    ious = iou_matrix(pred, gt)
    if ious.size == 0:
        return [], ious
    rows, cols = linear_sum_assignment(-ious)
    return [(int(r), int(c)) for r, c in zip(rows, cols, strict=True)], ious


def scene_layout_iou(pred: np.ndarray, gt: np.ndarray) -> float:
    """Sum of matched IoUs divided by the number of GT boxes (nan when the scene has no GT box)."""
    gt = np.asarray(gt, dtype=np.float64).reshape(-1, 8, 3)
    if len(gt) == 0:
        return float("nan")
    pairs, ious = match_boxes(pred, gt)
    return float(sum(ious[r, c] for r, c in pairs) / len(gt))
