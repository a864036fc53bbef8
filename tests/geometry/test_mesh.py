"""Quantization and mesh cleaning on hand-worked cases."""

from __future__ import annotations

import numpy as np
import pytest

from pixarmesh.geometry.mesh import (
    drop_duplicate_faces,
    face_key_set,
    normalize_to_unit_cube,
    quantize_mesh,
    validate_mesh,
)
from pixarmesh.geometry.quantize import dequantize, quantize


def test_quantize_formula_and_round_trip():
    n = 4  # bins [-1,-.5) [-.5,0) [0,.5) [.5,1]
    x = np.array([-1.0, -0.75, -0.5, -1e-9, 0.0, 0.49, 0.5, 1.0, 2.0, -3.0])
    assert quantize(x, n).tolist() == [0, 0, 1, 1, 2, 2, 3, 3, 3, 0]
    assert dequantize(np.arange(4), 4).tolist() == [-0.75, -0.25, 0.25, 0.75]
    q = np.arange(512)
    assert np.array_equal(quantize(dequantize(q, 512), 512), q)
    with pytest.raises(ValueError, match="NaN or infinite"):
        quantize(np.array([0.0, np.nan]), 8)


def test_quantize_mesh_merges_and_drops():
    n = 4
    v = np.array([[-0.9, -0.9, -0.9], [-0.8, -0.8, -0.8],  # same cell -> merged
                  [0.9, -0.9, -0.9], [-0.9, 0.9, -0.9], [0.9, 0.9, 0.9],
                  [0.0, 0.0, 0.0]])  # unreferenced
    f = np.array([[0, 2, 3],
                  [1, 2, 3],  # duplicate of the first after merging
                  [3, 2, 0],  # same vertices, other orientation: duplicate too
                  [0, 1, 2],  # degenerate after merging
                  [2, 3, 4]])
    qv, qf = quantize_mesh(v, f, n)
    assert qv.tolist() == [[0, 0, 0], [3, 0, 0], [0, 3, 0], [3, 3, 3]]
    assert qf.tolist() == [[0, 1, 2], [1, 2, 3]]


def test_validate_mesh_errors():
    v = np.zeros((3, 3))
    with pytest.raises(ValueError, match=r"shape \(V, 3\)"):
        validate_mesh(np.zeros((3, 2)), [[0, 1, 2]])
    with pytest.raises(ValueError, match="triangles"):
        validate_mesh(v, [[0, 1, 2, 0]])
    with pytest.raises(ValueError, match="face index 3 is out of range for 3 vertices"):
        validate_mesh(v, [[0, 1, 3]])
    with pytest.raises(ValueError, match="face index -1"):
        validate_mesh(v, [[0, 1, -1]])
    with pytest.raises(ValueError, match="NaN or infinite coordinates .first: vertex 1"):
        validate_mesh(np.array([[0, 0, 0], [np.inf, 0, 0], [1, 1, 1.0]]), [[0, 1, 2]])
    with pytest.raises(ValueError, match="integers"):
        validate_mesh(v, np.array([[0, 1, 1.5]]))
    assert validate_mesh(v, np.zeros((0,)))[1].shape == (0, 3)


def test_face_key_set_orientation():
    v = np.eye(3)
    assert face_key_set(v, [[0, 1, 2]]) == face_key_set(v, [[2, 1, 0]])
    assert face_key_set(v, [[0, 1, 2]], oriented=True) == face_key_set(v, [[1, 2, 0]], oriented=True)
    assert face_key_set(v, [[0, 1, 2]], oriented=True) != face_key_set(v, [[2, 1, 0]], oriented=True)


def test_normalize_to_unit_cube():
    v = np.array([[1.0, 2.0, 3.0], [3.0, 3.0, 3.5]])
    out, centre, scale = normalize_to_unit_cube(v, 0.95)
    assert np.allclose(centre, [2.0, 2.5, 3.25]) and np.isclose(scale, 0.95)
    assert np.allclose(out.max(axis=0)[0], 0.95) and np.allclose(out.min(axis=0)[0], -0.95)
    assert np.allclose((out.max(0) + out.min(0)) / 2, 0)
    with pytest.raises(ValueError, match="coincide"):
        normalize_to_unit_cube(np.ones((4, 3)))


def test_quantize_mesh_matches_the_row_wise_reference():
    """The 1-D-key implementation gives exactly what np.unique over rows gives."""
    import trimesh

    rng = np.random.default_rng(0)
    mesh = trimesh.creation.icosphere(subdivisions=3)
    v = mesh.vertices * rng.uniform(0.5, 1.0, 3)
    f = np.concatenate([mesh.faces, mesh.faces[:50, ::-1], rng.integers(0, len(v), (30, 3))])
    for n in (16, 512):
        qv, qf = quantize_mesh(v, f, n)
        q = quantize(v, n)
        cells, cell_of = np.unique(q, axis=0, return_inverse=True)
        ref = cell_of.reshape(-1)[f]
        ref = ref[(ref[:, 0] != ref[:, 1]) & (ref[:, 1] != ref[:, 2]) & (ref[:, 0] != ref[:, 2])]
        _, first = np.unique(np.sort(ref, axis=1), axis=0, return_index=True)
        ref = ref[np.sort(first)]
        assert np.array_equal(qv[qf], cells[ref])


def test_drop_duplicate_faces_keeps_the_first_in_any_order_and_orientation():
    f = np.array([[0, 1, 2], [2, 1, 0], [1, 2, 0], [0, 2, 3], [3, 2, 0], [4, 5, 6]])
    np.testing.assert_array_equal(drop_duplicate_faces(f), [[0, 1, 2], [0, 2, 3], [4, 5, 6]])
    # past 2^21 vertices the packed key would wrap: these two faces must both survive
    big = np.array([[0, 1358403, 1400000], [2049638, 2049639, 2951616]])
    np.testing.assert_array_equal(drop_duplicate_faces(big, 3_000_000), big)
    np.testing.assert_array_equal(drop_duplicate_faces(np.vstack([big, big[::-1, ::-1]]), 3_000_000), big)
    assert drop_duplicate_faces(np.zeros((0, 3), np.int64)).shape == (0, 3)
