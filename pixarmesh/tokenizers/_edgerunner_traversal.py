"""Compiled core of the EdgeRunner codec: half-edge adjacency, the encoder traversal, the decoder.

The token layout and the decoder convention are documented in `pixarmesh.tokenizers.edgerunner`;
this module holds only the loops that numba compiles (`@njit(cache=True)`), on plain int64 arrays:

- `half_edge_neighbors(faces, num_vertices)`: for each face edge, the face across it (vectorized
  numpy). Half-edge `j` of face `f` runs `faces[f, j] -> faces[f, (j + 1) % 3]`; it has a neighbour
  only when exactly one other half-edge runs the other way and no third face uses the edge, so
  boundary, non-manifold and inconsistently oriented edges all behave as borders (this is what keeps
  the orientation of every decoded face equal to the input's).
- `traverse(...)`: the EdgeBreaker-like walk that writes the token stream.
- `decode_faces(...)`: the state machine that turns any int sequence back into faces of grid keys.

A face is held as (tip, start, end) with local entry edge `k`: start = faces[f, k],
end = faces[f, k + 1], tip = faces[f, k + 2] (mod 3), so tip -> start -> end is the face's own
orientation and start -> end is the edge it was entered through. L crosses its edge end -> tip
(local edge k + 1), R crosses tip -> start (local edge k + 2).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["half_edge_neighbors", "traverse", "decode_faces"]


def half_edge_neighbors(faces: np.ndarray, num_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """(nbr (F, 3) int64, nbr_edge (F, 3) int64): the face across each half-edge and that face's
    local index of the same edge; -1 where the edge is a border (see module docstring)."""
    f = np.ascontiguousarray(faces, dtype=np.int64)  # (F, 3)
    n = np.int64(max(num_vertices, 1))
    a, b = f, np.roll(f, -1, axis=1)  # (F, 3) half-edge a -> b
    fwd = (a * n + b).reshape(-1)  # (3F,) directed key
    rev = (b * n + a).reshape(-1)  # (3F,) key of the opposite half-edge
    order = np.argsort(fwd, kind="stable")
    keys = fwd[order]
    count_fwd = np.searchsorted(keys, fwd, "right") - np.searchsorted(keys, fwd, "left")
    lo_rev = np.searchsorted(keys, rev, "left")
    count_rev = np.searchsorted(keys, rev, "right") - lo_rev
    ok = (count_fwd == 1) & (count_rev == 1)
    opposite = np.where(ok, order[np.minimum(lo_rev, len(keys) - 1)], -1)  # (3F,) half-edge id
    nbr = np.where(ok, opposite // 3, -1).reshape(-1, 3)
    nbr_edge = np.where(ok, opposite % 3, -1).reshape(-1, 3)
    return nbr, nbr_edge


@njit(cache=True)
def _next_boundary(f, j, faces, nbr, nbr_edge, visited):
    """The boundary half-edge that follows (f, j) around the visited region, rotating about its end
    vertex through visited faces. Returns (face, edge) or (-1, -1) if the rotation does not end."""
    cf, cj = f, (j + 1) % 3
    for _ in range(faces.shape[0] + 1):
        g = nbr[cf, cj]
        if g < 0 or not visited[g]:
            return cf, cj
        m = nbr_edge[cf, cj]  # in g the same edge runs the other way, ending at our vertex
        cf, cj = g, (m + 1) % 3
    return -1, -1


@njit(cache=True)
def _loop_lengths(f, k, faces, nbr, nbr_edge, visited, max_steps):
    """Lengths (A, B) of the two boundary loops that meet at the tip after a split at face f.

    Loop A starts with the R gate tip -> start and runs until it first comes back to the tip; loop B
    is what follows until the tip is reached again. (-1, -1) when the walk does not close.
    """
    tip = faces[f, (k + 2) % 3]
    cf, cj = f, (k + 2) % 3
    len_a = -1
    steps = 0
    while steps < max_steps:
        steps += 1
        if faces[cf, (cj + 1) % 3] == tip:  # this half-edge ends at the tip
            if len_a < 0:
                len_a = steps
            else:
                return len_a, steps - len_a
        cf, cj = _next_boundary(cf, cj, faces, nbr, nbr_edge, visited)
        if cf < 0:
            break
    return -1, -1


@njit(cache=True)
def _open_sides(g, nbr, visited):
    """How many neighbours of face g are still unvisited (0 to 3)."""
    count = 0
    for j in range(3):
        h = nbr[g, j]
        if h >= 0 and not visited[h]:
            count += 1
    return count


@njit(cache=True)
def _restart_face(f, nbr, visited):
    """Where to start a sub-mesh near face f: an open neighbour whose only open side is f (the end
    of a path, which a strip started at f would strand), else f itself."""
    for j in range(3):
        h = nbr[f, j]
        if h >= 0 and not visited[h] and _open_sides(h, nbr, visited) == 1:
            return h
    return f


@njit(cache=True)
def _choose_entry(f, nbr, visited):
    """Entry edge for a face that starts a sub-mesh: one whose far side is done (visited or border),
    so both other edges stay open; edge 0 when all three are open."""
    for k in range(3):
        g = nbr[f, k]
        if g < 0 or visited[g]:
            return k
    return 0


@njit(cache=True)
def _emit_vertex(out, n, verts, v, coord0):
    out[n] = coord0 + verts[v, 0]
    out[n + 1] = coord0 + verts[v, 1]
    out[n + 2] = coord0 + verts[v, 2]
    return n + 3


@njit(cache=True)
def traverse(faces, verts, nbr, nbr_edge, order, coord0, tok_l, tok_r, tok_bom, tie_left):
    """Token stream (T,) int64 and sub-mesh count for a cleaned quantized mesh.

    `faces` (F, 3), `verts` (V, 3) grid coordinates, `nbr`/`nbr_edge` from `half_edge_neighbors`,
    `order` (F,) the start-face priority (faces sorted by centre (y, z, x)). Each sub-mesh is
    BOM + 9 coordinates, each further face L|R + 3 coordinates.

    Walk rule at a face whose two far edges both lead to unvisited faces (the other side is pushed
    on a stack and restarted later as a new sub-mesh if it is still unvisited then):
    1. go to the side with fewer open sides of its own (Warnsdorff's rule for Hamiltonian paths:
       the more constrained face first, so it is not stranded; this hugs the visited boundary);
    2. on a tie, if the tip vertex is new (no visited face touches it), go L when `tie_left`, else R:
       always turning the same way peels fans and keeps the strip spiralling along the boundary;
    3. on a tie with a visited tip, the visited boundary splits into two loops at the tip: go into
       the side whose loop is shorter (the `tie_left` side if the walk does not close).
    With one open side the walk goes there; with none the strip ends and the stack is popped. A
    sub-mesh starts at the popped face, or at its open neighbour that is the end of a path.
    """
    num_faces = faces.shape[0]
    out = np.empty(10 * num_faces, np.int64)
    n = 0
    visited = np.zeros(num_faces, np.bool_)
    touched = np.zeros(verts.shape[0], np.int64)  # visited faces around each vertex
    stack = np.empty(2 * num_faces + 1, np.int64)
    sp = 0
    submeshes = 0
    max_steps = min(6 * num_faces + 16, 1 << 14)  # bound the boundary walk on huge loops
    for oi in range(num_faces):
        if visited[order[oi]]:
            continue
        stack[0] = order[oi]
        sp = 1
        while sp > 0:
            sp -= 1
            f = stack[sp]
            if visited[f]:
                continue
            if f != order[oi]:  # a component starts at its lowest face
                f = _restart_face(f, nbr, visited)
            k = _choose_entry(f, nbr, visited)
            submeshes += 1
            out[n] = tok_bom
            n += 1
            n = _emit_vertex(out, n, verts, faces[f, (k + 2) % 3], coord0)
            n = _emit_vertex(out, n, verts, faces[f, k], coord0)
            n = _emit_vertex(out, n, verts, faces[f, (k + 1) % 3], coord0)
            while True:
                tip_is_new = touched[faces[f, (k + 2) % 3]] == 0
                visited[f] = True
                for c in range(3):
                    touched[faces[f, c]] += 1
                jl = (k + 1) % 3
                jr = (k + 2) % 3
                gl = nbr[f, jl]
                if gl >= 0 and visited[gl]:
                    gl = -1
                gr = nbr[f, jr]
                if gr >= 0 and visited[gr]:
                    gr = -1
                if gl >= 0 and gr >= 0:
                    open_l = _open_sides(gl, nbr, visited)
                    open_r = _open_sides(gr, nbr, visited)
                    go_left = tie_left
                    if open_l != open_r:
                        go_left = open_l < open_r
                    elif not tip_is_new:
                        len_a, len_b = _loop_lengths(f, k, faces, nbr, nbr_edge, visited, max_steps)
                        if len_a >= 0:
                            go_left = len_a > len_b  # loop A holds the R gate
                    stack[sp] = gr if go_left else gl
                    sp += 1
                elif gl >= 0:
                    go_left = True
                elif gr >= 0:
                    go_left = False
                else:
                    break
                j = jl if go_left else jr
                out[n] = tok_l if go_left else tok_r
                n += 1
                g = nbr[f, j]
                k = nbr_edge[f, j]
                f = g
                n = _emit_vertex(out, n, verts, faces[f, (k + 2) % 3], coord0)
    return out[:n], submeshes


@njit(cache=True)
def _read_vertex(tokens, i, coord0, res):
    """Grid key of the vertex at tokens[i:i+3], or -1 - (index of the first bad token)."""
    key = 0
    for m in range(3):
        if i + m >= tokens.shape[0]:
            return -1 - (i + m)
        c = tokens[i + m] - coord0
        if c < 0 or c >= res:
            return -1 - (i + m)
        key = key * res + c
    return key


@njit(cache=True)
def decode_faces(tokens, coord0, res, tok_l, tok_r, tok_bom, tok_eos):
    """Faces (F, 3) of grid keys ((x * res + y) * res + z), oriented tip -> start -> end.

    Never fails: a face whose coordinates are cut short or interrupted by a non-coordinate token is
    dropped and reading resumes at that token; an L/R before any complete face has nothing to hang
    on and is dropped; stray coordinates and any other id (PAD, BOS, SEP, out of range) are skipped;
    EOS ends the stream.
    """
    total = tokens.shape[0]
    out = np.empty((total // 4 + 1, 3), np.int64)
    nf = 0
    have = False
    a = 0  # tip
    b = 0  # start
    c = 0  # end
    i = 0
    while i < total:
        t = tokens[i]
        if t == tok_eos:
            break
        if t == tok_bom:
            p = _read_vertex(tokens, i + 1, coord0, res)
            q = _read_vertex(tokens, i + 4, coord0, res) if p >= 0 else p
            r = _read_vertex(tokens, i + 7, coord0, res) if q >= 0 else q
            if r < 0:
                have = False
                i = -1 - r
                continue
            a, b, c = p, q, r
            have = True
            out[nf, 0] = a
            out[nf, 1] = b
            out[nf, 2] = c
            nf += 1
            i += 10
        elif t == tok_l or t == tok_r:
            x = _read_vertex(tokens, i + 1, coord0, res)
            if x < 0:
                have = False
                i = -1 - x
                continue
            if have:
                if t == tok_l:
                    a, b, c = x, a, c
                else:
                    a, b, c = x, b, a
                out[nf, 0] = a
                out[nf, 1] = b
                out[nf, 2] = c
                nf += 1
            i += 4
        else:
            i += 1
    return out[:nf]
