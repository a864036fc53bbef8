"""Mesh checks and cleaning shared by the tokenizers, preprocessing and data code.

- `validate_mesh`: shapes, finiteness and index range, with a `ValueError` that says what is wrong;
- `quantize_mesh`: quantize to N bins, merge vertices that share a cell, drop degenerate faces (a
  repeated vertex) and duplicate faces (`drop_duplicate_faces`: the same three vertices in any order;
  the first one is kept), drop unreferenced vertices;
- `sample_surface`: seeded area-uniform surface points (the evaluation protocol's sampler);
- `normalize_to_unit_cube`: the canonical object frame of DESIGN §3 (AABB centred, longest side spans
  [-bound, bound]).
"""

from __future__ import annotations

import numpy as np

from pixarmesh.geometry.quantize import quantize

__all__ = ["validate_mesh", "quantize_mesh", "drop_duplicate_faces", "normalize_to_unit_cube", "face_key_set", "sample_surface"]


def validate_mesh(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, faces (F, 3) int64), or `ValueError` naming the problem."""
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must have shape (V, 3), got {v.shape}")
    if f.size == 0:
        f = f.reshape(0, 3)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must have shape (F, 3) (triangles), got {f.shape}")
    if not np.issubdtype(v.dtype, np.number):
        raise ValueError(f"vertices must be numeric, got dtype {v.dtype}")
    v = v.astype(np.float64, copy=False)
    if not np.isfinite(v).all():
        rows = np.flatnonzero(~np.isfinite(v).all(axis=1))
        raise ValueError(f"{rows.size} vertex(es) have NaN or infinite coordinates (first: vertex {rows[0]})")
    if f.size and not np.issubdtype(f.dtype, np.integer):
        if not np.issubdtype(f.dtype, np.floating) or not np.array_equal(f, np.round(f)):
            raise ValueError(f"face indices must be integers, got dtype {f.dtype}")
    f = f.astype(np.int64, copy=False)
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        bad = int(f.max()) if f.max() >= len(v) else int(f.min())
        raise ValueError(f"face index {bad} is out of range for {len(v)} vertices")
    return v, f


def quantize_mesh(vertices, faces, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Quantized, cleaned mesh: (unique grid vertices (V', 3) int64, faces (F', 3) int64).

    Requires n <= 2^21 and fewer than 2^21 distinct cells, so the int64 keys below cannot overflow.

    Vertices in one cell merge; faces that become degenerate or duplicate vanish; vertices no face
    uses are dropped. Vertex order is by first use in the kept faces, so the result is deterministic.
    """
    v, f = validate_mesh(vertices, faces)
    if not 2 <= n <= 1 << 21:
        raise ValueError(f"resolution must be in [2, 2^21], got {n}")
    if f.shape[0] == 0:
        return np.zeros((0, 3), np.int64), np.zeros((0, 3), np.int64)
    q = quantize(v, n)  # (V, 3)
    # 1-D keys sort like the rows they encode (lexicographically) and make np.unique ~10x faster
    keys, cell_of = np.unique((q[:, 0] * n + q[:, 1]) * n + q[:, 2], return_inverse=True)
    cells = np.stack([keys // (n * n), keys // n % n, keys % n], axis=1)  # (C, 3)
    f = cell_of.reshape(-1)[f]  # (F, 3) indices into cells
    ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    f = f[ok]
    if f.shape[0] == 0:
        return np.zeros((0, 3), np.int64), np.zeros((0, 3), np.int64)
    f = drop_duplicate_faces(f, len(cells))
    used, first_use = np.unique(f.reshape(-1), return_index=True)
    order = used[np.argsort(first_use)]  # cells in order of first use
    remap = np.empty(len(cells), np.int64)
    remap[order] = np.arange(len(order))
    return cells[order].astype(np.int64), remap[f]


def drop_duplicate_faces(faces: np.ndarray, num_vertices: int | None = None) -> np.ndarray:
    """(F', 3) faces without repeats of the same three vertices in any order or orientation; the first one is kept.

    Keeping the first (file order) keeps a two-sided surface one-sided and consistently wound when its
    back faces follow its front faces, as exporters write them.
    """
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    if len(f) == 0:
        return f
    c = int(num_vertices if num_vertices is not None else f.max() + 1)
    srt = np.sort(f, axis=1)
    if c <= 1 << 21:  # the three indices fit one int64 key (~10x faster than unique rows)
        _, first = np.unique((srt[:, 0] * c + srt[:, 1]) * c + srt[:, 2], return_index=True)
    else:
        _, first = np.unique(srt, axis=0, return_index=True)
    return f[np.sort(first)]


def face_key_set(vertices: np.ndarray, faces: np.ndarray, oriented: bool = False) -> set:
    """Faces as a set of vertex-coordinate triples, independent of vertex numbering.

    Unoriented: each face is its sorted triple of vertex tuples. Oriented: the triple rotated so its
    smallest vertex comes first (a flipped face then differs).
    """
    v = np.asarray(vertices)
    out = set()
    for face in np.asarray(faces):
        tri = [tuple(v[i].tolist()) for i in face]
        if oriented:
            k = min(range(3), key=lambda j: tri[j])
            out.add((tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]))
        else:
            out.add(tuple(sorted(tri)))
    return out


def normalize_to_unit_cube(vertices, bound: float = 0.95) -> tuple[np.ndarray, np.ndarray, float]:
    """Centre the AABB at the origin and scale the longest side to span [-bound, bound].

    Returns (normalized vertices, original AABB centre (3,), scale) with
    `normalized = (vertices - centre) * scale`.
    """
    v = np.asarray(vertices, dtype=np.float64)
    if v.size == 0:
        raise ValueError("cannot normalize an empty vertex array")
    lo, hi = v.min(axis=0), v.max(axis=0)
    centre = (lo + hi) / 2
    extent = float((hi - lo).max())
    if extent <= 0:
        raise ValueError("cannot normalize a mesh whose vertices all coincide")
    scale = 2 * bound / extent
    return (v - centre) * scale, centre, scale


def sample_surface(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int) -> np.ndarray:
    """(count, 3) points uniform over the surface area (seeded)."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False)
    if len(mesh.faces) == 0 or mesh.area <= 0:
        raise ValueError("cannot sample a mesh without area")
    return np.asarray(trimesh.sample.sample_surface(mesh, count, seed=seed)[0], dtype=np.float64)
