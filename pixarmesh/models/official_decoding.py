"""The released EdgeRunner's inference behaviour, as a switch (`model.decode_constraint: official`,
`model.mesh_cleanup: official`; official-weights.md §3.1 E14 and §3.7).

- Layout: after `<bos>`, 25 greedy tokens with no constraint at all; the first 24 are the pose and the
  25th is kept whatever it is (normally `<sep>`).
- Mesh: the released `prefix_allowed_tokens_fn`: first BOM; after BOM 9 coordinate slots, after L or
  R 3; a coordinate slot allows every id from 6 to the last row of the (padded) vocabulary, `<sep>`
  and padding ids included; between faces L, R, BOM or EOS.
- Clean-up of the decoded mesh (trimesh's merge_vertices, update_faces(unique_faces()), fix_normals):
  equal vertices merged (to 8 decimals), degenerate faces dropped, faces on the same three vertices
  kept once, one consistent winding per connected piece, and the whole mesh inverted when its signed
  volume is negative.

The released BPT (OFF:scripts/infer.py, OFF:src/models/bpt.py `generate`) has no constraint at all:
17 greedy layout tokens (the 16 pose tokens and one more, kept), then every id of the padded
vocabulary is allowed until `<eos>`. Its sampling filters the raw logits (top-k 50, then top-p 0.95)
before the temperature (0.5); `generate_objects` uses that order under this switch. Its decoded mesh
gets the same trimesh clean-up (`to_mesh(post_process=True)`).

`official_grammar` writes the constraint as a `TokenGrammar` (one DFA, so the batched generator runs
it unchanged); `parse_official` splits such a sequence; `official_cleanup` is the clean-up.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from pixarmesh.tokenizers.grammar import GrammarBuilder, TokenGrammar

__all__ = ["LAYOUT_TOKENS", "layout_tokens", "official_grammar", "parse_official", "official_cleanup"]

LAYOUT_TOKENS = 25  # EdgeRunner: 24 pose coordinates + one more token, kept as generated (layout_tokens)


def layout_tokens(tok) -> int:
    """Tokens the released decoders generate unconstrained after `<bos>`: the pose and one more, kept."""
    return tok.pose_length + 1


def _bpt_grammar(tok, rows: int) -> TokenGrammar:
    """The released BPT's decoding: any id anywhere, `<eos>` ends the mesh."""
    b = GrammarBuilder(rows)
    start = b.state("bos")
    layout = [b.state(f"layout_{i}") for i in range(layout_tokens(tok))]
    mesh = b.state("mesh")
    done = b.state("done")
    b.accept(done)
    b.allow(done, [tok.pad_id], done)
    b.allow(start, [tok.bos_id], layout[0])
    everything = np.arange(rows)
    for i, state in enumerate(layout):
        b.allow(state, everything, layout[i + 1] if i + 1 < len(layout) else mesh)
    b.allow(mesh, np.setdiff1d(everything, [tok.eos_id]), mesh)
    b.allow(mesh, [tok.eos_id], done)
    g = b.build(start)
    g.mesh_start = mesh
    return g


def official_grammar(tok, rows: int) -> TokenGrammar:
    """The released decoding constraint over `rows` ids (the padded vocabulary); `mesh_start` = after the layout."""
    if tok.name == "bpt":
        return _bpt_grammar(tok, rows)
    b = GrammarBuilder(rows)
    start = b.state("bos")
    layout = [b.state(f"layout_{i}") for i in range(LAYOUT_TOKENS)]
    mesh_first = b.state("mesh_first")
    slots = [b.state(f"coords_left_{k}") for k in range(1, 10)]  # slots[k - 1]: k coordinates still to come
    op = b.state("mesh_op")
    done = b.state("done")
    b.accept(done)
    b.allow(done, [tok.pad_id], done)
    b.allow(start, [tok.bos_id], layout[0])
    everything = np.arange(rows)
    for i in range(LAYOUT_TOKENS):
        b.allow(layout[i], everything, layout[i + 1] if i + 1 < LAYOUT_TOKENS else mesh_first)
    coords = np.arange(tok.coord_offset, rows)
    for k in range(1, 10):
        b.allow(slots[k - 1], coords, slots[k - 2] if k > 1 else op)
    b.allow(mesh_first, [tok.bom_id], slots[8])
    b.allow(op, [tok.bom_id], slots[8])
    b.allow(op, [tok.l_id, tok.r_id], slots[2])
    b.allow(op, [tok.eos_id], done)
    g = b.build(start)
    g.mesh_start = mesh_first
    return g


def parse_official(tok, tokens: np.ndarray, stage1: bool = False):
    """(corners or None, mesh tokens, error or None) of `<bos> layout mesh <eos>`, as the release reads it
    (layout: the pose and one more token, 25 for EdgeRunner, 17 for BPT)."""
    t = np.asarray(tokens, dtype=np.int64).ravel()
    if t.size and t[0] == tok.bos_id:
        t = t[1:]
    empty = np.zeros(0, dtype=np.int64)
    n = layout_tokens(tok)
    if t.size < n:
        return None, empty, f"sequence ended inside the layout ({t.size} of {n} tokens)"
    corners = tok.decode_pose(t[: n - 1])
    if corners is None:
        return None, empty, f"layout tokens are not {n - 1} pose tokens (unconstrained layout decoding)"
    if stage1:
        return corners, empty, None
    rest = t[n:]
    eos = np.flatnonzero(rest == tok.eos_id)
    if eos.size == 0:
        return corners, rest, "no <eos>: the mesh was cut off"
    mesh = rest[: eos[0]]
    beyond = mesh[mesh >= tok.sep_id] if tok.name == "edgerunner" else empty  # BPT's decoder skips such ids
    if beyond.size:
        return corners, mesh, (f"a coordinate slot holds id {int(beyond[0])} (<sep> or vocabulary padding), which "
                               f"the released decoder would place outside [-1, 1]")
    return corners, mesh, None


def _consistent_winding(faces: np.ndarray) -> np.ndarray:
    """Flip faces so that neighbours across each shared edge run it in opposite directions (BFS per piece)."""
    f = faces.copy()
    edges: dict[tuple[int, int], list[int]] = {}
    for i, (a, b, c) in enumerate(f):
        for u, v in ((a, b), (b, c), (c, a)):
            edges.setdefault((min(u, v), max(u, v)), []).append(i)
    seen = np.zeros(len(f), dtype=bool)
    for root in range(len(f)):
        if seen[root]:
            continue
        seen[root] = True
        queue = deque([root])
        while queue:
            i = queue.popleft()
            a, b, c = f[i]
            for u, v in ((a, b), (b, c), (c, a)):
                for j in edges[(min(u, v), max(u, v))]:
                    if seen[j]:
                        continue
                    seen[j] = True
                    fj = list(f[j])
                    if any(fj[k] == u and fj[(k + 1) % 3] == v for k in range(3)):  # same direction: flip
                        f[j] = f[j][::-1]
                    queue.append(j)
    return f


def official_cleanup(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge equal vertices, drop repeated faces, wind each piece consistently and outward (see module doc)."""
    from pixarmesh.geometry.mesh import drop_duplicate_faces

    v = np.asarray(vertices, np.float64).reshape(-1, 3)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    if len(f) == 0:
        return v, f
    uniq, inverse = np.unique(np.round(v, 8), axis=0, return_inverse=True)
    f = inverse.reshape(-1)[f]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    f = drop_duplicate_faces(f, len(uniq))
    if len(f) == 0:
        return uniq, f
    f = _consistent_winding(f)
    tri = uniq[f]  # (F, 3, 3)
    volume = np.einsum("ij,ij->", tri[:, 0], np.cross(tri[:, 1], tri[:, 2]))  # 6 x signed volume
    if volume < 0:  # trimesh fix_normals(multibody=False): one decision for the whole mesh
        f = f[:, ::-1]
    return uniq, np.ascontiguousarray(f)
