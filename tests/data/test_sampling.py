"""Sampling helpers: index draws, 3 x 3 erosion, normals from (8-bit quantized) depth maps and Open3D KNN."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pixarmesh.data.sampling import depth_normals, draw, erode3x3, knn_normals, normal_scales, smooth_depth
from pixarmesh.data.schema import decode_depth, encode_depth
from pixarmesh.geometry.camera import pixel_rays


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 5000), k=st.integers(1, 3000), seed=st.integers(0, 99))
def test_draw_sizes_range_and_repeats(n, k, seed):
    idx = draw(n, k, np.random.default_rng(seed))
    assert idx.shape == (k,) and idx.min() >= 0 and idx.max() < n
    if k <= n < 8 * k:
        assert len(np.unique(idx)) == k  # without replacement
    if n < k:
        assert len(np.unique(idx)) == n  # every index at least once


def test_erode3x3_hand_example():
    m = np.zeros((6, 7), bool)
    m[1:5, 1:6] = True  # 4 x 5 block
    e = erode3x3(m)
    expect = np.zeros_like(m)
    expect[2:4, 2:5] = True
    np.testing.assert_array_equal(e, expect)
    full = np.ones((4, 4), bool)
    assert erode3x3(full).sum() == 4  # the image border counts as outside


def _plane_depth(h, w, normal, offset):
    """Exact depth of the plane n . p = c seen through a 484 x 648-like pinhole."""
    K = np.array([[500.0, 0, (w - 1) / 2], [0, 500.0, (h - 1) / 2], [0, 0, 1]])
    rows, cols = np.divmod(np.arange(h * w), w)
    rays = pixel_rays(K, rows, cols).reshape(h, w, 3)
    return rays, offset / (rays @ normal)


def test_normals_of_a_quantized_slanted_plane_at_full_resolution():
    h, w = 484, 648
    n = np.array([0.0, -0.8, -0.6])  # a floor-like plane, facing the camera (n . p < 0 in front)
    rays, d = _plane_depth(h, w, n, -2.0)
    d = decode_depth(encode_depth(d))  # the 3.9 cm staircase of the packed depth
    raw = depth_normals(rays * d[..., None])
    size, span = normal_scales(w)
    smooth = depth_normals(rays * smooth_depth(d, size)[..., None], span)
    cos_raw = np.abs(raw.reshape(-1, 3) @ n)
    cos_smooth = np.abs(smooth.reshape(-1, 3) @ n)
    assert np.median(cos_smooth) > 0.995
    assert np.median(cos_raw) < np.median(cos_smooth) - 0.05  # what smoothing is for
    np.testing.assert_allclose(np.linalg.norm(smooth, axis=-1), 1, atol=1e-5)
    assert (np.einsum("hwc,hwc->hw", smooth, rays) < 0).all()  # facing the camera


def test_smooth_depth_keeps_invalid_pixels_and_constant_depth():
    d = np.full((20, 30), 2.5, np.float32)
    d[5:8, 10:12] = np.nan
    s = smooth_depth(d, 5)
    assert np.isnan(s[5:8, 10:12]).all()
    np.testing.assert_allclose(s[np.isfinite(s)], 2.5, rtol=1e-6)  # invalid neighbours do not pull it


# --- Open3D KNN normals (data.normal_estimator: knn) ---------------------------------------------------------
def test_knn_normals_of_a_plane_are_its_normal_up_to_sign():
    rng = np.random.default_rng(0)
    n = np.array([1.0, 2.0, -2.0]) / 3.0
    u = np.cross(n, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    w = np.cross(n, u)
    ab = rng.uniform(-0.5, 0.5, (2000, 2))
    points = 0.3 * n + ab[:, :1] * u + ab[:, 1:] * w  # the plane n . p = 0.3
    normals = knn_normals(points)
    assert normals.shape == (2000, 3) and normals.dtype == np.float32
    np.testing.assert_allclose(np.abs(normals @ n), 1.0, atol=1e-5)


def test_knn_normals_of_a_sphere_are_radial_and_unoriented():
    rng = np.random.default_rng(1)
    p = rng.normal(size=(4096, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)  # the official count of object points on a unit sphere
    normals = knn_normals(0.8 * p + 0.1)
    cos = np.einsum("ij,ij->i", normals, p)
    assert np.abs(cos).min() > 0.97 and np.median(np.abs(cos)) > 0.995
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)
    # no orientation step: Open3D's eigen solver leaves signs inward and outward
    assert 0.05 < (cos < 0).mean() < 0.95


def test_knn_normals_are_the_least_squares_plane_of_30_neighbours():
    # an independent computation: the smallest-eigenvalue eigenvector of each point's 30-NN covariance
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(2)
    xy = rng.uniform(-1, 1, (800, 2))
    points = np.c_[xy, 0.3 * np.sin(2 * xy[:, 0]) * xy[:, 1] + 0.01 * rng.normal(size=800)]
    _, nn = cKDTree(points).query(points, k=30)
    nb = points[nn] - points[nn].mean(axis=1, keepdims=True)  # (N, 30, 3)
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))
    expected = vecs[:, :, 0]
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", knn_normals(points), expected)), 1.0, atol=1e-4)


def test_knn_normals_bad_input():
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        knn_normals(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="NaN or infinite"):
        knn_normals(np.array([[0, 0, 0], [np.nan, 0, 0], [1, 1, 1.0]]))
    with pytest.raises(ValueError, match="at least 3"):
        knn_normals(np.zeros((5, 3)), k=2)
