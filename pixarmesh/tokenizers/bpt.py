"""BPT: blocked and patchified mesh tokenization (`build_tokenizer("bpt")`).

Coordinates are quantized to N bins per axis (default 128); the grid is cut into B blocks per axis
(default 8) of O = N / B offsets. A vertex is the pair (block id, offset id):
block = (bx * B + by) * B + bz with b = q // O, offset = (ox * O + oy) * O + oz with o = q % O.

Vocabulary (derived from N and B; the numbers are the default 128 / 8 / 16):
    [0, B^3)                 block ids                         0..511
    [B^3, B^3 + O^3)         offset ids                        512..4607
    next B^3                 patch-start block ids             4608..5119
    EOS, SEP, BOS, PAD       the next four ids                 5120, 5121, 5122, 5123 (vocab 5124)
At 512 / 16 / 32 the content ids number 16^3 + 32^3 + 16^3 = 40,960, the paper's vocabulary.

Default patches. Faces are grouped into fans: the next centre is always the vertex with the most unvisited
faces (ties: smallest (y, z, x)); its unvisited faces (c, a, b), rotated to start at c, form link
edges a -> b, and the fan walks one maximal chain of them from the start of an open chain (or
anywhere on a closed one). A patch is emitted as its centre, then its rim, and decodes to the faces
(centre, rim[j], rim[j + 1]), so orientation is kept. Open and closed fans need no flag: an open fan
lists rim vertices r0 .. rk (k faces); a closed fan (the rim returns to its start) lists
r0 .. rk r0 (k + 1 faces, the last one closing the loop), so decoding is exact either way. Faces the
chain cannot take (a second fan around the same vertex, non-manifold leftovers, a link that is not
one chain) stay unvisited and go to later patches: every face is emitted exactly once.

Default stream. Each patch opens with the patch-start id of its centre's block, then the centre's
offset; every following vertex is its offset, preceded by its block id only when that block differs
from the previous vertex's block inside the patch.

`reference_compat=True` emits exactly the stream of BPT's own serializer, on which the released BPT
weights were trained (Tencent-Hunyuan/bpt `patchified_mesh` + `get_block_representation`; checked
token for token against the reference's recorded streams, tests/fixtures/bpt_reference.npz):
- the mesh is first prepared as the reference prepares it (`bpt_reference.reference_prepare`:
  nearest-bin quantization with ties to even, its vertex sort and face order, duplicate faces kept);
- patches follow the reference's order (`_bpt_patches.reference_patches`): the next centre comes
  from the lowest-index unvisited face, and only the first face of each rim has its winding enforced;
- the first patch opens with the plain block id of its centre (later patches use patch-start ids);
- the vertex after every later patch centre re-emits its plain block id, even when it equals the
  centre's block (the reference's block state then holds the patch-start id); after the first centre
  it does not.
Both streams decode with the same parser, and each mode has its own grammar.

Pose: each of the 8 corners as an uncompressed (block, offset) pair, 16 tokens.

Decoding reads any integer sequence without raising: a patch-start id opens a patch, a plain block
changes the current block (and opens the first patch when none is open), an offset emits a vertex
once a block is known, other ids are ignored, EOS ends the mesh. Faces with a repeated vertex are
dropped (duplicates are kept: the compat encoder writes those the reference keeps), and so are
vertices no face uses;
an empty mesh encodes to no tokens.
"""

from __future__ import annotations

import numpy as np

from pixarmesh.geometry.mesh import quantize_mesh
from pixarmesh.geometry.quantize import dequantize, quantize
from pixarmesh.tokenizers._bpt_patches import fan_patches, parse_tokens, reference_patches
from pixarmesh.tokenizers.base import MeshTokenizer
from pixarmesh.tokenizers.bpt_reference import reference_prepare
from pixarmesh.tokenizers.grammar import GrammarBuilder

__all__ = ["BPTTokenizer"]


class BPTTokenizer(MeshTokenizer):
    name = "bpt"

    def __init__(self, resolution: int = 128, blocks_per_axis: int = 8, reference_compat: bool = False):
        if int(resolution) < 2:
            raise ValueError(f"BPT resolution must be at least 2, got {resolution}")
        if int(blocks_per_axis) < 1 or int(resolution) % int(blocks_per_axis):
            raise ValueError(f"BPT resolution {resolution} must be a positive multiple of "
                             f"blocks_per_axis {blocks_per_axis}")
        self.resolution = int(resolution)
        self.blocks_per_axis = int(blocks_per_axis)
        self.offsets_per_axis = self.resolution // self.blocks_per_axis
        self.reference_compat = bool(reference_compat)
        self.n_block_ids = self.blocks_per_axis ** 3
        self.n_offset_ids = self.offsets_per_axis ** 3
        self.offset_base = self.n_block_ids
        self.patch_base = self.n_block_ids + self.n_offset_ids
        self.eos_id = self.patch_base + self.n_block_ids
        self.sep_id = self.eos_id + 1
        self.bos_id = self.eos_id + 2
        self.pad_id = self.eos_id + 3
        self.vocab_size = self.eos_id + 4
        self.pose_length = 16

    def settings(self) -> dict:
        return {"resolution": self.resolution, "blocks_per_axis": self.blocks_per_axis,
                "reference_compat": self.reference_compat}

    # --- ids <-> grid coordinates -------------------------------------------------------------------
    def _split(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(block ids, offset ids) of grid points q (..., 3)."""
        b, o = q // self.offsets_per_axis, q % self.offsets_per_axis
        nb, no = self.blocks_per_axis, self.offsets_per_axis
        block = (b[..., 0] * nb + b[..., 1]) * nb + b[..., 2]
        offset = (o[..., 0] * no + o[..., 1]) * no + o[..., 2]
        return block, offset + self.offset_base

    def _join(self, block: np.ndarray, offset: np.ndarray) -> np.ndarray:
        """Grid points (..., 3) of block indices and offset indices (offset ids minus offset_base)."""
        nb, no = self.blocks_per_axis, self.offsets_per_axis
        b = np.stack([block // (nb * nb), block // nb % nb, block % nb], axis=-1)
        o = np.stack([offset // (no * no), offset // no % no, offset % no], axis=-1)
        return b * no + o

    # --- mesh ---------------------------------------------------------------------------------------
    def encode(self, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
        qv, qf = self.consumed_mesh(vertices, faces)  # (V, 3), (F, 3) int64
        if qf.shape[0] == 0:
            return np.zeros(0, np.int64)
        if self.reference_compat:
            seq, starts = reference_patches(qf, len(qv))
        else:
            rank = np.empty(len(qv), np.int64)
            rank[np.lexsort((qv[:, 0], qv[:, 2], qv[:, 1]))] = np.arange(len(qv))  # (y, z, x) order
            seq, starts = fan_patches(qf, len(qv), rank)  # (L,) vertex ids, (P,) patch starts
        return self._emit(qv[seq], starts)

    def consumed_mesh(self, vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(grid vertices (V', 3) int64, faces (F', 3) int64): the mesh `encode` serializes.

        Default: `quantize_mesh` (floor bins, no degenerate or duplicate faces). Compat: the reference's
        `reference_prepare` (nearest bins, its vertex and face order, duplicate faces kept).
        """
        if self.reference_compat:
            return reference_prepare(vertices, faces, self.resolution)
        return quantize_mesh(vertices, faces, self.resolution)

    def _emit(self, points: np.ndarray, starts: np.ndarray) -> np.ndarray:
        """Tokens of the patch vertex stream `points` (L, 3) whose patches begin at `starts` (P,)."""
        block, offset = self._split(points)  # (L,), (L,)
        opens = np.zeros(len(points), bool)
        opens[starts] = True
        block_tok = np.where(opens, block + self.patch_base, block)
        with_block = opens.copy()
        with_block[1:] |= block[1:] != block[:-1]  # block change inside a patch
        if self.reference_compat:
            block_tok[0] = block[0]  # the first patch opens with a plain block
            # after a patch-start the reference's block state is the shifted id, so the vertex after
            # every later centre re-emits its plain block; after the first centre it does not
            with_block[starts[1:] + 1] = True
        pos = np.cumsum(1 + with_block) - 1  # position of each vertex's offset token
        tokens = np.empty(pos[-1] + 1, np.int64)
        tokens[pos] = offset
        tokens[pos[with_block] - 1] = block_tok[with_block]
        return tokens

    def decode(self, tokens) -> tuple[np.ndarray, np.ndarray]:
        t = _as_int64(tokens)
        codes, faces = parse_tokens(t, self.n_block_ids, self.n_offset_ids, self.eos_id)
        fc = codes[faces]  # (K, 3) vertex codes of each fan face
        ok = (fc[:, 0] != fc[:, 1]) & (fc[:, 1] != fc[:, 2]) & (fc[:, 0] != fc[:, 2])
        uniq, faces = np.unique(fc[ok], return_inverse=True)  # only vertices a face uses
        points = self._join(uniq // self.n_offset_ids, uniq % self.n_offset_ids)  # (U, 3)
        return dequantize(points, self.resolution), faces.reshape(-1, 3).astype(np.int64)

    # --- pose ---------------------------------------------------------------------------------------
    def encode_pose(self, corners: np.ndarray) -> np.ndarray:
        c = np.asarray(corners, dtype=np.float64)
        if c.shape != (8, 3):
            raise ValueError(f"pose corners must have shape (8, 3), got {c.shape}")
        block, offset = self._split(quantize(c, self.resolution))  # (8,), (8,)
        return np.stack([block, offset], axis=1).reshape(-1).astype(np.int64)

    def decode_pose(self, tokens) -> np.ndarray | None:
        t = _as_int64(tokens)
        if t.shape != (16,):
            return None
        block, offset = t[0::2], t[1::2] - self.offset_base
        if ((block < 0) | (block >= self.n_block_ids) | (offset < 0) | (offset >= self.n_offset_ids)).any():
            return None
        return dequantize(self._join(block, offset), self.resolution)

    def coordinate_groups(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Blocks with their block centres, offsets with their position inside a block (k = 3, in [-1, 1]).

        Patch-start block ids are left out: what they say first is "a new patch opens here", so their
        rows keep their own initialization instead of copying the plain blocks'.
        """
        blocks, offsets = np.arange(self.n_block_ids), np.arange(self.n_offset_ids)
        no = self.offsets_per_axis
        corner = self._join(blocks, np.zeros_like(blocks))  # (n_block_ids, 3) grid point of each block's min corner
        centres = (corner + no / 2) / self.resolution * 2.0 - 1.0
        inside = (self._join(np.zeros_like(offsets), offsets) + 0.5) / no * 2.0 - 1.0  # (n_offset_ids, 3)
        return [(blocks, centres), (offsets + self.offset_base, inside)]

    def pose_token_sets(self) -> list[np.ndarray]:
        blocks = np.arange(self.n_block_ids)
        offsets = np.arange(self.offset_base, self.patch_base)
        return [blocks, offsets] * 8

    # --- grammar ------------------------------------------------------------------------------------
    def add_mesh_grammar(self, builder: GrammarBuilder, done: int) -> int:
        """States count the vertices of the current patch up to 3: `vtx_k` after an offset (k
        vertices), `blk_k` after a block id (an offset must follow). A new patch or EOS needs 3.
        Compat: the first patch opens with a plain block (`first_blk_0`, `first_vtx_1`, where an
        offset may follow); in later patches the first rim vertex always carries its block."""
        blocks = np.arange(self.n_block_ids)
        offsets = np.arange(self.offset_base, self.patch_base)
        starts = np.arange(self.patch_base, self.eos_id)
        entry = builder.state("mesh")
        blk = [builder.state(f"bpt_blk_{k}") for k in range(4)]
        vtx = [None] + [builder.state(f"bpt_vtx_{k}") for k in range(1, 4)]
        for k in range(4):
            builder.allow(blk[k], offsets, vtx[min(k + 1, 3)])
        for k in range(1, 4):
            if not (self.reference_compat and k == 1):  # compat: the first rim vertex always has a block
                builder.allow(vtx[k], offsets, vtx[min(k + 1, 3)])
            builder.allow(vtx[k], blocks, blk[k])
        builder.allow(vtx[3], starts, blk[0])
        builder.allow(vtx[3], [self.eos_id], done)
        if self.reference_compat:
            first_blk, first_vtx = builder.state("bpt_first_blk_0"), builder.state("bpt_first_vtx_1")
            builder.allow(entry, blocks, first_blk)
            builder.allow(first_blk, offsets, first_vtx)
            builder.allow(first_vtx, offsets, vtx[2])
            builder.allow(first_vtx, blocks, blk[1])
        else:
            builder.allow(entry, starts, blk[0])
        builder.allow(entry, [self.eos_id], done)  # an empty mesh
        return entry

    def __repr__(self) -> str:
        return (f"BPTTokenizer(resolution={self.resolution}, blocks_per_axis={self.blocks_per_axis}, "
                f"reference_compat={self.reference_compat}, vocab_size={self.vocab_size})")


def _as_int64(tokens) -> np.ndarray:
    """Any integer sequence (list, array, tensor) as a flat int64 array; ids that do not fit in
    int64 or are not integers become -1, which every parser ignores."""
    try:
        arr = np.asarray(tokens)
        if arr.dtype == bool or np.issubdtype(arr.dtype, np.signedinteger):
            return np.ascontiguousarray(arr.astype(np.int64).ravel())
        if np.issubdtype(arr.dtype, np.unsignedinteger):
            big = arr > np.iinfo(np.int64).max
            fits = np.where(big, 0, arr).astype(np.int64)
            return np.ascontiguousarray(np.where(big, -1, fits).ravel())
        items = arr.ravel().tolist()
    except Exception:  # e.g. a tensor on an accelerator or a ragged list: go item by item
        try:
            items = list(tokens)
        except Exception:
            return np.zeros(0, np.int64)
    return np.asarray([_one_id(t) for t in items], dtype=np.int64)


def _one_id(t) -> int:
    try:
        v = int(t)
    except Exception:
        return -1
    return v if -(2 ** 63) <= v < 2 ** 63 else -1
