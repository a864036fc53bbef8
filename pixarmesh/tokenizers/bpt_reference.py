"""BPT's own mesh preparation before serialization, as the released BPT weights saw their meshes.

Facts from the reference (Tencent-Hunyuan/bpt `model/data_utils.py`, `load_process_mesh` with
`quantization_bits=7`; ../shared/reference/tokenizer-fixtures/README.md, "Normalization and quantization"):

1. the work frame is (z, x, y); centring and scaling act per axis or on the largest extent, so only
   the vertex sort below depends on it;
2. centre the AABB: `v - (min + max) / 2`;
3. scale: `2 * 0.95 * v / (max extent + 1e-6)` (the longest axis spans +-0.94999905, not +-0.95);
4. quantize to the nearest of 128 bin centres, ties to even (`quantize_nearest`);
5. vertices sharing a cell merge;
6. vertices are sorted by (block, y, x, z) with block = (y // 32) * 16 + (x // 32) * 4 + z // 32
   (4 x 4 x 4 blocks of 32 cells, unrelated to BPT's token blocks);
7. faces with a repeated vertex are dropped (duplicates are kept), each face is rotated to start at
   its smallest index (winding kept), and faces are sorted stably by their sorted indices;
8. unreferenced vertices are dropped, keeping the order.

`reference_normalize` is steps 1-3, `reference_prepare` steps 4-8 (what `BPTTokenizer` with
`reference_compat=True` serializes), `reference_pipeline` both. On a prepared mesh `reference_prepare`
is the identity, so the tokenizer reproduces the reference from what the reference consumed.
"""

from __future__ import annotations

import numpy as np

from pixarmesh.geometry.mesh import validate_mesh
from pixarmesh.geometry.quantize import quantize_nearest

__all__ = ["reference_normalize", "reference_prepare", "reference_pipeline"]

SCALE = 0.95  # `normalize_vertices_scale(scale=0.95)`
EPS = 1e-6  # added to the largest extent before dividing
SORT_BLOCK = 32  # `quantize_process_mesh(block_size=32, num_blocks=4)`


def reference_normalize(vertices) -> np.ndarray:
    """(V, 3) float64 vertices centred and scaled as the reference does, in the reference's operation order."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ValueError(f"vertices must have shape (V, 3) with V > 0, got {v.shape}")
    v = v - 0.5 * (v.min(axis=0) + v.max(axis=0))
    extent = (v.max(axis=0) - v.min(axis=0)).max()  # measured after centring, as the reference does
    return 2.0 * SCALE * v / (extent + EPS)


def reference_prepare(vertices, faces, n: int = 128) -> tuple[np.ndarray, np.ndarray]:
    """(grid vertices (V', 3) int64 in x, y, z order, faces (F', 3) int64): steps 4-8 above."""
    v, f = validate_mesh(vertices, faces)
    if f.shape[0] == 0:
        return np.zeros((0, 3), np.int64), np.zeros((0, 3), np.int64)
    cells, cell_of = np.unique(quantize_nearest(v, n), axis=0, return_inverse=True)  # (C, 3)
    x, y, z = cells.T
    block = (y // SORT_BLOCK) * 16 + (x // SORT_BLOCK) * 4 + z // SORT_BLOCK
    order = np.lexsort((z, x, y, block))  # last key first: block, then y, x, z
    rank = np.empty(len(cells), np.int64)
    rank[order] = np.arange(len(cells))
    f = rank[cell_of.reshape(-1)][f]  # (F, 3) indices into the sorted cells
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    if f.shape[0] == 0:
        return np.zeros((0, 3), np.int64), np.zeros((0, 3), np.int64)
    first = np.argmin(f, axis=1)[:, None]
    f = np.take_along_axis(f, (first + np.arange(3)) % 3, axis=1)  # smallest index first
    key = np.sort(f, axis=1)
    f = f[np.lexsort((key[:, 2], key[:, 1], key[:, 0]))]  # np.lexsort is stable, like Python's sort
    used = np.unique(f)
    remap = np.full(len(cells), -1, np.int64)
    remap[used] = np.arange(len(used))
    return cells[order][used].astype(np.int64), remap[f]


def reference_pipeline(vertices, faces, n: int = 128) -> tuple[np.ndarray, np.ndarray]:
    """The reference's whole preparation of an input mesh: `reference_prepare(reference_normalize(v), f)`."""
    return reference_prepare(reference_normalize(vertices), faces, n)
