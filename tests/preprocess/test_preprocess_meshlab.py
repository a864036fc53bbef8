"""The pymeshlab steps on hand-worked cases: merge distance and face targets (Hausdorff: tests/geometry/test_distance.py)."""

from __future__ import annotations

import numpy as np
import pytest

from pixarmesh.preprocess.meshlab import merge_close_vertices, quadric_decimate
from pixarmesh.preprocess.sdf_shapes import sdf_mesh


def _square(lo: float, hi: float, z: float = 0.0):
    v = np.array([[lo, lo, z], [hi, lo, z], [hi, hi, z], [lo, hi, z]], np.float64)
    return v, np.array([[0, 1, 2], [0, 2, 3]], np.int64)


def _split_strip(gap: float):
    """Two triangles meant to share the edge x = 1, with the right one's copy of it moved by `gap`."""
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [1 + gap, 0, 0], [1 + gap, 1, 0], [2, 0.5, 0]], np.float64)
    return v, np.array([[0, 1, 2], [3, 5, 4]], np.int64)


@pytest.mark.parametrize("q", [128, 1024])
def test_merge_joins_vertices_closer_than_one_over_q_only(q):
    v, f = merge_close_vertices(*_split_strip(0.4 / q), 1.0 / q)
    assert len(v) == 4 and len(f) == 2  # the two copies of the shared edge became one
    v, f = merge_close_vertices(*_split_strip(1.5 / q), 1.0 / q)
    assert len(v) == 6 and len(f) == 2


def test_merge_drops_faces_that_collapse():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1e-4, 0, 0]], np.float64)
    f = np.array([[0, 1, 2], [0, 3, 2]], np.int64)  # the second triangle is a sliver 1e-4 wide
    mv, mf = merge_close_vertices(v, f, 1.0 / 128)
    assert len(mf) == 1 and len(mv) == 3


@pytest.mark.parametrize("target", [800, 2000])
def test_quadric_meets_the_target(target):
    v, f = sdf_mesh("torus", 40)  # ~6.6k faces
    dv, df = quadric_decimate(v, f, target)
    assert target - 10 <= len(df) <= target and df.max() < len(dv)
    small_v, small_f = _square(0.0, 1.0)
    sv, sf = quadric_decimate(small_v, small_f, 800)  # already under the target: unchanged
    assert len(sf) == 2 and np.allclose(np.sort(sv, axis=0), np.sort(small_v, axis=0))

