"""Pose diagnostics: the teacher-forced errors agree with the model's own loss; the IoU decomposition."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pixarmesh.eval.pose_diagnostics import iou_decomposition, pose_token_errors
from pixarmesh.geometry.boxes import box_corners
from pixarmesh.models.pixarmesh import build_model
from tests.models.model_helpers import SoupTokenizer, synthetic_batch, tiny_config


def test_token_errors_average_to_the_models_pose_loss():
    tok = SoupTokenizer()
    torch.manual_seed(0)
    model = build_model(tiny_config(face_count_dropout=0.0), tok).eval()
    batch = synthetic_batch(tok, stage1=True)
    nll, err = pose_token_errors(model, batch, tok.pose_length)
    assert nll.shape == (3, 25) and err.shape == (3, 24)
    with torch.no_grad():
        assert float(nll.mean()) == pytest.approx(float(model(batch)["pose_loss"]), rel=1e-5)
    # the bin error is zero exactly where the arg-max is the target
    with torch.no_grad():
        logits, _ = model.decoder(batch["tokens"][:, :25], model.encode(batch))
    hit = logits[:, :24].argmax(-1) == batch["tokens"][:, 1:25]
    assert torch.equal(err == 0, hit)


def test_iou_decomposition_swaps_in_each_gt_part():
    gt = box_corners([0.1, 0.2, 0.3], [0.4, 0.5, 0.6], 0.3)
    assert iou_decomposition(gt, gt) == pytest.approx(dict.fromkeys(("iou", "gt_centre", "gt_size", "gt_yaw", "gt_size_yaw"), 1.0))
    shifted = box_corners([0.3, 0.2, 0.3], [0.4, 0.5, 0.6], 0.3)
    d = iou_decomposition(gt, shifted)
    assert d["gt_centre"] == pytest.approx(1.0) and d["iou"] == pytest.approx(d["gt_size"]) and d["iou"] < 1.0
    scaled = box_corners([0.1, 0.2, 0.3], [0.2, 0.5, 0.6], 0.3)
    d = iou_decomposition(gt, scaled)
    assert d["iou"] == pytest.approx(0.5) and d["gt_size"] == pytest.approx(1.0)
    turned = box_corners([0.1, 0.2, 0.3], [0.4, 0.5, 0.6], 0.3 + np.pi / 4)
    d = iou_decomposition(gt, turned)
    assert d["gt_yaw"] == pytest.approx(1.0) and d["iou"] < 0.9
    assert iou_decomposition(gt, None)["iou"] == 0.0
    # a box too small but right in centre and yaw, grown to points on the GT box's corners, is the GT box
    small = box_corners([0.1, 0.2, 0.3], [0.1, 0.2, 0.3], 0.3)
    d = iou_decomposition(gt, small, points=gt, quantile=0.0)
    assert d["grown"] == pytest.approx(1.0) and d["iou"] == pytest.approx(0.1 * 0.2 * 0.3 / (0.4 * 0.5 * 0.6))
    assert iou_decomposition(gt, None, points=gt) == dict.fromkeys(d, 0.0)
