"""Planar decimation: remove every vertex whose removal leaves the surface unchanged.

pymeshlab has no such filter (its quadric collapse always runs to a face target, and
fast-simplification's "lossless" mode lets open borders slide and misses tilted planes), so this is a
constrained half-edge collapse of our own. A vertex `u` is removed by collapsing it into a neighbour
`v` (positions never move) when

- `u` is flat: every edge at `u` has two faces that are coplanar (within `dist_tol`) — `u` may go to
  any neighbour; or
- `u` lies on a straight feature line: exactly two of its edges are features (a crease between
  non-coplanar faces, or an open border), and `u` lies on the segment between their other ends `a`
  and `b` (within `dist_tol`) — `u` may go only to `a` or `b`, so the line stays straight;

and the collapse is valid: the one-ring of `u` is a single disc with no non-manifold edge, the link
condition holds (the common neighbours of `u` and `v` are exactly the apexes of the faces on edge
`uv`, so no edge or face is duplicated), and no remaining face flips or degenerates. Every face then
stays inside its original plane and covers the same area, so a finely tessellated box comes back as
12 faces and a tessellated square as 2, while curved surfaces (no flat vertex) are untouched.

Among a vertex's allowed targets the one with the fewest faces goes first (then the nearest), so no
hub vertex with a huge fan forms. A vectorized filter (`_candidates`: vertices with 0 or 2 feature
edges) picks the vertices to try; the loop itself is compiled (`_planar_core`).
"""

from __future__ import annotations

import numpy as np

from pixarmesh.preprocess._planar_core import collapse_flat

__all__ = ["planar_decimate"]


def _face_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Unit normals (F, 3); zero for degenerate faces."""
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # (F, 3)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def _candidates(v: np.ndarray, f: np.ndarray, dist_tol: float) -> np.ndarray:
    """Vertices with 0 or 2 feature edges (a cheap, vectorized filter; the exact test comes later)."""
    half = np.stack([f, np.roll(f, -1, axis=1)], axis=-1).reshape(-1, 2)  # (3F, 2) directed edges
    face_of = np.repeat(np.arange(len(f)), 3)  # (3F,)
    key = np.sort(half, axis=1)
    code = key[:, 0] * len(v) + key[:, 1]  # (3F,) one int64 per undirected edge
    codes, edge_id, counts = np.unique(code, return_inverse=True, return_counts=True)
    edges = np.stack([codes // len(v), codes % len(v)], axis=1)  # (E, 2)
    edge_id = edge_id.reshape(-1)  # (3F,) undirected edge of each half-edge
    n = _face_normals(v, f)  # (F, 3)
    feature = counts != 2  # (E,) borders and non-manifold edges
    order = np.argsort(edge_id, kind="stable")
    two = counts[edge_id[order]] == 2
    pairs = order[two].reshape(-1, 2)  # (E2, 2) the two half-edges of each two-face edge
    f1, f2 = face_of[pairs[:, 0]], face_of[pairs[:, 1]]  # (E2,)
    off12 = np.abs(np.einsum("ikj,ij->ik", v[f[f2]] - v[f[f1, 0]][:, None], n[f1])).max(axis=1)
    off21 = np.abs(np.einsum("ikj,ij->ik", v[f[f1]] - v[f[f2, 0]][:, None], n[f2])).max(axis=1)
    same_side = np.einsum("ij,ij->i", n[f1], n[f2]) > 0
    flat = same_side & (np.maximum(off12, off21) <= dist_tol) & n[f1].any(axis=1) & n[f2].any(axis=1)
    feature[edge_id[pairs[~flat, 0]]] = True
    per_vertex = np.bincount(edges[feature].reshape(-1), minlength=len(v))
    referenced = np.bincount(f.reshape(-1), minlength=len(v)) > 0
    return np.flatnonzero(referenced & ((per_vertex == 0) | (per_vertex == 2)))


def planar_decimate(
    vertices: np.ndarray, faces: np.ndarray, dist_tol: float = 1e-5, min_area: float = 1e-12
) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V', 3) float64, faces (F', 3) int64) with flat and straight-line vertices removed.

    `dist_tol` is how far (in the mesh's units; the pipeline uses the canonical frame) a vertex may
    sit off a plane or line and still count as on it; `min_area` is the smallest face area a collapse
    may create. Unreferenced vertices are dropped; the output keeps the input's vertex order.
    """
    v = np.ascontiguousarray(vertices, dtype=np.float64)  # (V, 3); contiguous: one compiled signature
    f = np.ascontiguousarray(np.asarray(faces, dtype=np.int64).reshape(-1, 3))  # (F, 3)
    if len(f) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    candidates = _candidates(v, f, dist_tol)
    if len(candidates) == 0:
        return _compact(v, f)
    out, alive = collapse_flat(v, f, np.ascontiguousarray(candidates, np.int64), float(dist_tol), 2.0 * float(min_area))
    return _compact(v, out[alive])


def _compact(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop unreferenced vertices (keeping the order of the rest)."""
    used, inverse = np.unique(f.reshape(-1), return_inverse=True)
    return v[used], inverse.reshape(-1, 3).astype(np.int64)
