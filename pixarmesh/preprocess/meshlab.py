"""The pymeshlab steps: vertex merging and quadric edge collapse (the Hausdorff distance is `geometry.distance`).

Filter names and parameters are those of the installed pymeshlab (2025.7: `meshing_merge_close_vertices`,
`meshing_decimation_quadric_edge_collapse`, `PureValue`). Every function
takes and returns plain arrays: (vertices (V, 3) float64, faces (F, 3) int64).
"""

from __future__ import annotations

import numpy as np
import pymeshlab

from pixarmesh.geometry.mesh import drop_duplicate_faces

__all__ = ["merge_close_vertices", "bulk_reduce", "quadric_decimate", "clean"]

# fast-simplification does the bulk of a large reduction, down to this many faces (or to PRE_FACTOR x
# the target, whichever is larger); pymeshlab's better-placed collapses do the rest. Measured on 60k-130k
# face marching-cubes shapes: same Hausdorff distance as pymeshlab alone (within +-15 %), ~8x faster.
PRE_FACTOR = 5


def _meshset(vertices: np.ndarray, faces: np.ndarray) -> pymeshlab.MeshSet:
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int32)))
    return ms


def _arrays(ms: pymeshlab.MeshSet) -> tuple[np.ndarray, np.ndarray]:
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), np.float64), np.asarray(m.face_matrix(), np.int64)


def _clean(ms: pymeshlab.MeshSet) -> None:
    """Drop zero-area faces, repeated faces (the first kept: pymeshlab keeps an arbitrary one of a face
    and its reversed twin, which turned two-sided sheets into a patchwork of up and down faces) and
    unreferenced vertices, in place."""
    ms.meshing_remove_null_faces()
    v, f = _arrays(ms)
    kept = drop_duplicate_faces(f, len(v))
    if len(kept) < len(f):
        ms.add_mesh(pymeshlab.Mesh(v, kept.astype(np.int32)))
    ms.meshing_remove_unreferenced_vertices()


def clean(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop zero-area and duplicate faces and unreferenced vertices."""
    ms = _meshset(vertices, faces)
    _clean(ms)
    return _arrays(ms)


def merge_close_vertices(vertices: np.ndarray, faces: np.ndarray, distance: float) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices closer than `distance` (absolute units), then clean."""
    ms = _meshset(vertices, faces)
    ms.meshing_merge_close_vertices(threshold=pymeshlab.PureValue(distance))
    _clean(ms)
    return _arrays(ms)


def bulk_reduce(vertices: np.ndarray, faces: np.ndarray, target: int) -> tuple[np.ndarray, np.ndarray]:
    """fast-simplification down to max(PRE_FACTOR * target, 20000) faces; smaller meshes pass through."""
    v, f = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    keep = max(PRE_FACTOR * int(target), 20000)
    if len(f) <= keep:
        return v, f
    import fast_simplification

    v, f = fast_simplification.simplify(v, f, target_count=keep)
    return np.asarray(v, np.float64), np.asarray(f, np.int64)


def quadric_decimate(vertices: np.ndarray, faces: np.ndarray, target: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadric-error edge collapse to at most `target` faces (a mesh already there is returned cleaned).

    Large inputs first go through `bulk_reduce`; pymeshlab then collapses with optimal placement,
    normal and boundary preservation and its planar quadric (flat regions stay flat).
    """
    v, f = bulk_reduce(vertices, faces, target)
    ms = _meshset(v, f)
    if len(f) > target:
        ms.meshing_decimation_quadric_edge_collapse(
            targetfacenum=int(target), qualitythr=0.3, preserveboundary=True, boundaryweight=1.0,
            preservenormal=True, optimalplacement=True, planarquadric=True, autoclean=True,
        )
    _clean(ms)
    return _arrays(ms)
