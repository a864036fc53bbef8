"""The tiny perception models on CUDA agree with the CPU (skipped without a GPU)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from pixarmesh.perception.depth import estimate_depth
from pixarmesh.perception.instances import InstanceSettings, detect, segment
from pixarmesh.perception.models import load_perception_models


@pytest.mark.gpu
def test_cuda_matches_cpu(tiny_models, tiny_model_dirs):
    d = tiny_model_dirs
    gpu = load_perception_models(d["depth"], d["detector"], d["segmenter"], device="cuda")
    assert next(gpu.depth.model.parameters()).is_cuda
    img = (np.random.default_rng(4).random((60, 80, 3)) * 255).astype(np.uint8)
    intr = (70.0, 70.0, 40.0, 30.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a, b = estimate_depth(img, tiny_models.depth, intr), estimate_depth(img, gpu.depth, intr)
    ok = (a.depth < 1e3) & (a.depth > 1e-3)
    np.testing.assert_allclose(b.depth[ok], a.depth[ok], rtol=1e-3)
    s = InstanceSettings(min_pixels=100)
    da, db = detect(img, tiny_models.detector, s), detect(img, gpu.detector, s)
    np.testing.assert_array_equal(da.class_ids, db.class_ids)
    np.testing.assert_allclose(db.boxes, da.boxes, atol=1e-2)
    ma, ia = segment(img, da.boxes, tiny_models.segmenter)
    mb, ib = segment(img, da.boxes, gpu.segmenter)
    np.testing.assert_allclose(ib, ia, atol=1e-3)
    assert (ma == mb).mean() > 0.99
