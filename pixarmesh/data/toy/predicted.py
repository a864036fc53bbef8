"""Predicted-like inputs for the toy world, in the Depth Pro / Grounded-SAM formats of `data.schema`.

- depth: the GT depth with a global scale and shift error plus per-pixel noise, filled where the GT
  is invalid (a monocular predictor answers everywhere);
- masks: the GT object masks with eroded or dilated boundaries, one object missed and one pair merged
  (when there are enough objects), each with a label, a score and a box.
"""

from __future__ import annotations

import numpy as np

from pixarmesh.data.schema import CLASS_NAMES, PRED_DEPTH_MAX, is_object_class

__all__ = ["predicted_depth", "predicted_masks"]


def predicted_depth(depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(H, W) float32 metres: a * d + b + noise with a ~ U(0.9, 1.1), b ~ U(-0.15, 0.15), noise 1 cm."""
    a, b = rng.uniform(0.9, 1.1), rng.uniform(-0.15, 0.15)
    valid = np.isfinite(depth)
    fill = np.nanmax(depth) if valid.any() else PRED_DEPTH_MAX / 2
    d = np.where(valid, depth, fill).astype(np.float64)
    out = a * d + b + rng.normal(0.0, 0.01, d.shape)
    return np.clip(out, 0.05, PRED_DEPTH_MAX).astype(np.float32)


def _morph(mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    import cv2

    kernel = np.ones((3, 3), np.uint8)
    op = cv2.erode if rng.random() < 0.5 else cv2.dilate
    out = op(mask.astype(np.uint8), kernel, iterations=int(rng.integers(1, 3))).astype(bool)
    return out if out.any() else mask


def _box(mask: np.ndarray) -> list[int]:
    rows, cols = np.nonzero(mask)
    return [int(cols.min()), int(rows.min()), int(cols.max()), int(rows.max())]


def predicted_masks(classes: np.ndarray, instances: np.ndarray, rng: np.random.Generator,
                    min_pixels: int = 16) -> tuple[np.ndarray, list[dict]]:
    """(masks (K, H, W) bool, annotation objects) from the GT panoptic class / instance maps (H, W).

    Each annotation: {"index", "label", "class_id", "score", "box" [x0, y0, x1, y1]}, plus the toy-only
    {"source_inst_ids": [...]} saying which GT instances the mask came from (for tests and analysis).
    """
    obj = is_object_class(classes)
    insts = [int(i) for i in np.unique(instances[obj]) if (obj & (instances == i)).sum() >= min_pixels]
    rng.shuffle(insts)
    if len(insts) >= 3:
        insts = insts[1:]  # a missed object
    groups = [[i] for i in insts]
    if len(groups) >= 3:
        groups = [groups[0] + groups[1]] + groups[2:]  # a merged pair
    masks, ann = [], []
    for g in groups:
        m = np.zeros(classes.shape, bool)
        for i in g:
            m |= obj & (instances == i)
        m = _morph(m, rng)
        cls_per_inst = [int(np.bincount(classes[obj & (instances == i)]).argmax()) for i in g]
        cid = cls_per_inst[0]
        ann.append({"index": len(masks), "label": CLASS_NAMES[cid], "class_id": cid,
                    "score": round(float(rng.uniform(0.4, 0.99)), 4), "box": _box(m),
                    "source_inst_ids": sorted(g)})
        masks.append(m)
    h, w = classes.shape
    return (np.stack(masks) if masks else np.zeros((0, h, w), bool)), ann
