"""Planar decimation: tessellated flat shapes come back minimal, curved ones untouched."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from preprocess_meshes import grid_plane, voxel_surface

from pixarmesh.preprocess.planar import planar_decimate
from pixarmesh.preprocess.sdf_shapes import sdf_mesh


def _box(subdivisions: int, rotation_seed: int | None = None) -> trimesh.Trimesh:
    box = trimesh.creation.box((1.0, 1.5, 0.7))
    for _ in range(subdivisions):
        box = box.subdivide()
    if rotation_seed is not None:
        box.apply_transform(trimesh.transformations.random_rotation_matrix(np.random.default_rng(rotation_seed).random(3)))
    return box


def _corner_set(points: np.ndarray) -> set:
    return {tuple(np.round(p, 9)) for p in points}


@pytest.mark.parametrize("rotation_seed", [None, 3])
def test_tessellated_box_comes_back_as_12_faces(rotation_seed):
    box = _box(4, rotation_seed)  # 3072 faces
    v, f = planar_decimate(box.vertices, box.faces)
    out = trimesh.Trimesh(v, f, process=False)
    assert len(f) == 12 and len(v) == 8
    corners = trimesh.creation.box((1.0, 1.5, 0.7))
    if rotation_seed is not None:
        corners.apply_transform(trimesh.transformations.random_rotation_matrix(np.random.default_rng(rotation_seed).random(3)))
    assert _corner_set(v) == _corner_set(corners.vertices)
    assert out.is_watertight and out.is_winding_consistent
    assert np.isclose(out.volume, 1.0 * 1.5 * 0.7) and np.isclose(out.area, box.area)


def test_tessellated_plane_comes_back_as_2_faces():
    v, f = grid_plane(16)  # 512 faces, open border
    v2, f2 = planar_decimate(v, f)
    assert len(f2) == 2
    assert _corner_set(v2) == {(-1.0, -1.0, 0.0), (1.0, -1.0, 0.0), (1.0, 1.0, 0.0), (-1.0, 1.0, 0.0)}
    assert np.isclose(trimesh.Trimesh(v2, f2).area, 4.0)
    # orientation kept: every face still points +z
    n = np.cross(v2[f2[:, 1]] - v2[f2[:, 0]], v2[f2[:, 2]] - v2[f2[:, 0]])
    assert (n[:, 2] > 0).all()


def test_non_convex_l_prism_is_minimal_and_keeps_its_volume():
    occ = np.zeros((8, 8, 4), bool)
    occ[:8, :4] = True
    occ[:4, :8] = True
    v, f = voxel_surface(occ)  # 448 faces
    v2, f2 = planar_decimate(v, f)
    out = trimesh.Trimesh(v2, f2, process=False)
    # two L-shaped hexagon caps (4 triangles each) + 6 rectangular sides (2 each)
    assert len(f2) == 20 and len(v2) == 12
    assert out.is_watertight and np.isclose(out.volume, 192.0) and np.isclose(out.area, 224.0)


def test_irregular_in_plane_tessellation_of_a_cube():
    v, f = voxel_surface(np.ones((6, 6, 6), bool))
    lo, hi = v.min(0), v.max(0)
    rng = np.random.default_rng(1)
    free = ~(np.isclose(v, lo) | np.isclose(v, hi))  # move each vertex only within its face/edge
    v = v + free * rng.uniform(-0.3, 0.3, v.shape)
    v2, f2 = planar_decimate(v, f)
    assert len(f2) == 12 and np.isclose(trimesh.Trimesh(v2, f2).volume, 216.0)


def test_curved_surface_is_untouched():
    v, f = sdf_mesh("torus", 32)
    v2, f2 = planar_decimate(v, f)
    assert len(f2) == len(f)
    assert {tuple(sorted(map(tuple, v2[t]))) for t in f2} == {tuple(sorted(map(tuple, v[t]))) for t in f}


def test_empty_mesh():
    v, f = planar_decimate(np.zeros((0, 3)), np.zeros((0, 3), np.int64))
    assert v.shape == (0, 3) and f.shape == (0, 3)


@settings(max_examples=8, deadline=None)
@given(st.integers(1, 3), st.integers(0, 10_000), st.floats(0.1, 3.0), st.floats(0.1, 3.0))
def test_subdivided_rotated_boxes_of_any_shape(subdivisions, seed, sy, sz):
    box = trimesh.creation.box((1.0, sy, sz))
    for _ in range(subdivisions):
        box = box.subdivide()
    box.apply_transform(trimesh.transformations.random_rotation_matrix(np.random.default_rng(seed).random(3)))
    v, f = planar_decimate(box.vertices, box.faces)
    assert len(f) == 12
    assert np.isclose(trimesh.Trimesh(v, f).volume, sy * sz, rtol=1e-9)
