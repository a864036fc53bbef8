"""Box corners, box fits and the exact oriented-box IoU, against hand-worked cases."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pixarmesh.geometry.boxes import (
    aabb_corners,
    box_corners,
    box_iou,
    box_params,
    box_volume,
    clip_convex_polygons,
    fit_affine_transform,
    fit_box_transform,
    grow_box_to_points,
    polygon_area,
    rotation_y,
    transform_points,
)
from pixarmesh.geometry.quantize import bin_size, dequantize, quantize


def test_corner_order_is_the_design_order():
    c = aabb_corners([-1, -2, -3], [1, 2, 3])
    expect = [[1, 2, -3], [-1, 2, -3], [-1, -2, -3], [1, -2, -3],
              [1, 2, 3], [-1, 2, 3], [-1, -2, 3], [1, -2, 3]]
    assert c.tolist() == expect


def test_box_corners_yaw_uses_the_design_rotation():
    # yaw 90°: R = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]] maps local +x to scene -z and local +z to +x
    c = box_corners([10, 0, 0], [2, 2, 4], np.pi / 2)
    local = aabb_corners([-1, -1, -2], [1, 1, 2])
    assert np.allclose(c, local @ np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]]).T + [10, 0, 0])
    assert np.allclose(c[0], [10 - 2, 1, -1])  # local (1, 1, -2) -> (x=-2, z=-1) shifted by 10
    assert np.allclose(rotation_y(0.3) @ rotation_y(-0.3), np.eye(3))


def test_transform_points_and_shape_errors():
    t = np.eye(4)
    t[:3, :3] = np.diag([2, 3, 4])
    t[:3, 3] = [1, 1, 1]
    assert transform_points(t, [[1, 1, 1]]).tolist() == [[3, 4, 5]]
    with pytest.raises(ValueError, match=r"\(4, 4\)"):
        transform_points(np.eye(3), [[1, 1, 1]])
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        transform_points(t, [1, 1, 1])
    with pytest.raises(ValueError, match=r"\(8, 3\)"):
        fit_box_transform(np.zeros((7, 3)), np.zeros((8, 3)))
    with pytest.raises(ValueError, match="NaN"):
        box_iou(np.full((8, 3), np.nan), np.zeros((8, 3)))


@settings(max_examples=60, deadline=None)
@given(st.floats(-np.pi, np.pi), st.tuples(*[st.floats(0.2, 0.9)] * 3),
       st.tuples(*[st.floats(-0.3, 0.3)] * 3), st.integers(0, 2**31 - 1))
def test_fit_recovers_pose_from_quantized_corners(yaw, size, center, seed):
    rng = np.random.default_rng(seed)
    lo = rng.uniform(-0.9, -0.2, size=3)
    hi = rng.uniform(0.2, 0.9, size=3)
    local = aabb_corners(lo, hi)  # (8, 3) a canonical mesh's AABB
    scales = np.asarray(size) / (hi - lo)
    truth = np.eye(4)
    truth[:3, :3] = rotation_y(yaw) * scales
    mid = (lo + hi) / 2
    truth[:3, 3] = center - truth[:3, :3] @ mid  # the scene box is centred at `center`: no clipping
    scene = transform_points(truth, local)
    assert np.abs(scene).max() < 1
    n = 512
    noisy = dequantize(quantize(scene, n), n)  # what the pose tokens give back
    fit = fit_box_transform(local, noisy)
    step = bin_size(n)
    eps = 1e-12  # the centre bound is exact (mean of errors <= step / 2): allow float rounding
    assert np.abs(transform_points(fit, local) - scene).max() <= step + eps
    assert np.abs(transform_points(fit, mid[None]) - center).max() <= step / 2 + eps
    assert np.abs(np.linalg.norm(fit[:3, :3], axis=0) - scales).max() <= step / (hi - lo).min() + eps
    d_yaw = np.angle(np.exp(1j * (np.arctan2(-fit[2, 0], fit[0, 0]) - yaw)))
    assert abs(d_yaw) <= 2 * step / min(size)
    # a true similarity: R_y(θ) · diag(s) with orthonormal R
    r = fit[:3, :3] / np.linalg.norm(fit[:3, :3], axis=0)
    assert np.allclose(r.T @ r, np.eye(3), atol=1e-9) and np.allclose(r[1], [0, 1, 0], atol=1e-12)
    # the plain affine fit interpolates exact corners and is close on quantized ones
    aff = fit_affine_transform(local, scene)
    assert np.allclose(aff, truth, atol=1e-9)
    aff_q = fit_affine_transform(local, noisy)
    assert np.abs(transform_points(aff_q, local) - scene).max() <= step


def test_box_params_round_trip():
    c = box_corners([0.1, -0.2, 0.3], [0.4, 0.5, 0.6], 0.7)
    center, size, yaw = box_params(c)
    assert np.allclose(center, [0.1, -0.2, 0.3]) and np.allclose(size, [0.4, 0.5, 0.6]) and yaw == pytest.approx(0.7)
    assert box_volume(c) == pytest.approx(0.4 * 0.5 * 0.6)


def test_iou_hand_worked_cases():
    unit = box_corners([0, 0, 0], [1, 1, 1], 0.0)
    assert box_iou(unit, unit) == pytest.approx(1.0)
    # disjoint: apart in X, and apart only in Y (same footprint)
    assert box_iou(unit, box_corners([3, 0, 0], [1, 1, 1], 0)) == 0.0
    assert box_iou(unit, box_corners([0, 1.5, 0], [1, 1, 1], 0)) == 0.0
    # half overlap along X: inter 0.5, union 1.5
    assert box_iou(unit, box_corners([0.5, 0, 0], [1, 1, 1], 0)) == pytest.approx(1 / 3)
    # a box inside another: 0.125 / 1
    assert box_iou(unit, box_corners([0, 0, 0], [0.5, 0.5, 0.5], 0.4)) == pytest.approx(0.125)
    # the unit square and the same square turned by 45°: the overlap is a regular octagon, the square
    # minus 4 corner triangles with legs 1 - 1/√2: area 1 - 2(1 - 1/√2)² = 2(√2 - 1) ≈ 0.828427
    rot = box_corners([0, 0, 0], [1, 1, 1], np.pi / 4)
    octagon = 2 * (np.sqrt(2) - 1)
    assert box_iou(unit, rot) == pytest.approx(octagon / (2 - octagon))
    # half the height overlapping multiplies the intersection by 1/2
    rot_up = box_corners([0, 0.5, 0], [1, 1, 1], np.pi / 4)
    assert box_iou(unit, rot_up) == pytest.approx(octagon / 2 / (2 - octagon / 2))
    # a square yawed by 90° is the same box
    assert box_iou(unit, box_corners([0, 0, 0], [1, 1, 1], np.pi / 2)) == pytest.approx(1.0)


def test_octagon_area_from_the_clipper():
    sq = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
    r = np.sqrt(0.5)
    diamond = np.array([[r, 0], [0, r], [-r, 0], [0, -r]])  # the square turned by 45°
    inter = clip_convex_polygons(sq, diamond)
    # by hand: the square minus 4 corner triangles with legs 1/2 - (r - 1/2) = 1 - r: 1 - 2(1 - r)^2
    assert abs(polygon_area(inter)) == pytest.approx(1 - 2 * (1 - r) ** 2)
    assert 1 - 2 * (1 - r) ** 2 == pytest.approx(2 * (np.sqrt(2) - 1))
    assert len(inter) == 8


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=6, max_size=6), st.lists(st.floats(0.05, 1), min_size=6, max_size=6),
       st.floats(-np.pi, np.pi), st.floats(-np.pi, np.pi))
def test_iou_symmetric_bounded_and_matches_sampling(centers, sizes, ya, yb):
    a = box_corners(centers[:3], sizes[:3], ya)
    b = box_corners(centers[3:], sizes[3:], yb)
    iou = box_iou(a, b)
    assert 0.0 <= iou <= 1.0
    assert iou == pytest.approx(box_iou(b, a), abs=1e-12)
    # Monte-Carlo check of the intersection volume with points uniform in box a
    rng = np.random.default_rng(0)
    local = rng.uniform(-0.5, 0.5, size=(20000, 3)) * sizes[:3]
    pts = local @ rotation_y(ya).T + centers[:3]
    in_b = np.abs((pts - centers[3:]) @ rotation_y(yb)) <= np.asarray(sizes[3:]) / 2  # to b's axes
    va, vb = np.prod(sizes[:3]), np.prod(sizes[3:])
    inter = in_b.all(axis=1).mean() * va
    assert iou == pytest.approx(inter / (va + vb - inter), abs=0.02)


def test_fit_of_a_flat_mesh_box_and_empty_boxes():
    # a flat canonical mesh (no extent in Y): that axis keeps scale 1, the rest is still exact
    local = aabb_corners([-0.5, 0.0, -0.25], [0.5, 0.0, 0.25])
    truth = np.eye(4)
    truth[:3, :3] = rotation_y(1.1) * [0.4, 1.0, 0.8]
    truth[:3, 3] = [0.2, -0.3, 0.1]
    fit = fit_box_transform(local, transform_points(truth, local))
    assert np.allclose(fit, truth, atol=1e-12)
    flat = box_corners([0, 0, 0], [1, 0, 1], 0)
    assert box_iou(flat, flat) == 0.0 and box_volume(flat) == 0.0


def test_grow_box_to_points_hand_example():
    # box [-1, 1]^3; points reach x = -3 and y = 1.5: x becomes [-3, 1], y [-1, 1.5], z stays [-1, 1]
    box = aabb_corners([-1, -1, -1], [1, 1, 1])
    pts = np.array([[-3.0, 0, 0], [0, 1.5, 0], [0.5, 0.5, 0.5]])
    np.testing.assert_allclose(grow_box_to_points(box, pts), aabb_corners([-3, -1, -1], [1, 1.5, 1]), atol=1e-12)


def test_grow_box_keeps_yaw_and_corner_order_and_never_shrinks():
    yaw, centre = np.deg2rad(35), np.array([0.2, 0.1, -0.3])
    small = box_corners(centre, [0.2, 0.4, 0.3], yaw)
    big = box_corners(centre + rotation_y(yaw) @ [0.1, 0, 0], [0.6, 0.4, 0.5], yaw)  # holds `small`
    rng = np.random.default_rng(0)
    w = rng.dirichlet(np.ones(8), 100)  # (100, 8) convex weights: points inside the big box
    inside = np.concatenate([big, w @ big])
    np.testing.assert_allclose(grow_box_to_points(small, inside), big, atol=1e-9)  # same yaw, same corner order
    np.testing.assert_allclose(grow_box_to_points(big, w @ small), big, atol=1e-9)  # points inside: unchanged


def test_grow_box_quantile_ignores_outliers():
    box = aabb_corners([-1, -1, -1], [1, 1, 1])
    rng = np.random.default_rng(1)
    pts = np.concatenate([rng.uniform(-0.9, 0.9, (99, 3)), [[50.0, 0, 0]]])
    np.testing.assert_allclose(grow_box_to_points(box, pts, quantile=0.02), box, atol=1e-12)
    assert grow_box_to_points(box, pts)[:, 0].max() == pytest.approx(50.0)
    np.testing.assert_allclose(grow_box_to_points(box, np.zeros((0, 3))), box, atol=1e-12)
    with pytest.raises(ValueError, match="quantile"):
        grow_box_to_points(box, pts, quantile=0.5)
