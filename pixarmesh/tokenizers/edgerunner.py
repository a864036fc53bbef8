"""EdgeRunner tokenizer: an EdgeBreaker-like traversal that emits one vertex per face.

Ids (resolution N, 512 by default): 0 PAD, 1 BOS, 2 EOS, 3 L, 4 R, 5 BOM, 6 .. 6+N-1 coordinates
(grid value c -> id 6 + c), 6+N SEP; vocab_size = N + 7 (519). A vertex is three coordinate tokens
x, y, z. A pose is the 8 box corners, corner-major: 24 coordinate tokens.

Mesh stream: a sequence of sub-meshes. A sub-mesh is `BOM p q r` (its first face, 9 coordinates)
followed by any number of `L x` / `R x` (4 tokens each): the next face hangs on an edge of the
previous face and brings its tip vertex `x` as absolute coordinates (seen vertices are repeated, so
tokens = 10 per sub-mesh + 4 per further face; ratio = tokens / (9 F) ≈ 0.444 + 0.667 · M / F).

Decoder convention (orientation preserving). The last face is held as (A, B, C) = (tip, start,
end), meaning the face A -> B -> C whose entry edge is B -> C:

    BOM p q r  ->  face (p, q, r),            state (p, q, r)
    L x        ->  face (x, A, C),  i.e. the face across edge C -> A,  state (x, A, C)
    R x        ->  face (x, B, A),  i.e. the face across edge A -> B,  state (x, B, A)

A neighbour runs a shared edge the other way, so (x, A, C) holds A -> C where the last face holds
C -> A: every decoded face keeps the orientation of the input face it came from.

Worked example (a unit square split along its diagonal, both faces counter-clockwise seen from +Z):
vertices a = (0,0,0), b = (1,0,0), c = (1,1,0), d = (0,1,0) (grid values), faces (a, b, c) and
(a, c, d). The encoder starts at the face with the lowest centre (y, z, x): (a, b, c), entered
through the edge a -> b, so start = a, end = b, tip = c and the stream opens `BOM c a b`. The other
face shares the edge c -> a = (tip -> start), which is an R move, and its tip is d:

    BOM 6+1 6+1 6+0   6+0 6+0 6+0   6+1 6+0 6+0   R 6+0 6+1 6+0
    ->  [5, 7, 7, 6, 6, 6, 6, 7, 6, 6, 4, 6, 7, 6]

Decoding: BOM gives face (c, a, b) = (a, b, c) and state (c, a, b); `R d` gives (d, B, A) =
(d, a, c) = the face (a, c, d). Both orientations are the input's.

Encoder (see `_edgerunner_traversal`): `quantize_mesh` first (merge cells, drop degenerate and
duplicate faces and unused vertices); faces are sorted by centre (y, z, x) and each connected
component is walked from its lowest face. Where both far edges lead on, the walk takes the face with
fewer open sides (Warnsdorff's rule), then on a tie keeps turning one way (a spiral that peels fans
along the boundary) or, at a split, takes the side whose boundary loop is shorter; the other side is
restarted later as a new sub-mesh. Both handednesses are tried and the shorter stream is kept.
Boundary, non-manifold and inconsistently oriented edges behave as borders, so every input face is
emitted exactly once and keeps its orientation. This is `order="compact"`, the default.

`order="meto"` emits instead exactly the stream of EdgeRunner's own tokenizer `meto`, on whose
streams the released EdgeRunner weights were trained (`_edgerunner_meto`). The mesh is taken as given
(vertices quantized one by one with meto's float32 rule, none merged, no face dropped, as meto does),
faces are walked in meto's order with its gate, split and tie rules, and a face whose winding
disagrees with the face it is entered from is flipped. The ids are the same (they are meto's model-level ids), and so is the
decoder. Over the 37 reference meshes meto's streams are 1.4 % longer than compact's (up to 6 %:
more sub-meshes); they are shorter on 4 of them, by up to 22 % where windings disagree (meto flips
those faces, compact keeps them and ends its strips there).
Decoding merges vertices by grid cell and never raises, whatever the integer sequence.
"""

from __future__ import annotations

import numpy as np

from pixarmesh.geometry.mesh import quantize_mesh, validate_mesh
from pixarmesh.geometry.quantize import dequantize, quantize, quantize_float32
from pixarmesh.tokenizers._edgerunner_meto import meto_tokens
from pixarmesh.tokenizers._edgerunner_traversal import decode_faces, half_edge_neighbors, traverse
from pixarmesh.tokenizers.base import MeshTokenizer
from pixarmesh.tokenizers.grammar import GrammarBuilder

__all__ = ["EdgeRunnerTokenizer"]


class EdgeRunnerTokenizer(MeshTokenizer):
    name = "edgerunner"
    pad_id = 0
    bos_id = 1
    eos_id = 2
    l_id = 3
    r_id = 4
    bom_id = 5
    coord_offset = 6
    pose_length = 24

    orders = ("compact", "meto")  # face traversals; see the module docstring

    def __init__(self, resolution: int = 512, order: str = "compact"):
        resolution = int(resolution)
        if resolution < 2:
            raise ValueError(f"edgerunner resolution must be at least 2, got {resolution}")
        if order not in self.orders:
            raise ValueError(f"edgerunner order must be one of {', '.join(self.orders)}, got {order!r}")
        self.resolution = resolution
        self.order = order
        self.sep_id = self.coord_offset + resolution
        self.vocab_size = self.sep_id + 1

    def settings(self) -> dict:
        return {"resolution": self.resolution, "order": self.order}

    # --- mesh -------------------------------------------------------------------------------------
    def encode(self, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
        return self.encode_with_stats(vertices, faces)[0]

    def encode_with_stats(self, vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, int]:
        """(tokens (T,) int64, number of sub-meshes) of a mesh; see the module docstring."""
        grid, tris = self.consumed_mesh(vertices, faces)  # (V, 3), (F, 3) int64
        if self.order == "meto":
            tokens = meto_tokens(grid, tris, self.coord_offset, self.l_id, self.r_id, self.bom_id)[0]
            return tokens, int(np.count_nonzero(tokens == self.bom_id))
        if len(tris) == 0:
            return np.zeros(0, np.int64), 0
        nbr, nbr_edge = half_edge_neighbors(tris, len(grid))  # (F, 3) each
        centre = grid[tris].sum(axis=1)  # (F, 3) three times the centre, exact integers
        order = np.lexsort((centre[:, 0], centre[:, 2], centre[:, 1])).astype(np.int64)  # by (y, z, x)
        # the walk itself is ~0.1 ms at 5k faces: run both tie-break handednesses, keep the shorter
        best, best_sub = None, 0
        for tie_left in (True, False):
            tokens, submeshes = traverse(tris, grid, nbr, nbr_edge, order, self.coord_offset,
                                         self.l_id, self.r_id, self.bom_id, tie_left)
            if best is None or submeshes < best_sub:
                best, best_sub = tokens, submeshes
        return best, int(best_sub)

    def consumed_mesh(self, vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(grid vertices (V', 3) int64, faces (F', 3) int64): the mesh `encode` serializes.

        compact: `quantize_mesh` (cells merged, no degenerate or duplicate faces). meto: meto's own
        quantizer on each vertex, the faces as given.
        """
        if self.order == "meto":
            v, f = validate_mesh(vertices, faces)
            return quantize_float32(v, self.resolution), f
        return quantize_mesh(vertices, faces, self.resolution)

    def decode(self, tokens: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        toks = _as_int64(tokens)
        n = self.resolution
        keys = decode_faces(toks, self.coord_offset, n, self.l_id, self.r_id, self.bom_id, self.eos_id)
        keys = keys[(keys[:, 0] != keys[:, 1]) & (keys[:, 1] != keys[:, 2]) & (keys[:, 0] != keys[:, 2])]
        if len(keys) == 0:
            return np.zeros((0, 3), np.float64), np.zeros((0, 3), np.int64)
        cells, faces = np.unique(keys.reshape(-1), return_inverse=True)
        grid = np.stack([cells // (n * n), (cells // n) % n, cells % n], axis=1)  # (V, 3)
        return dequantize(grid, n), faces.reshape(-1, 3).astype(np.int64)

    # --- pose -------------------------------------------------------------------------------------
    def encode_pose(self, corners: np.ndarray) -> np.ndarray:
        c = np.asarray(corners, dtype=np.float64)
        if c.shape != (8, 3):
            raise ValueError(f"pose corners must have shape (8, 3), got {c.shape}")
        return (quantize(c, self.resolution).reshape(-1) + self.coord_offset).astype(np.int64)

    def decode_pose(self, tokens: np.ndarray) -> np.ndarray | None:
        t = np.asarray(tokens).ravel()
        if t.shape != (self.pose_length,) or not np.issubdtype(t.dtype, np.integer):
            return None
        c = t.astype(np.int64) - self.coord_offset
        if c.min() < 0 or c.max() >= self.resolution:
            return None
        return dequantize(c.reshape(8, 3), self.resolution)

    def coordinate_groups(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """One group: every coordinate token with its bin centre (k = 1; the axis is the position's)."""
        bins = np.arange(self.resolution)
        return [(bins + self.coord_offset, dequantize(bins, self.resolution)[:, None])]

    def pose_token_sets(self) -> list[np.ndarray]:
        coords = self.coordinate_ids()
        return [coords] * self.pose_length

    def coordinate_ids(self) -> np.ndarray:
        """All coordinate token ids (N,)."""
        return np.arange(self.coord_offset, self.coord_offset + self.resolution, dtype=np.int64)

    # --- grammar ----------------------------------------------------------------------------------
    def add_mesh_grammar(self, builder: GrammarBuilder, done: int) -> int:
        """mesh := (BOM c^9 (L c^3 | R c^3)*)+ EOS, with c any coordinate id."""
        coords = self.coordinate_ids()
        first = builder.state("mesh_first")  # right after <sep>: only BOM
        op = builder.state("mesh_op")  # after a complete face: L, R, BOM or EOS
        bom = [builder.state(f"mesh_bom_{i}") for i in range(9)]
        tip = [builder.state(f"mesh_tip_{i}") for i in range(3)]
        builder.allow(first, [self.bom_id], bom[0])
        builder.allow(op, [self.bom_id], bom[0])
        builder.allow(op, [self.l_id, self.r_id], tip[0])
        builder.allow(op, [self.eos_id], done)
        for chain in (bom, tip):
            for i, s in enumerate(chain):
                builder.allow(s, coords, chain[i + 1] if i + 1 < len(chain) else op)
        return first


def _as_int64(tokens) -> np.ndarray:
    """Any token container as a contiguous (T,) int64 array; values that do not fit become -1."""
    t = np.asarray(tokens)
    if t.size == 0:
        return np.zeros(0, np.int64)
    t = t.ravel()
    if np.issubdtype(t.dtype, np.integer) and t.dtype.itemsize <= 8 and t.dtype != np.uint64:
        return np.ascontiguousarray(t, dtype=np.int64)
    try:
        f = t.astype(np.float64)
    except (TypeError, ValueError):
        return np.full(t.size, -1, np.int64)
    ok = np.isfinite(f) & (f == np.round(f)) & (np.abs(f) < 2**62)
    return np.where(ok, f, -1).astype(np.int64)
