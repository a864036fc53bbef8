"""The interface every mesh tokenizer implements, and the object grammar built on it.

A tokenizer turns a mesh with float vertices in [-1, 1] into a 1-D int64 array of mesh tokens (no
BOS/EOS) and back, turns the 8 box corners of a pose into tokens of the same coordinate vocabulary,
and describes its mesh grammar. Special ids (`pad_id`, `bos_id`, `eos_id`, `sep_id`) are part of each
tokenizer's vocabulary; `pixarmesh.tokenizers.sequence` assembles `<bos> pose <sep> mesh <eos>`.

Contract shared by all tokenizers:
- `encode` quantizes, merges vertices that share a cell, drops degenerate and duplicate faces (the
  reference-compatible modes follow their reference instead: BPT's `reference_compat` keeps duplicates,
  as BPT's own serializer does; EdgeRunner's `order="meto"` takes the mesh as given, as `meto` does),
  and raises `ValueError` (saying
  what is wrong) on NaN/inf coordinates or face indices out of range;
- `decode` never raises for any integer sequence: it returns the faces it could build, with valid
  vertex indices;
- `grammar()` accepts every object sequence built from `encode` / `encode_pose` output.
"""

from __future__ import annotations

import functools
from abc import ABC, abstractmethod

import numpy as np

from pixarmesh.tokenizers.grammar import GrammarBuilder, TokenGrammar

__all__ = ["MeshTokenizer"]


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
