"""The interface every mesh tokenizer implements, and the object grammar built on it.

A tokenizer turns a mesh with float vertices in [-1, 1] into a 1-D int64 array of mesh tokens (no
BOS/EOS) and back, turns the 8 box corners of a pose into tokens of the same coordinate vocabulary,
and describes its mesh grammar. Special ids (`pad_id`, `bos_id`, `eos_id`, `sep_id`) are part of each
tokenizer's vocabulary; `pixarmesh.tokenizers.sequence` assembles `<bos> pose <sep> mesh <eos>`.

Contract shared by all tokenizers:
- `encode` quantizes, merges vertices that share a cell, drops degenerate and duplicate faces (the
  reference-compatible modes follow their reference instead: BPT's `reference_compat` keeps duplicates,
  as BPT's own serializer does; EdgeRunner's `order="meto"` takes the mesh as given, as `meto` does),
  and raises `ValueError` (saying what is wrong) on NaN/inf coordinates, coordinates outside [-1, 1]
  (beyond `UNIT_CUBE_TOLERANCE`: clamping them would change the shape; normalize the mesh first,
  `check_unit_cube`) or face indices out of range;
- `decode` never raises for any sequence: it returns the faces it could build, with valid vertex
  indices. Its input is read by `token_ids`: an integral number (3 or 3.0) is that id; anything else
  (3.3, NaN, inf, a string, an id beyond int64) is an invalid id, skipped like any id out of place;
- `grammar()` accepts every object sequence built from `encode` / `encode_pose` output.
"""

from __future__ import annotations

import functools
from abc import ABC, abstractmethod

import numpy as np

from pixarmesh.tokenizers.grammar import GrammarBuilder, TokenGrammar

__all__ = ["MeshTokenizer", "token_ids", "check_unit_cube", "UNIT_CUBE_TOLERANCE"]

UNIT_CUBE_TOLERANCE = 1e-6  # float rounding of a mesh normalized to [-1, 1]; a sub-bin clamp


def check_unit_cube(vertices) -> np.ndarray:
    """`vertices`, or ValueError when a finite coordinate lies outside [-1, 1] (NaN, inf and bad shapes
    or types are left to the mesh check that follows)."""
    try:
        v = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError):
        return vertices
    outside = np.isfinite(v) & (np.abs(v) > 1.0 + UNIT_CUBE_TOLERANCE)
    if outside.any():
        raise ValueError(f"{int(outside.any(axis=-1).sum())} vertices lie outside [-1, 1] (max |coordinate| "
                         f"{float(np.abs(v[outside]).max()):.6g}); normalize the mesh into [-1, 1] before encoding")
    return v


def token_ids(tokens) -> np.ndarray:
    """Any token container (list, array, tensor) as a flat int64 array for `decode`.

    An integral value is its id; a non-integral or non-finite float, a non-number or an id outside
    int64 becomes -1, which every parser skips as an invalid id.
    """
    try:
        arr = np.asarray(tokens)
    except Exception:  # e.g. a tensor on an accelerator, a ragged list: item by item
        try:
            arr = np.asarray([_one_id(t) for t in tokens], dtype=np.int64)
        except TypeError:
            return np.zeros(0, np.int64)
    arr = arr.ravel()
    if arr.dtype == bool or (np.issubdtype(arr.dtype, np.integer) and arr.dtype != np.uint64):
        return np.ascontiguousarray(arr, dtype=np.int64)
    if arr.dtype == object or not np.issubdtype(arr.dtype, np.number):
        return np.asarray([_one_id(t) for t in arr.tolist()], dtype=np.int64)
    f = arr.astype(np.float64)  # uint64 and floats: exact for every id a vocabulary holds
    ok = np.isfinite(f) & (f == np.round(f)) & (np.abs(f) < 2.0 ** 62)
    return np.where(ok, f, -1).astype(np.int64)


def _one_id(t) -> int:
    try:
        f = float(t)
    except (TypeError, ValueError):
        return -1
    if not (np.isfinite(f) and f == round(f) and abs(f) < 2.0 ** 62):
        return -1
    return int(t) if isinstance(t, (int, np.integer)) else int(f)


class MeshTokenizer(ABC):
    name: str  # registry name, e.g. "edgerunner"
    resolution: int  # quantization bins per axis
    vocab_size: int
    pad_id: int
    bos_id: int
    eos_id: int
    sep_id: int
    pose_length: int  # tokens for the 8 corners

    # --- mesh -------------------------------------------------------------------------------------
    @abstractmethod
    def encode(self, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """Mesh tokens (T,) int64 for float `vertices` (V, 3) in [-1, 1] and int `faces` (F, 3)."""

    @abstractmethod
    def decode(self, tokens: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(vertices (V, 3) float64, faces (F, 3) int64) from mesh tokens; never raises."""

    # --- pose -------------------------------------------------------------------------------------
    @abstractmethod
    def encode_pose(self, corners: np.ndarray) -> np.ndarray:
        """Pose tokens (pose_length,) int64 for 8 box corners (8, 3) in [-1, 1]."""

    @abstractmethod
    def decode_pose(self, tokens: np.ndarray) -> np.ndarray | None:
        """Corners (8, 3) float64 (bin centres) from pose tokens, or None when they are malformed."""

    @abstractmethod
    def pose_token_sets(self) -> list[np.ndarray]:
        """For each of the `pose_length` positions, the ids allowed there."""

    # --- what the tokens stand for -----------------------------------------------------------------
    @abstractmethod
    def coordinate_groups(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Tokens that stand for a position: one (ids (n,), values (n, k) in [-1, 1]) pair per kind.

        The model can start these tokens' embeddings from codes of their values
        (`model.coordinate_init`), so that nearby positions begin with nearby embeddings.
        """

    # --- grammar ----------------------------------------------------------------------------------
    @abstractmethod
    def add_mesh_grammar(self, builder: GrammarBuilder, done: int) -> int:
        """Add the mesh states to `builder`; EOS leads to `done`. Returns the entry state (after SEP)."""

    @functools.cached_property
    def _grammar(self) -> TokenGrammar:
        b = GrammarBuilder(self.vocab_size)
        start = b.state("bos")
        pose_states = [b.state(f"pose_{i}") for i in range(self.pose_length)]
        sep = b.state("sep")
        done = b.state("done")
        b.accept(done)
        b.allow(done, [self.pad_id], done)  # padding after EOS keeps a batch row finished
        mesh_entry = self.add_mesh_grammar(b, done)
        b.allow(start, [self.bos_id], pose_states[0])
        chain = [*pose_states, sep]
        for i, ids in enumerate(self.pose_token_sets()):
            b.allow(pose_states[i], ids, chain[i + 1])
        b.allow(sep, [self.sep_id], mesh_entry)
        g = b.build(start)
        g.mesh_start = mesh_entry  # state after <sep>: a stage-1 (pose-only) sequence ends here
        return g

    def grammar(self) -> TokenGrammar:
        """The automaton of the object sequence `<bos> pose <sep> mesh <eos>` (built once)."""
        return self._grammar

    @abstractmethod
    def settings(self) -> dict:
        """The options that decide the tokens: `build_tokenizer(name, **settings())` rebuilds this tokenizer."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(resolution={self.resolution}, vocab_size={self.vocab_size})"
