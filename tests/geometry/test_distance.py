"""Point-to-mesh distances, seeded surface samples and the Hausdorff distance on hand-worked cases."""

from __future__ import annotations

import numpy as np
import pytest

from pixarmesh.geometry.distance import hausdorff_distance, point_mesh_distance, surface_samples


def _square(lo: float, hi: float, z: float = 0.0):
    v = np.array([[lo, lo, z], [hi, lo, z], [hi, hi, z], [lo, hi, z]], np.float64)
    return v, np.array([[0, 1, 2], [0, 2, 3]], np.int64)


def test_point_mesh_distance_hand_cases():
    v, f = _square(0.0, 1.0)
    pts = np.array([[0.5, 0.5, 0.3], [0.2, 0.7, 0.0], [2.0, 2.0, 0.0], [-3.0, 0.5, 4.0]])
    np.testing.assert_allclose(point_mesh_distance(pts, v, f), [0.3, 0.0, np.sqrt(2.0), 5.0], atol=1e-6)


def test_surface_samples_are_seeded_on_the_surface_and_area_uniform():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [3, 0, 1], [3, 1, 1]], np.float64)
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6]])  # a unit square (area 1) and a triangle of area 1.5 at z = 1
    pts = surface_samples(v, f, 20000, seed=3)
    assert pts.shape == (7 + 20000, 3) and np.array_equal(pts[:7], v)
    np.testing.assert_array_equal(pts, surface_samples(v, f, 20000, seed=3))
    assert not np.array_equal(pts, surface_samples(v, f, 20000, seed=4))
    assert point_mesh_distance(pts, v, f).max() < 1e-6
    assert np.mean(np.isclose(pts[7:, 2], 1.0)) == pytest.approx(1.5 / 2.5, abs=0.02)
    flat = surface_samples(v, np.array([[0, 1, 1]]), 100)  # no area: the vertices alone
    assert np.array_equal(flat, v)


def test_hausdorff_of_parallel_squares_is_their_gap():
    a, b = _square(0.0, 1.0), _square(0.0, 1.0, z=0.1)
    assert hausdorff_distance(*a, *b) == pytest.approx(0.1, rel=1e-5)


def test_hausdorff_is_symmetric_max_of_both_directions_and_reproducible():
    big, small = _square(0.0, 1.0), _square(0.0, 0.5)
    # small -> big is 0 everywhere; big -> small peaks at the corner (1, 1): distance to (0.5, 0.5)
    expected = np.hypot(0.5, 0.5)
    assert hausdorff_distance(*small, *big) == pytest.approx(expected, rel=1e-5)
    assert hausdorff_distance(*big, *small) == pytest.approx(expected, rel=1e-5)
    bumpy = (np.array([[0, 0, 0], [1, 0, 0.2], [1, 1, 0], [0, 1, 0.1]], np.float64), big[1])
    assert hausdorff_distance(*bumpy, *big, samples=500) == hausdorff_distance(*bumpy, *big, samples=500)
