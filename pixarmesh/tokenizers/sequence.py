"""The object sequence `<bos> pose <sep> mesh <eos>`, its parser, and per-token types.

Stage-1 (layout bootstrapping) sequences are the prefix `<bos> pose <sep>`, optionally followed by the
first few mesh tokens (`max_mesh_tokens`: the start of the mesh, which names the object). Token types let the
trainer mask and split the loss: a target counts toward the pose loss when its type is POSE or SEP,
toward the mesh loss when MESH or EOS; BOS is never a target and PAD never counts.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from pixarmesh.tokenizers.base import MeshTokenizer

__all__ = ["TokenType", "build_object_sequence", "token_types", "parse_object_sequence", "ParsedObject",
           "POSE_SEGMENT", "MESH_SEGMENT"]


class TokenType(IntEnum):
    PAD = 0
    BOS = 1
    POSE = 2
    SEP = 3
    MESH = 4
    EOS = 5


POSE_SEGMENT = (TokenType.POSE, TokenType.SEP)  # targets that make up the pose loss
MESH_SEGMENT = (TokenType.MESH, TokenType.EOS)  # targets that make up the mesh loss


def build_object_sequence(tok: MeshTokenizer, corners: np.ndarray, mesh_tokens: np.ndarray | None = None,
                          max_mesh_tokens: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(tokens (T,) int64, types (T,) int8) for one object.

    `corners` (8, 3) are the box corners in the normalized scene frame; without `mesh_tokens` the
    result is the stage-1 prefix `<bos> pose <sep>`. With `max_mesh_tokens` = k the sequence stops
    after the first k tokens of `mesh <eos>`: the `<eos>` is there only when the whole mesh fits.
    """
    if max_mesh_tokens is not None and (mesh_tokens is None or max_mesh_tokens < 0):
        raise ValueError(f"max_mesh_tokens must be >= 0 and come with mesh_tokens, got {max_mesh_tokens}")
    pose = tok.encode_pose(corners)
    parts = [np.array([tok.bos_id]), pose, np.array([tok.sep_id])]
    mesh_len = -1
    if mesh_tokens is not None:
        mesh = np.asarray(mesh_tokens, dtype=np.int64)
        cut = max_mesh_tokens is not None and max_mesh_tokens <= len(mesh)  # no room for <eos>
        mesh = mesh[:max_mesh_tokens] if cut else mesh  # slice first: a long mesh is not copied whole
        parts += [mesh] if cut else [mesh, np.array([tok.eos_id])]
        mesh_len = len(mesh)
    tokens = np.concatenate(parts).astype(np.int64)
    types = _types_for(tok.pose_length, mesh_len)
    return tokens, types[: len(tokens)]  # a cut mesh has no <eos> type


def _types_for(pose_length: int, mesh_length: int) -> np.ndarray:
    """Types of a well-formed sequence; mesh_length -1 means the stage-1 prefix."""
    types = [TokenType.BOS] + [TokenType.POSE] * pose_length + [TokenType.SEP]
    if mesh_length >= 0:
        types += [TokenType.MESH] * mesh_length + [TokenType.EOS]
    return np.asarray(types, dtype=np.int8)


def token_types(tok: MeshTokenizer, tokens: np.ndarray) -> np.ndarray:
    """Types (T,) int8 of any token sequence that starts like an object sequence (PAD for padding).

    Position decides pose versus mesh: BOS, then `pose_length` POSE, then SEP, then MESH up to the
    first EOS; everything after the first EOS (or any PAD id) is PAD.
    """
    tokens = np.asarray(tokens)
    n = len(tokens)
    p = tok.pose_length
    types = np.full(n, TokenType.MESH, dtype=np.int8)
    types[: min(n, 1)] = TokenType.BOS
    types[1 : min(n, 1 + p)] = TokenType.POSE
    if n > p + 1:
        types[p + 1] = TokenType.SEP
    eos = np.flatnonzero(tokens[p + 2 :] == tok.eos_id)
    if eos.size:
        e = p + 2 + eos[0]
        types[e] = TokenType.EOS
        types[e + 1 :] = TokenType.PAD
    types[tokens == tok.pad_id] = TokenType.PAD
    return types


@dataclass
class ParsedObject:
    corners: np.ndarray | None  # (8, 3) box corners in the normalized scene frame, None if unreadable
    mesh_tokens: np.ndarray  # (M,) tokens between <sep> and <eos> (or the end)
    complete: bool  # <eos> was reached (or, for a stage-1 prefix, <sep>)
    error: str | None  # why the sequence is not a well-formed object, None when it is


def parse_object_sequence(tok: MeshTokenizer, tokens: np.ndarray, stage1: bool = False) -> ParsedObject:
    """Split an object sequence into pose corners and mesh tokens; never raises.

    A leading BOS is optional (generation may return sequences with or without it). With `stage1`,
    the sequence is complete once SEP is reached.
    """
    tokens = np.asarray(tokens, dtype=np.int64).ravel()
    if tokens.size and tokens[0] == tok.bos_id:
        tokens = tokens[1:]
    p = tok.pose_length
    empty = np.zeros(0, dtype=np.int64)
    if tokens.size < p:
        return ParsedObject(None, empty, False, f"sequence ended inside the pose ({tokens.size} of {p} tokens)")
    corners = tok.decode_pose(tokens[:p])
    if corners is None:
        return ParsedObject(None, empty, False, "pose tokens do not decode to 8 corners")
    if tokens.size == p or tokens[p] != tok.sep_id:
        return ParsedObject(corners, empty, False, "no <sep> after the pose")
    if stage1:
        return ParsedObject(corners, empty, True, None)
    rest = tokens[p + 1 :]
    eos = np.flatnonzero(rest == tok.eos_id)
    if eos.size == 0:
        return ParsedObject(corners, rest, False, "no <eos>: the mesh was cut off")
    return ParsedObject(corners, rest[: eos[0]], True, None)
