"""Gravity from the floor: the rect_inv parametrization, the toy world's true pitch within 1 degree,
analytic floors with pitch and roll, the no-floor warning, and statistical outlier removal."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pixarmesh.data.front3d import PackedReader
from pixarmesh.data.schema import FLOOR
from pixarmesh.geometry.camera import backproject, camera_from_pose, camera_to_gravity
from pixarmesh.perception.gravity import (
    GravityWarning,
    estimate_gravity,
    pitch_roll_from_rect,
    rect_from_pitch_roll,
    rect_from_up,
    statistical_inliers,
)


@settings(max_examples=50, deadline=None)
@given(st.floats(-1.2, 1.2), st.floats(-1.2, 1.2))
def test_pitch_roll_round_trip(pitch, roll):
    r = rect_from_pitch_roll(pitch, roll)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    p2, r2 = pitch_roll_from_rect(r)
    assert p2 == pytest.approx(pitch, abs=1e-9) and r2 == pytest.approx(roll, abs=1e-9)
    # the up vector in the OpenCV frame rebuilds the same rotation
    up_cv = np.diag([-1.0, -1.0, 1.0]) @ r[:, 1]
    np.testing.assert_allclose(rect_from_up(up_cv), r, atol=1e-12)


def test_pitch_only_matches_the_toy_camera():
    _, _, rect, _ = camera_from_pose([0, 1.5, 0], yaw=0.3, pitch=0.35, focal=100, height=40, width=50)
    np.testing.assert_allclose(rect_from_pitch_roll(0.35, 0.0), rect, atol=1e-12)


def test_toy_world_true_pitch_within_one_degree(toy_world):
    reader = PackedReader(toy_world)
    n = 0
    for split in reader.splits:
        for i in range(reader.num_rows(split)):
            rec = reader.record(split, i)
            true_pitch, true_roll = (math.degrees(a) for a in pitch_roll_from_rect(rec.rect_inv))
            g = estimate_gravity(rec.depth, rec.K)  # the GT (uint8-quantized) depth
            assert g.floor_found
            assert abs(g.pitch_deg - true_pitch) < 1.0, (rec.uid, g.pitch_deg, true_pitch)
            assert abs(g.roll_deg - true_roll) < 1.0
            assert true_pitch > 5  # the toy camera does look down
            # the floor inliers are floor pixels: their gravity-frame heights are one value
            rows, cols = np.nonzero(rec.classes == FLOOR)
            pts = camera_to_gravity(backproject(rec.K, rows, cols, rec.depth[rows, cols]), g.wrd2cam_rect, g.rect_inv)
            assert abs(np.median(pts[:, 1]) + g.camera_height) < 0.05
            assert g.floor_inliers >= 0.9 * len(rows)
            n += 1
    assert n == 6


def _plane_depth(pitch, roll, height_m, h=60, w=80, f=60.0):
    """Depth of an infinite floor `height_m` below a camera with `pitch`, `roll` (NaN above the horizon)."""
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])
    rect = rect_from_pitch_roll(pitch, roll)
    up_cv = np.diag([-1.0, -1.0, 1.0]) @ rect[:, 1]
    rows, cols = np.divmod(np.arange(h * w), w)
    rays = backproject(K, rows, cols, np.ones(h * w))  # (N, 3) z = 1
    down = -(rays @ up_cv)  # ray . (-up) > 0: hits the floor at t = height / down
    with np.errstate(divide="ignore"):
        t = np.where(down > 1e-3, height_m / down, np.nan)
    return t.reshape(h, w), K


@pytest.mark.parametrize("pitch_deg,roll_deg", [(20.0, 0.0), (35.0, 8.0), (10.0, -12.0)])
def test_analytic_floor_with_pitch_and_roll(pitch_deg, roll_deg):
    depth, K = _plane_depth(math.radians(pitch_deg), math.radians(roll_deg), 1.4)
    depth[:15, :] = 3.0  # a fronto-parallel wall strip in the upper rows
    g = estimate_gravity(depth, K)
    assert g.floor_found
    assert g.pitch_deg == pytest.approx(pitch_deg, abs=0.1) and g.roll_deg == pytest.approx(roll_deg, abs=0.1)
    assert g.camera_height == pytest.approx(1.4, abs=0.01)


def test_no_floor_warns_and_zeroes():
    K = np.array([[50.0, 0, 39.5], [0, 50.0, 29.5], [0, 0, 1]])
    wall = np.full((60, 80), 2.5)  # a fronto-parallel wall: vertical plane, not a floor
    with pytest.warns(GravityWarning, match="no floor plane found"):
        g = estimate_gravity(wall, K, where="wall.jpg")
    assert not g.floor_found and g.pitch_deg == 0.0 and g.roll_deg == 0.0
    np.testing.assert_array_equal(g.rect_inv, np.eye(3))
    assert "wall.jpg" in g.message
    # a ceiling (a horizontal plane above the camera) is not a floor either
    ceiling, K2 = _plane_depth(math.radians(-20), 0.0, 1.0)  # looking up at ... the mirrored floor
    ceiling_rows = np.isfinite(ceiling)
    flipped = np.full_like(ceiling, np.nan)
    flipped[::-1][ceiling_rows] = ceiling[ceiling_rows]  # mirror rows: the plane is now above the camera
    with pytest.warns(GravityWarning):
        assert not estimate_gravity(flipped, K2).floor_found
    with pytest.warns(GravityWarning):
        assert not estimate_gravity(np.full((10, 10), np.nan), K).floor_found


def test_statistical_outlier_removal():
    rng = np.random.default_rng(0)
    cloud = rng.normal(0, 0.05, (500, 3))
    far = np.array([[3.0, 0, 0], [0, -4.0, 0], [2.0, 2.0, 2.0]])
    keep = statistical_inliers(np.concatenate([cloud, far]))
    assert keep.shape == (503,) and keep.dtype == bool
    assert not keep[-3:].any()
    assert keep[:500].mean() > 0.9
    assert statistical_inliers(far).all()  # too few points to judge: all kept
