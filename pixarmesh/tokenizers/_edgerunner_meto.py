"""EdgeRunner's own traversal (`order: meto`): the token stream of the reference `meto` tokenizer.

The released EdgeRunner base was trained on the streams of `meto` (`NVlabs/EdgeRunner`, `meto/`,
`Engine_LR_ABSCO`, 512 bins). This module re-implements its rules from their description (see
`tests/fixtures/edgerunner_meto.md` for the facts and the recorded streams it is checked against):

- quantization (`geometry.quantize.quantize_float32`, applied by the tokenizer): each coordinate is
  rounded to float32, then `min(int((x + 1) * n / 2), n - 1)` in float32;
- mesh: every vertex index is its own vertex (no merging of vertices that share a cell) and every
  face is kept, as `meto` consumes the arrays it is given;
- half-edge `j` of face `[a, b, c]` has tip (opposite vertex) `tri[j]`, start `tri[j+1]`, end
  `tri[j+2]`; its next half-edge is slot `j+1`, its previous slot `j+2`;
- twins: the two first half-edges on an unordered vertex pair, in face-then-slot order; a third or
  later one has no twin (a border). The start and end of every border are marked visited up front;
- gate: each face's three half-edges go through `std::sort` with "border first, else by the float32
  distance between the two tips across the edge"; that comparator is not a strict weak order, so the
  libstdc++ insertion sort it runs on three items decides the order (borders end up in descending slot
  order). The first one is the gate a sub-mesh starts from;
- face order: `std::sort` by centre (float32 (sum of the three quantized ints) / 3, compared in
  (y, z, x) order); components are numbered by a search over twins in that order; then `std::sort`
  again by (component, centre). Exact ties fall as libstdc++'s introsort puts them (`_stl_sort`);
- walk: for each face in that order not yet visited, a sub-mesh `BOM tip start end` from its gate;
  on entering a face whose winding disagrees with the twin it came from, the face is flipped. At a
  face with tip t: t new -> mark it, L, go across next; both sides done -> end (no token), resume the
  last pending side; previous side done -> L across next; next side done -> R across previous;
  neither (a split) -> count both boundary loops of the unvisited region, go to the shorter (L on
  len_next < len_prev, else R) and leave the other side pending, to start a new sub-mesh from it if
  it is still unvisited then.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from pixarmesh.tokenizers._stl_sort import stl_sort

__all__ = ["meto_tokens"]

_L, _R, _E = 0, 1, 2  # face types as meto records them (E: the last face of a branch)
_OK, _OPEN_LOOP, _BOUND = 0, 1, 2  # traversal status


def _twins(tri: np.ndarray) -> np.ndarray:
    """(3F,) twin half-edge id (3 * face + slot) of each half-edge, -1 for a border."""
    key = _edge_keys(tri)
    return _pair_first_two(key, np.argsort(key, kind="stable"))  # equal pairs keep face-then-slot order


@njit(cache=True)
def _edge_keys(tri):
    """(3F,) unordered vertex pair (start, end) of half-edge 3f + j as one int64."""
    n = tri.max() + 1
    key = np.empty(3 * tri.shape[0], np.int64)
    for f in range(tri.shape[0]):
        for j in range(3):
            s, e = tri[f, (j + 1) % 3], tri[f, (j + 2) % 3]
            key[3 * f + j] = min(s, e) * n + max(s, e)
    return key


@njit(cache=True)
def _pair_first_two(key, order):
    """Twins: in each run of equal keys of `order`, its first two half-edges; the rest stay -1."""
    twin = np.full(key.shape[0], -1, np.int64)
    for i in range(1, order.shape[0]):
        a, b = order[i - 1], order[i]
        if key[a] == key[b] and (i == 1 or key[order[i - 2]] != key[a]):
            twin[a], twin[b] = b, a
    return twin


@njit(cache=True)
def _tip_distance(tri, grid, twin):
    """(3F,) float32 |tip - twin's tip| as meto computes it: int differences, then the float32 norm
    sqrt(x*x + y*y + z*z); 0 at borders."""
    dist = np.zeros(twin.shape[0], np.float32)
    for h in range(twin.shape[0]):
        t = twin[h]
        if t < 0:
            continue
        a, b = tri[h // 3, h % 3], tri[t // 3, t % 3]
        acc = np.float32(0)
        for k in range(3):
            d = np.float32(grid[b, k] - grid[a, k])
            acc = np.float32(acc + np.float32(d * d))
        dist[h] = np.float32(np.sqrt(acc))
    return dist


@njit(cache=True)
def _face_sums(tri, grid):
    """(F, 3) int64 sum of each face's three quantized vertices, per axis."""
    sums = np.zeros((tri.shape[0], 3), np.int64)
    for f in range(tri.shape[0]):
        for c in range(3):
            for k in range(3):
                sums[f, k] += grid[tri[f, c], k]
    return sums


@njit(cache=True)
def _gate_less(twin, dist, a, b):
    """meto's half-edge comparator: a border goes first (even before another border), else the
    shorter tip distance."""
    if twin[a] < 0:
        return True
    if twin[b] < 0:
        return False
    return dist[a] < dist[b]


@njit(cache=True)
def _gates(twin, dist):
    """(F,) slot of each face's first half-edge after meto's three-item `std::sort`, which libstdc++
    runs as an insertion sort: an item less than the first moves to the front, else it shifts left
    while less than its left neighbour."""
    num_faces = twin.shape[0] // 3
    gate = np.empty(num_faces, np.int64)
    h = np.empty(3, np.int64)
    for f in range(num_faces):
        h[0], h[1], h[2] = 3 * f, 3 * f + 1, 3 * f + 2
        for i in range(1, 3):
            val = h[i]
            j = i
            if _gate_less(twin, dist, val, h[0]):
                j = 0
                for k in range(i, 0, -1):
                    h[k] = h[k - 1]
            else:
                while _gate_less(twin, dist, val, h[j - 1]):
                    h[j] = h[j - 1]
                    j -= 1
            h[j] = val
        gate[f] = h[0] - 3 * f
    return gate


@njit(cache=True)
def _components(twin, order):
    """(F,) component number of each face: a breadth-first search over twins, started at each face of
    `order` not yet reached, numbers components by their first face in `order`."""
    num_faces = order.shape[0]
    comp = np.full(num_faces, -1, np.int64)
    queue = np.empty(num_faces, np.int64)
    count = 0
    for start in order:
        if comp[start] >= 0:
            continue
        comp[start] = count
        queue[0] = start
        head, tail = 0, 1
        while head < tail:
            f = queue[head]
            head += 1
            for j in range(3):
                t = twin[3 * f + j]
                if t >= 0 and comp[t // 3] < 0:
                    comp[t // 3] = count
                    queue[tail] = t // 3
                    tail += 1
        count += 1
    return comp


def _face_order(tri: np.ndarray, grid: np.ndarray, twin: np.ndarray) -> np.ndarray:
    """(F,) faces in meto's order: `std::sort` by centre (y, z, x), then by (component, centre)."""
    sums = _face_sums(tri, grid).astype(np.float32)  # (F, 3) x, y, z
    centre = (sums.astype(np.float64) / 3.0).astype(np.float32)  # float(sum) / 3.0 stored as float
    by_centre = np.lexsort((centre[:, 0], centre[:, 2], centre[:, 1]))  # y, then z, then x
    c = centre[by_centre]
    new = np.r_[True, (c[1:] != c[:-1]).any(axis=1)]
    rank = np.empty(len(tri), np.int64)
    rank[by_centre] = np.cumsum(new) - 1  # dense rank: equal centres share one
    first = stl_sort(np.arange(len(tri)), rank)
    comp = _components(twin, first)
    return stl_sort(first, comp * len(tri) + rank)


@njit(cache=True)
def _half(tri, flipped, h, k):
    """Vertex k of half-edge h in its face's current winding: 0 tip, 1 start, 2 end."""
    f, j = h // 3, h % 3
    if flipped[f] and k > 0:
        k = 3 - k
    return tri[f, (j + k) % 3]


@njit(cache=True)
def _step(flipped, h, forward):
    """The next (forward) or previous half-edge of h in its face's current winding."""
    f, j = h // 3, h % 3
    if flipped[f]:
        forward = not forward
    return 3 * f + (j + (1 if forward else 2)) % 3


@njit(cache=True)
def _loop_length(start, forward, twin, visited, flipped):
    """Length of the boundary loop of the unvisited region from half-edge `start`, walking by next
    (`forward`) or previous, rotating across twins of unvisited faces; -1 if it never comes back
    (a walk longer than the number of half-edges repeats a state: meto would loop forever)."""
    cur = start
    length = 0
    steps = 0
    while True:
        length += 1
        cur = _step(flipped, cur, forward)
        steps += 1
        while twin[cur] >= 0 and not visited[twin[cur] // 3]:
            cur = _step(flipped, twin[cur], forward)
            steps += 1
            if steps > twin.shape[0]:
                return -1
        if cur == start:
            return length
        if steps > twin.shape[0]:
            return -1


@njit(cache=True)
def _emit(out, n, grid, v, coord0):
    for a in range(3):
        out[n + a] = coord0 + grid[v, a]
    return n + 3


@njit(cache=True)
def _enter(c, tri, twin, flipped, out, n, grid, coord0):
    """Entering face c // 3 across twin[c]: flip it if its winding disagrees, then write its tip."""
    o = twin[c]
    if not (_half(tri, flipped, c, 1) == _half(tri, flipped, o, 2)
            and _half(tri, flipped, c, 2) == _half(tri, flipped, o, 1)):
        flipped[c // 3] = not flipped[c // 3]
    return _emit(out, n, grid, tri[c // 3, c % 3], coord0)


@njit(cache=True)
def _traverse(tri, grid, twin, gate, order, vmark, coord0, tok_l, tok_r, tok_bom):
    """(tokens, face entries, their types, status) of meto's walk; status _OK or _OPEN_LOOP.

    Only a new tip can lead into a visited face (across an edge that a face repeating a vertex
    shares with itself); meto enters it again, and so does this walk. A new tip is marked, so there
    are at most F + V entries (_BOUND guards the arrays sized for that).
    """
    num_faces = tri.shape[0]
    cap = num_faces + grid.shape[0]
    out = np.empty(10 * num_faces + 4 * grid.shape[0], np.int64)
    seq = np.empty(cap, np.int64)
    kind = np.empty(cap, np.int64)
    visited = np.zeros(num_faces, np.bool_)
    flipped = np.zeros(num_faces, np.bool_)
    pending = np.empty(cap + 1, np.int64)  # sides left at splits, last in first out
    n = nf = 0
    for start in order:
        if visited[start]:
            continue
        pending[0] = 3 * start + gate[start]
        sp = 1
        while sp > 0:
            sp -= 1
            c = pending[sp]
            if visited[c // 3]:
                continue
            out[n] = tok_bom
            n += 1
            for k in range(3):  # tip, start, end of the gate
                n = _emit(out, n, grid, _half(tri, flipped, c, k), coord0)
            vmark[_half(tri, flipped, c, 1)] = True
            vmark[_half(tri, flipped, c, 2)] = True
            first = True
            while True:
                if c < 0 or nf >= cap:
                    return out[:n], seq[:nf], kind[:nf], _BOUND
                if not first:
                    n = _enter(c, tri, twin, flipped, out, n, grid, coord0)
                first = False
                visited[c // 3] = True
                seq[nf] = c // 3
                tip = tri[c // 3, c % 3]
                across_next = twin[_step(flipped, c, True)]
                across_prev = twin[_step(flipped, c, False)]
                next_done = across_next < 0 or visited[across_next // 3]
                prev_done = across_prev < 0 or visited[across_prev // 3]
                if not vmark[tip]:
                    vmark[tip] = True
                    go_next = True
                elif next_done and prev_done:
                    kind[nf] = _E
                    nf += 1
                    break
                elif next_done or prev_done:
                    go_next = prev_done
                else:
                    len_next = _loop_length(across_next, True, twin, visited, flipped)
                    len_prev = _loop_length(across_prev, False, twin, visited, flipped)
                    if len_next < 0 or len_prev < 0:
                        return out[:n], seq[:nf], kind[:nf], _OPEN_LOOP
                    go_next = len_next < len_prev
                    pending[sp] = across_prev if go_next else across_next
                    sp += 1
                out[n] = tok_l if go_next else tok_r
                n += 1
                kind[nf] = _L if go_next else _R
                nf += 1
                c = across_next if go_next else across_prev
    return out[:n], seq[:nf], kind[:nf], _OK


def meto_tokens(grid: np.ndarray, faces: np.ndarray, coord0: int, tok_l: int, tok_r: int,
                tok_bom: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(tokens (T,), face order (F,), face types (F,) 0 L / 1 R / 2 end) of meto's encoder (a face
    repeating a vertex can appear twice in the order, as in meto's).

    `grid` (V, 3) int quantized vertices, `faces` (F, 3) int indices, both taken as they are.
    Raises ValueError where meto itself would never finish.
    """
    tri = np.ascontiguousarray(faces, dtype=np.int64)
    grid = np.ascontiguousarray(grid, dtype=np.int64)
    if len(tri) == 0:
        empty = np.zeros(0, np.int64)
        return empty, empty, empty
    twin = _twins(tri)
    gate = _gates(twin, _tip_distance(tri, grid, twin))
    order = _face_order(tri, grid, twin)
    vmark = np.zeros(len(grid), np.bool_)
    border = twin < 0
    vmark[tri[:, [1, 2, 0]].reshape(-1)[border]] = True  # start and end of every border half-edge
    vmark[tri[:, [2, 0, 1]].reshape(-1)[border]] = True
    tokens, seq, kind, status = _traverse(tri, grid, twin, gate, order, vmark, coord0, tok_l, tok_r, tok_bom)
    if status == _OPEN_LOOP:
        raise ValueError("edgerunner order 'meto' cannot encode this mesh: a boundary walk at a split does "
                         "not close (the reference tokenizer loops forever); repair non-manifold edges first")
    if status == _BOUND:
        raise RuntimeError("meto walk left its F + V entry bound: a bug in _edgerunner_meto")
    return tokens, seq, kind
