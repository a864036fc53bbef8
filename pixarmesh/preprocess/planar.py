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
"""

from __future__ import annotations

from collections import deque

import numpy as np

__all__ = ["planar_decimate"]


def _face_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Unit normals (F, 3); zero for degenerate faces."""
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # (F, 3)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _unit(a):
    length = _dot(a, a) ** 0.5
    return (a[0] / length, a[1] / length, a[2] / length) if length > 0 else (0.0, 0.0, 0.0)


class _Decimator:
    """The collapse loop. Plain Python lists and tuples: the per-vertex work is on 3-vectors, where
    numpy's call overhead would dominate."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, dist_tol: float, min_area: float):
        self.v = [tuple(p) for p in vertices.tolist()]  # V x (x, y, z), never moved
        self.f = faces.tolist()  # F x [a, b, c]; rows of dead faces are stale
        self.alive = [True] * len(self.f)
        normals = _face_normals(vertices, faces)  # (F, 3)
        offsets = np.einsum("ij,ij->i", normals, vertices[faces[:, 0]])  # (F,) plane: n . p = d
        self.n = [tuple(n) if any(n) else None for n in normals.tolist()]  # F x unit normal (None: degenerate)
        self.d = offsets.tolist()
        self.dist_tol = dist_tol
        self.min_area2 = 2.0 * min_area  # twice the area, the cross-product length
        # vertex -> faces and vertex -> neighbours, built on first use from a CSR table of the input:
        # a mesh with a few flat vertices pays nothing for the rest
        corner_order = np.argsort(faces.reshape(-1), kind="stable")  # (3F,)
        self._csr_faces = corner_order // 3  # (3F,) face of each corner, grouped by vertex
        self._csr_start = np.concatenate([[0], np.cumsum(np.bincount(faces.reshape(-1), minlength=len(vertices)))])
        self._vf: dict[int, set[int]] = {}
        self.modified: set[int] = set()  # faces whose row changed
        self._vv: dict[int, set[int]] = {}

    def vf(self, x: int) -> set[int]:
        """Faces at vertex x (live, authoritative once built)."""
        got = self._vf.get(x)
        if got is None:
            lo, hi = self._csr_start[x], self._csr_start[x + 1]
            got = {fi for fi in self._csr_faces[lo:hi].tolist() if self.alive[fi] and x in self.f[fi]}
            self._vf[x] = got
        return got

    def vv(self, x: int) -> set[int]:
        """Neighbours of vertex x."""
        got = self._vv.get(x)
        if got is None:
            got = {y for fi in self.vf(x) for y in self.f[fi]}
            got.discard(x)
            self._vv[x] = got
        return got

    # --- geometry tests ---------------------------------------------------------------------------
    def _coplanar(self, f1: int, f2: int, u: int, w: int) -> bool:
        """Faces f1, f2 on edge (u, w) lie in one plane, same side up: each face's apex (the corner off
        the shared edge) is within `dist_tol` of the other face's plane."""
        n1, n2 = self.n[f1], self.n[f2]
        if n1 is None or n2 is None or _dot(n1, n2) <= 0:
            return False
        a1 = next(x for x in self.f[f1] if x != u and x != w)
        a2 = next(x for x in self.f[f2] if x != u and x != w)
        tol = self.dist_tol
        return abs(_dot(self.v[a2], n1) - self.d[f1]) <= tol and abs(_dot(self.v[a1], n2) - self.d[f2]) <= tol

    def _on_segment(self, u: int, a: int, b: int) -> bool:
        pu, pa, pb = self.v[u], self.v[a], self.v[b]
        ab = _sub(pb, pa)
        length2 = _dot(ab, ab)
        if length2 == 0:
            return False
        t = _dot(_sub(pu, pa), ab) / length2
        if not 0.0 < t < 1.0:
            return False
        off = (pa[0] + t * ab[0] - pu[0], pa[1] + t * ab[1] - pu[1], pa[2] + t * ab[2] - pu[2])
        return _dot(off, off) <= self.dist_tol**2

    # --- topology ---------------------------------------------------------------------------------
    def _fan(self, u: int) -> dict[int, list[int]] | None:
        """Neighbour -> faces on edge (u, neighbour), or None when the one-ring is not a single disc."""
        fids = self.vf(u)
        if not fids:
            return None
        nb: dict[int, list[int]] = {}
        for fi in fids:
            for w in self.f[fi]:
                if w != u:
                    nb.setdefault(w, []).append(fi)
        borders = 0
        for fl in nb.values():
            if len(fl) > 2:
                return None  # non-manifold edge
            borders += len(fl) == 1
        if not ((borders == 0 and len(fids) == len(nb)) or (borders == 2 and len(fids) == len(nb) - 1)):
            return None
        # the faces must form one connected fan
        start = next(iter(fids))
        seen, stack = {start}, [start]
        while stack:
            fi = stack.pop()
            for w in self.f[fi]:
                if w == u:
                    continue
                for fj in nb[w]:
                    if fj not in seen:
                        seen.add(fj)
                        stack.append(fj)
        return nb if len(seen) == len(fids) else None

    def _targets(self, u: int, nb: dict[int, list[int]]) -> list[int]:
        """Neighbours `u` may collapse into without changing the surface (nearest first)."""
        features = [w for w, fl in nb.items() if len(fl) == 1 or not self._coplanar(fl[0], fl[1], u, w)]
        if not features:
            targets = list(nb)
        elif len(features) == 2 and self._on_segment(u, features[0], features[1]):
            targets = features
        else:
            return []
        # low-degree targets first (no hub vertex with a huge fan forms), then the nearest
        pu = self.v[u]
        return sorted(targets, key=lambda w: (len(self.vf(w)), _dot(_sub(self.v[w], pu), _sub(self.v[w], pu))))

    def _try_collapse(self, u: int, w: int, nb: dict[int, list[int]]) -> bool:
        shared = set(nb[w])  # faces on edge (u, w): they vanish
        apexes = {x for fi in shared for x in self.f[fi]} - {u, w}
        if (self.vv(u) & self.vv(w)) != apexes:
            return False  # link condition: the common neighbours of u and w are the apexes
        v = self.v
        new_rows = []
        for fi in self.vf(u):
            if fi in shared:
                continue
            row = [w if x == u else x for x in self.f[fi]]
            p0 = v[row[0]]
            cross = _cross(_sub(v[row[1]], p0), _sub(v[row[2]], p0))
            if self.n[fi] is None or _dot(cross, self.n[fi]) <= self.min_area2:
                return False  # would flip or degenerate
            new_rows.append((fi, row, cross))
        for fi in shared:
            self.alive[fi] = False
            for x in self.f[fi]:
                self.vf(x).discard(fi)
        for fi, row, cross in new_rows:
            self.modified.add(fi)
            self.f[fi] = row
            self.n[fi] = n = _unit(cross)
            self.d[fi] = _dot(n, v[row[0]])
            self.vf(w).add(fi)
        self.vf(u).clear()
        for x in self.vv(u):
            self.vv(x).discard(u)
            if x != w:
                self.vv(x).add(w)
                self.vv(w).add(x)
        self.vv(u).clear()
        return True

    def run(self, candidates: np.ndarray) -> None:
        queue = deque(candidates.tolist())
        queued = [False] * len(self.v)
        for u in queue:
            queued[u] = True
        while queue:
            u = queue.popleft()
            queued[u] = False
            nb = self._fan(u)
            if nb is None:
                continue
            for w in self._targets(u, nb):
                if self._try_collapse(u, w, nb):
                    for x in nb:
                        if not queued[x]:
                            queued[x] = True
                            queue.append(x)
                    break

    def result(self, vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The input arrays with the collapses applied (vertices never moved, so they are reused)."""
        f = faces.copy()  # (F, 3)
        changed = sorted(self.modified)
        if changed:
            f[changed] = np.array([self.f[fi] for fi in changed], np.int64)
        return _compact(vertices, f[np.array(self.alive, bool)])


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
    v = np.asarray(vertices, dtype=np.float64)  # (V, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)  # (F, 3)
    if len(f) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    candidates = _candidates(v, f, dist_tol)
    if len(candidates) == 0:
        return _compact(v, f)
    dec = _Decimator(v, f, dist_tol, min_area)
    dec.run(candidates)
    return dec.result(v, f)


def _compact(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop unreferenced vertices (keeping the order of the rest)."""
    used, inverse = np.unique(f.reshape(-1), return_inverse=True)
    return v[used], inverse.reshape(-1, 3).astype(np.int64)
