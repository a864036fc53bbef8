"""Compiled (numba) inner loops of the BPT tokenizer: the fan traversal and the token parser.

`fan_patches` groups the faces of a cleaned mesh into fans (patches) around centre vertices, always
taking next the vertex with the most unvisited faces (ties: the smallest `rank`). It keeps a
vertex -> face adjacency (CSR), per-vertex unvisited-face counts and a lazy max-heap over them, so a
mesh is traversed in O(F log F) instead of rescanning every face per patch.

`reference_patches` is BPT's own order (`reference_compat`): the next centre is the vertex with the most
unvisited faces of the lowest-index unvisited face, and the rim walks the centre's faces in the
order of their sorted vertex pairs (the rules in `reference_patches`' docstring).

`parse_tokens` reads any int64 token array back into emitted vertices and fan faces; it never fails.

All work on plain int64 arrays; `pixarmesh.tokenizers.bpt` does the id arithmetic around them.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["fan_patches", "reference_patches", "parse_tokens"]


# --- a binary min-heap of int64 keys in a preallocated array ------------------------------------------
@njit(cache=True)
def _heap_push(heap, n, key):
    heap[n] = key
    i = n
    while i > 0:
        parent = (i - 1) // 2
        if heap[parent] <= heap[i]:
            break
        heap[parent], heap[i] = heap[i], heap[parent]
        i = parent
    return n + 1


@njit(cache=True)
def _heap_pop(heap, n):
    """(smallest key, new size); the heap must not be empty."""
    top = heap[0]
    n -= 1
    heap[0] = heap[n]
    i = 0
    while True:
        left = 2 * i + 1
        if left >= n:
            break
        child = left
        if left + 1 < n and heap[left + 1] < heap[left]:
            child = left + 1
        if heap[i] <= heap[child]:
            break
        heap[i], heap[child] = heap[child], heap[i]
        i = child
    return top, n


# --- the fan traversal ---------------------------------------------------------------------------------
@njit(cache=True)
def _vertex_faces(faces, n_verts):
    """Vertex -> faces adjacency (CSR): (degree (V,), pointers (V + 1,), faces (3F,) in ascending order per vertex)."""
    n_faces = faces.shape[0]
    deg = np.zeros(n_verts, np.int64)
    for f in range(n_faces):
        for k in range(3):
            deg[faces[f, k]] += 1
    vptr = np.zeros(n_verts + 1, np.int64)
    for v in range(n_verts):
        vptr[v + 1] = vptr[v] + deg[v]
    fill = vptr[:-1].copy()
    vfaces = np.empty(3 * n_faces, np.int64)
    for f in range(n_faces):
        for k in range(3):
            v = faces[f, k]
            vfaces[fill[v]] = f
            fill[v] += 1
    return deg, vptr, vfaces


@njit(cache=True)
def _find_out_edge(sorted_starts, order, used, x):
    """An unused link edge starting at vertex `x` (index into the link arrays), or -1."""
    i = np.searchsorted(sorted_starts, x)
    while i < sorted_starts.shape[0] and sorted_starts[i] == x:
        if not used[order[i]]:
            return order[i]
        i += 1
    return -1


@njit(cache=True)
def fan_patches(faces, n_verts, rank):
    """Fans covering every face exactly once.

    faces (F, 3) int64: a cleaned mesh (no degenerate or duplicate faces); rank (V,) int64: a
    permutation of 0..V-1 used to break ties between centres and rim starts.
    Returns (seq (L,) int64 vertex ids, starts (P,) int64): patch p is seq[starts[p]:starts[p+1]],
    its centre first, then the rim; its faces are (centre, rim[j], rim[j + 1]) with the input
    orientation. A closed fan (the rim returns to its start) ends with its first rim vertex again.
    """
    n_faces = faces.shape[0]
    deg, vptr, vfaces = _vertex_faces(faces, n_verts)
    by_rank = np.empty(n_verts, np.int64)  # rank -> vertex
    for v in range(n_verts):
        by_rank[rank[v]] = v
    max_deg = 0
    for v in range(n_verts):
        max_deg = max(max_deg, deg[v])
    count = deg.copy()  # unvisited faces per vertex
    visited = np.zeros(n_faces, np.bool_)

    # lazy max-heap on count: key = (max_deg - count) * V + rank; stale keys are skipped on pop
    heap = np.empty(n_verts + 3 * n_faces + 1, np.int64)
    size = 0
    for v in range(n_verts):
        if count[v] > 0:
            size = _heap_push(heap, size, (max_deg - count[v]) * n_verts + rank[v])

    seq = np.empty(3 * n_faces, np.int64)
    starts = np.empty(n_faces, np.int64)
    n_seq = 0
    n_patches = 0
    link_a = np.empty(max_deg, np.int64)  # unvisited faces of the centre c as link edges a -> b
    link_b = np.empty(max_deg, np.int64)
    link_f = np.empty(max_deg, np.int64)
    while size > 0:
        key, size = _heap_pop(heap, size)
        c = by_rank[key % n_verts]
        if count[c] != max_deg - key // n_verts or count[c] == 0:
            continue  # stale entry
        # the link of c: each unvisited face (c, a, b), rotated so c comes first, is an edge a -> b
        d = 0
        for i in range(vptr[c], vptr[c + 1]):
            f = vfaces[i]
            if visited[f]:
                continue
            if faces[f, 0] == c:
                a, b = faces[f, 1], faces[f, 2]
            elif faces[f, 1] == c:
                a, b = faces[f, 2], faces[f, 0]
            else:
                a, b = faces[f, 0], faces[f, 1]
            link_a[d], link_b[d], link_f[d] = a, b, f
            d += 1
        la, lb, lf = link_a[:d], link_b[:d], link_f[:d]
        order = np.argsort(la)
        sorted_a = la[order]
        sorted_b = np.sort(lb)
        # rim start: a vertex with more outgoing than incoming link edges (the end of an open chain);
        # on a closed link (every in == out), any. Ties: smallest rank.
        start, start_open = -1, False
        for e in range(d):
            x = la[e]
            n_in = np.searchsorted(sorted_b, x, side="right") - np.searchsorted(sorted_b, x)
            n_out = np.searchsorted(sorted_a, x, side="right") - np.searchsorted(sorted_a, x)
            is_open = n_in < n_out
            if start < 0 or (is_open and not start_open) or (
                    is_open == start_open and rank[x] < rank[la[start]]):
                start, start_open = e, is_open
        # walk the rim along unused link edges: the fan takes a maximal chain of c's faces
        used = np.zeros(d, np.bool_)
        starts[n_patches] = n_seq
        n_patches += 1
        seq[n_seq] = c
        seq[n_seq + 1] = la[start]
        n_seq += 2
        e = start
        while e >= 0:
            used[e] = True
            seq[n_seq] = lb[e]
            n_seq += 1
            f = lf[e]
            visited[f] = True
            for k in range(3):
                u = faces[f, k]
                count[u] -= 1
                if count[u] > 0:
                    size = _heap_push(heap, size, (max_deg - count[u]) * n_verts + rank[u])
            e = _find_out_edge(sorted_a, order, used, lb[e])
    return seq[:n_seq].copy(), starts[:n_patches].copy()


# --- the reference traversal (reference_compat) ----------------------------------------------------------
def reference_patches(faces: np.ndarray, n_verts: int) -> tuple[np.ndarray, np.ndarray]:
    """BPT's own patches (`patchified_mesh`, `fix_orient=True`) in `fan_patches`' output format:
    (seq (L,) int64 vertex ids, starts (P,) int64).

    faces (F, 3) int64 without a repeated vertex in a face; duplicate faces are kept, as the reference
    keeps them. The reference's rules (tokenizer-fixtures README, "Patch construction"):
    - centre: of the lowest-index unvisited face's vertices, the first with the most unvisited faces;
    - candidates: the centre's unvisited faces as [u, v, face] (u < v its other vertices), sorted;
    - the rim starts at the smallest vertex found in one pair only (a closed fan: the first pair's u)
      and repeatedly takes the first unused candidate holding the current vertex;
    - the rim is reversed when (centre, rim[0], rim[1]) is not a rotation of the face the reference's
      orientation dict holds for that triangle: the dict is filled from every face in order, so of
      faces with the same three vertices the last one decides.
    """
    f = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
    key = np.sort(f, axis=1)
    _, group = np.unique(key, axis=0, return_inverse=True)
    group = group.reshape(-1)
    last = np.full(group.max() + 1 if len(f) else 0, -1, np.int64)
    np.maximum.at(last, group, np.arange(len(f)))  # the highest face index of each vertex triple
    return _reference_traversal(f, int(n_verts), last[group])


@njit(cache=True)
def _reference_chain(sel_u, sel_v, d, res):
    """The reference's rim around a centre: a chain over the centre's unvisited faces, given as the
    pairs of their other vertices (sel_u < sel_v), sorted with their face index. Fills `res` with the
    rim; returns (rim length, positions (length - 1,) of the pairs used, in walk order).

    The rim starts at the smallest vertex found in exactly one pair (else at the first pair's u); each
    step takes the first unused pair, in sorted order, holding the current vertex, until none is left.
    """
    ends = np.sort(np.concatenate((sel_u[:d], sel_v[:d])))
    start = sel_u[0]
    i = 0
    while i < 2 * d:  # runs of equal vertices in ascending order: the first run of length 1 is the smallest
        j = i
        while j < 2 * d and ends[j] == ends[i]:
            j += 1
        if j - i == 1:
            start = ends[i]
            break
        i = j
    used = np.zeros(d, np.bool_)
    steps = np.empty(d, np.int64)
    res[0] = start
    n = 1
    while n <= d:
        x = res[n - 1]
        found = -1
        for e in range(d):
            if not used[e] and (sel_u[e] == x or sel_v[e] == x):
                found = e
                break
        if found < 0:
            break
        used[found] = True
        steps[n - 1] = found
        res[n] = sel_v[found] if sel_u[found] == x else sel_u[found]
        n += 1
    return n, steps[:n - 1]


@njit(cache=True)
def _reference_traversal(faces, n_verts, last_same):
    """`reference_patches` with last_same (F,): per face, the last face with the same three vertices."""
    n_faces = faces.shape[0]
    count, vptr, vfaces = _vertex_faces(faces, n_verts)  # count: unvisited faces per vertex
    max_deg = 0
    for v in range(n_verts):
        max_deg = max(max_deg, count[v])
    visited = np.zeros(n_faces, np.bool_)
    seq = np.empty(3 * n_faces, np.int64)
    starts = np.empty(n_faces, np.int64)
    n_seq, n_patches, first = 0, 0, 0
    cand_u = np.empty(max_deg, np.int64)
    cand_v = np.empty(max_deg, np.int64)
    cand_f = np.empty(max_deg, np.int64)
    res = np.empty(max_deg + 1, np.int64)
    while True:
        while first < n_faces and visited[first]:
            first += 1
        if first == n_faces:
            break
        # centre: the vertex of the lowest-index unvisited face with the most unvisited faces (first maximum)
        c = faces[first, 0]
        for k in range(1, 3):
            if count[faces[first, k]] > count[c]:
                c = faces[first, k]
        # candidates: c's unvisited faces as [u, v, face] with u < v, sorted (faces come in ascending order)
        d = 0
        for i in range(vptr[c], vptr[c + 1]):
            g = vfaces[i]
            if visited[g]:
                continue
            k = 0 if faces[g, 0] == c else (1 if faces[g, 1] == c else 2)
            a, b = faces[g, (k + 1) % 3], faces[g, (k + 2) % 3]
            cand_u[d], cand_v[d], cand_f[d] = min(a, b), max(a, b), g
            d += 1
        order = np.argsort(cand_u[:d] * n_verts + cand_v[:d], kind="mergesort")  # stable: ties by face index
        su, sv, sf = cand_u[:d][order], cand_v[:d][order], cand_f[:d][order]
        n, steps = _reference_chain(su, sv, d, res)
        # fix_orient: reverse the rim when (c, res[0], res[1]) is not a rotation of the deciding face
        g = last_same[sf[steps[0]]]
        k = 0 if faces[g, 0] == c else (1 if faces[g, 1] == c else 2)
        reverse = faces[g, (k + 1) % 3] != res[0]
        starts[n_patches] = n_seq
        n_patches += 1
        seq[n_seq] = c
        for j in range(n):
            seq[n_seq + 1 + j] = res[n - 1 - j] if reverse else res[j]
        n_seq += n + 1
        for e in steps:
            visited[sf[e]] = True
            for k in range(3):
                count[faces[sf[e], k]] -= 1
    return seq[:n_seq].copy(), starts[:n_patches].copy()


# --- the parser ----------------------------------------------------------------------------------------
@njit(cache=True)
def parse_tokens(tokens, n_block_ids, n_offset_ids, eos_id):
    """Emitted vertices and fan faces of any token array; never fails.

    Ids: [0, n_block_ids) block, then n_offset_ids offsets, then n_block_ids patch-start blocks.
    A patch-start id opens a patch in its block; a plain block changes the current block (before
    any patch-start it opens the first patch, as the reference-compatible stream does); an offset emits the vertex (current block, offset) once a
    block is known; the third and later vertices of a patch close the face (centre, previous,
    this). Everything stops at EOS; any other id is ignored.
    Returns (codes (M,) int64 = block * n_offset_ids + offset per emitted vertex, faces (K, 3) int64
    indices into codes).
    """
    n = tokens.shape[0]
    offset_base = n_block_ids
    patch_base = n_block_ids + n_offset_ids
    codes = np.empty(n, np.int64)
    faces = np.empty((n, 3), np.int64)
    n_codes = 0
    n_faces = 0
    block = -1
    centre = -1
    n_in_patch = 0
    for i in range(n):
        t = tokens[i]
        if t == eos_id:
            break
        if patch_base <= t < patch_base + n_block_ids:
            block = t - patch_base
            n_in_patch = 0
        elif 0 <= t < n_block_ids:
            block = t  # before the first patch-start this opens the first patch (n_in_patch is 0)
        elif offset_base <= t < patch_base and block >= 0:
            codes[n_codes] = block * n_offset_ids + (t - offset_base)
            if n_in_patch == 0:
                centre = n_codes
            elif n_in_patch >= 2:
                faces[n_faces, 0] = centre
                faces[n_faces, 1] = n_codes - 1
                faces[n_faces, 2] = n_codes
                n_faces += 1
            n_codes += 1
            n_in_patch += 1
    return codes[:n_codes].copy(), faces[:n_faces].copy()
