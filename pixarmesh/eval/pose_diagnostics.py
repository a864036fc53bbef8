"""Where a model's boxes go wrong: per-token pose errors and a box-IoU decomposition.

`pose_token_errors(model, batch, pose_length)`: teacher-forced, for every pose target (the
pose_length corner tokens, then `<sep>`), the negative log-likelihood and, for the corner tokens, how
far the arg-max id is from the target id (bins for EdgeRunner, whose coordinate ids are consecutive
bins; only an id distance for BPT's flattened block and offset ids). Read per corner and axis, it shows which tokens a model has learned: the
copies a box implies (corner 3 repeats corner 0's x and z), the heights, or the free horizontal
coordinates.

`iou_decomposition(gt, pred)`: the IoU of the decoded box, and the IoU after putting the GT centre,
the GT size or the GT yaw in place of the predicted one, so a table says which part of the box
costs the most; given the object's observed points, also the IoU of the box grown to hold them
(`infer --grow-boxes`). `scripts/pose_diagnostics.py` runs both over a split and prints them.
"""

from __future__ import annotations

import numpy as np
import torch

from pixarmesh.geometry.boxes import box_corners, box_iou, box_params, grow_box_to_points

__all__ = ["pose_token_errors", "iou_decomposition"]


@torch.no_grad()
def pose_token_errors(model, batch: dict, pose_length: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(nll (B, pose_length + 1), bin error (B, pose_length)) of the pose targets of `batch`.

    The batch holds `<bos> pose <sep> ...` sequences (stage-1 or stage-2 targets). The bin error is
    |arg-max token - target token|, meaningful for tokenizers whose coordinate ids are consecutive bins.
    """
    was_training = model.training
    model.eval()
    try:
        cond = model.encode(batch)  # (B, L, D)
        n = pose_length + 1  # corner tokens and <sep>
        tokens = batch["tokens"][:, : n + 1]  # (B, n + 1) <bos> pose <sep>
        logits, _ = model.decoder(tokens[:, :-1], cond, num_faces=batch.get("num_faces"))  # (B, n, V)
    finally:
        model.train(was_training)
    targets = tokens[:, 1:]  # (B, n)
    nll = torch.nn.functional.cross_entropy(logits.transpose(1, 2).float(), targets, reduction="none")  # (B, n)
    err = (logits[:, :pose_length].argmax(-1) - targets[:, :pose_length]).abs()  # (B, pose_length)
    return nll, err


def iou_decomposition(gt_corners: np.ndarray, pred_corners: np.ndarray | None, points: np.ndarray | None = None,
                      quantile: float = 0.02) -> dict[str, float]:
    """IoU of the box fitted to `pred_corners` (8, 3) against the GT box, as is and with GT parts swapped in.

    Keys: `iou`, `gt_centre`, `gt_size`, `gt_yaw`, `gt_size_yaw`, and with the observed `points` (N, 3)
    `grown` (the box grown to hold them, `grow_box_to_points` at `quantile`). A missing prediction
    scores 0 throughout.
    """
    keys = ("iou", "gt_centre", "gt_size", "gt_yaw", "gt_size_yaw") + (() if points is None else ("grown",))
    if pred_corners is None:
        return dict.fromkeys(keys, 0.0)
    gt = np.asarray(gt_corners, np.float64)
    gc, gs, gy = box_params(gt)
    pc, ps, py = box_params(np.asarray(pred_corners, np.float64))
    boxes = {"iou": (pc, ps, py), "gt_centre": (gc, ps, py), "gt_size": (pc, gs, py), "gt_yaw": (pc, ps, gy),
             "gt_size_yaw": (pc, gs, gy)}
    out = {k: box_iou(gt, box_corners(*boxes[k])) for k in boxes}
    if points is not None:
        out["grown"] = box_iou(gt, grow_box_to_points(pred_corners, points, quantile))
    return out
