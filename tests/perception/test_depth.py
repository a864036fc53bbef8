"""Depth Pro front end: intrinsics parsing, the FoV -> focal -> metric-depth formulas, the preprocessing,
and the tiny random Depth Pro (shapes, dtypes, K from its FoV, the metric scale following fx)."""

from __future__ import annotations

import contextlib
import math

import numpy as np
import pytest

from pixarmesh.perception.depth import (
    FOV_RANGE,
    DepthProPreprocessor,
    estimate_depth,
    focal_from_fov,
    metric_depth,
    parse_intrinsics,
)
from pixarmesh.perception.models import load_model


def test_parse_intrinsics():
    assert parse_intrinsics("500,510.5,320,240") == (500.0, 510.5, 320.0, 240.0)
    for bad, msg in [("500,500,320", "four"), ("a,b,c,d", "four numbers"), ("0,500,1,1", "positive"),
                     ("500,nan,1,1", "finite")]:
        with pytest.raises(ValueError, match=msg):
            parse_intrinsics(bad)


def test_focal_from_fov_hand_worked():
    assert focal_from_fov(90.0, 100) == pytest.approx(50.0)  # tan(45 deg) = 1
    assert focal_from_fov(60.0, 640) == pytest.approx(320 / math.tan(math.radians(30)))


def test_metric_depth_formula():
    # canonical inverse depth c everywhere -> depth = fx / (W c): W = 8, fx = 16, c = 0.5 -> 4 m
    d = metric_depth(np.full((3, 5), 0.5, np.float32), height=6, width=8, fx=16.0)
    assert d.shape == (6, 8) and d.dtype == np.float32
    np.testing.assert_allclose(d, 4.0, rtol=1e-6)
    # non-positive inverse depth is clamped to 1e-4 -> 1e4 m (the predicted format later clips to 20 m)
    assert metric_depth(np.zeros((2, 2), np.float32), 2, 2, 2.0).max() == pytest.approx(1e4)


def test_preprocessor_normalizes_then_resizes(tiny_model_dirs):
    pre = DepthProPreprocessor.from_pretrained(str(tiny_model_dirs["depth"]))
    assert pre.size == (32, 32)
    img = np.zeros((10, 20, 3), np.uint8)
    img[:, :, 0] = 255
    x = pre(img)
    assert tuple(x.shape) == (1, 3, 32, 32)
    np.testing.assert_allclose(x[0, 0].numpy(), 1.0, atol=1e-6)  # (1 - 0.5) / 0.5
    np.testing.assert_allclose(x[0, 1].numpy(), -1.0, atol=1e-6)


@pytest.mark.slow
def test_tiny_depth_pro_outputs(tiny_models, tiny_model_dirs):
    rng = np.random.default_rng(1)
    img = (rng.random((30, 40, 3)) * 255).astype(np.uint8)
    with pytest.warns(UserWarning, match="implausible") if _fov_out_of_range(tiny_models, img) else contextlib.nullcontext():
        est = estimate_depth(img, tiny_models.depth)
    assert est.depth.shape == (30, 40) and est.depth.dtype == np.float32 and (est.depth > 0).all()
    assert est.focal_source == "depth_pro" and est.fov_deg is not None
    lo, hi = FOV_RANGE
    assert lo <= est.fov_deg <= hi
    f = focal_from_fov(est.fov_deg, 40)
    np.testing.assert_allclose(est.K, [[f, 0, 19.5], [0, f, 14.5], [0, 0, 1]])
    # given intrinsics: K is them, and the metric depth scales with fx (depth = fx / (W * inverse))
    a = estimate_depth(img, tiny_models.depth, (100.0, 100.0, 20.0, 15.0))
    b = estimate_depth(img, tiny_models.depth, (200.0, 100.0, 20.0, 15.0))
    assert a.focal_source == "given"
    np.testing.assert_allclose(a.K, [[100, 0, 20], [0, 100, 15], [0, 0, 1]])
    ok = (a.depth < 4e3) & (a.depth > 1e-3)  # away from the clamps
    assert ok.any()
    np.testing.assert_allclose(b.depth[ok], 2 * a.depth[ok], rtol=1e-5)
    # the FoV-derived depth is the same formula with f
    np.testing.assert_allclose(est.depth[ok], a.depth[ok] * f / 100.0, rtol=1e-4)
    # a checkpoint without the FoV head needs intrinsics
    nofov = load_model(tiny_model_dirs["depth_nofov"], "depth", device="cpu")
    with pytest.raises(ValueError, match="no FoV head"):
        estimate_depth(img, nofov)
    assert estimate_depth(img, nofov, (100.0, 100.0, 20.0, 15.0)).depth.shape == (30, 40)


def _fov_out_of_range(models, img) -> bool:
    import torch

    with torch.inference_mode():
        fov = float(models.depth.model(pixel_values=models.depth.processor(img)).field_of_view[0])
    return not FOV_RANGE[0] <= fov <= FOV_RANGE[1]
