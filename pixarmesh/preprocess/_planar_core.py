"""Compiled core of planar decimation: the constrained half-edge collapse loop (`@njit(cache=True)`).

The rules are documented in `pixarmesh.preprocess.planar`; this module holds only the loop, on plain
arrays. Adjacency is a linked list of face slots per vertex (`head`, `tail`, `nxt`, `slot_face`):
collapsing `u` into `w` appends `u`'s list to `w`'s in O(1); entries of dead faces are skipped when a
list is walked. `deg[v]` counts the live faces at `v`. Marker arrays with a running stamp stand in
for sets.

`collapse_flat` is the loop; each step of it is a helper. The helpers called once per queued vertex
are compiled into the loop (`inline="always"`), so the split costs no calls in the hot path.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["collapse_flat"]


@njit(cache=True)
def _faces_of(u, head, nxt, slot_face, alive, faces, out):
    """Live faces at u into `out`; returns how many."""
    m = 0
    k = head[u]
    while k >= 0:
        fi = slot_face[k]
        if alive[fi] and (faces[fi, 0] == u or faces[fi, 1] == u or faces[fi, 2] == u):
            out[m] = fi
            m += 1
        k = nxt[k]
    return m


@njit(cache=True)
def _apex(faces, fi, u, w):
    for j in range(3):
        x = faces[fi, j]
        if x != u and x != w:
            return x
    return -1


@njit(cache=True)
def _coplanar(fa, fb, u, w, faces, normals, offsets, valid, vertices, tol):
    if not valid[fa] or not valid[fb]:
        return False
    na, nb = normals[fa], normals[fb]
    if na[0] * nb[0] + na[1] * nb[1] + na[2] * nb[2] <= 0.0:
        return False
    a1, a2 = _apex(faces, fa, u, w), _apex(faces, fb, u, w)
    p2, p1 = vertices[a2], vertices[a1]
    d2 = abs(p2[0] * na[0] + p2[1] * na[1] + p2[2] * na[2] - offsets[fa])
    d1 = abs(p1[0] * nb[0] + p1[1] * nb[1] + p1[2] * nb[2] - offsets[fb])
    return d1 <= tol and d2 <= tol


@njit(cache=True)
def _on_segment(vertices, u, a, b, tol):
    pu, pa, pb = vertices[u], vertices[a], vertices[b]
    ab = pb - pa
    length2 = ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2]
    if length2 == 0.0:
        return False
    t = ((pu[0] - pa[0]) * ab[0] + (pu[1] - pa[1]) * ab[1] + (pu[2] - pa[2]) * ab[2]) / length2
    if not (0.0 < t < 1.0):
        return False
    off = pa + t * ab - pu
    return off[0] * off[0] + off[1] * off[1] + off[2] * off[2] <= tol * tol


@njit(cache=True)
def collapse_flat(vertices, faces_in, candidates, dist_tol, min_area2):
    """(faces (F, 3) int64 with collapses applied, alive (F,) bool) — see `planar.planar_decimate`.

    Vertices are taken from a FIFO queue (the candidates first, then the neighbours of each collapsed
    vertex); a vertex u collapses into a neighbour w when its fan is one manifold disk, w is a target
    (`_targets`), the link condition holds and no remaining face flips (`_can_collapse`).
    """
    nv, nf = vertices.shape[0], faces_in.shape[0]
    faces = faces_in.copy()
    alive = np.ones(nf, np.bool_)
    normals, offsets, valid = _face_planes(vertices, faces)
    head, tail, nxt, slot_face, deg = _adjacency(faces, nv)
    mark = np.zeros(nv, np.int64)  # neighbour stamps of the vertex being classified
    pos = np.zeros(nv, np.int64)  # its neighbour's slot in the fan arrays
    mark_w = np.zeros(nv, np.int64)  # neighbour stamps of the collapse target
    fmark = np.zeros(nf, np.int64)
    stamp, wstamp = 0, 0
    queue = np.empty(nv + 1, np.int64)  # ring buffer: a vertex is queued at most once at a time
    queued = np.zeros(nv, np.bool_)
    qhead, qlen = 0, 0
    for u in candidates:
        queue[(qhead + qlen) % (nv + 1)] = u
        qlen += 1
        queued[u] = True
    fl = np.empty(16, np.int64)
    wl = np.empty(16, np.int64)
    while qlen > 0:
        u = queue[qhead]
        qhead = (qhead + 1) % (nv + 1)
        qlen -= 1
        queued[u] = False
        if deg[u] == 0:
            continue
        if fl.shape[0] < deg[u]:
            fl = np.empty(2 * deg[u], np.int64)
        m = _faces_of(u, head, nxt, slot_face, alive, faces, fl)
        stamp += 1
        nbr, cnt, f1, f2, n = _fan(u, fl, m, faces, mark, pos, stamp)
        if n < 0 or not _is_one_disk(u, fl, m, n, cnt, f1, f2, faces, pos, fmark, stamp):
            continue
        targets = _targets(u, n, nbr, cnt, f1, f2, faces, normals, offsets, valid, vertices, dist_tol)
        order = _target_order(u, targets, nbr, vertices, deg)
        for oi in range(order.shape[0]):
            s = targets[order[oi]]
            w = nbr[s]
            if wl.shape[0] < deg[w]:
                wl = np.empty(2 * deg[w], np.int64)
            wstamp += 1
            if not _can_collapse(u, w, s, fl, m, nbr, n, cnt, f1, f2, faces, normals, valid, vertices, min_area2,
                                 head, nxt, slot_face, alive, wl, mark_w, wstamp):
                continue
            _collapse(u, w, s, fl, m, cnt, f1, f2, faces, alive, normals, offsets, vertices, deg, head, tail, nxt)
            for t in range(n):  # the fan's vertices may collapse now
                x = nbr[t]
                if deg[x] > 0 and not queued[x]:
                    queue[(qhead + qlen) % (nv + 1)] = x
                    qlen += 1
                    queued[x] = True
            break
    return faces, alive


@njit(cache=True)
def _face_planes(vertices, faces):
    """Per face: unit normal (F, 3), plane offset n . p0 (F,), and whether it has an area (F,)."""
    nf = faces.shape[0]
    normals = np.zeros((nf, 3))
    offsets = np.zeros(nf)
    valid = np.zeros(nf, np.bool_)
    for fi in range(nf):
        p0, p1, p2 = vertices[faces[fi, 0]], vertices[faces[fi, 1]], vertices[faces[fi, 2]]
        n = np.cross(p1 - p0, p2 - p0)
        length = np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
        if length > 0.0:
            normals[fi] = n / length
            offsets[fi] = normals[fi, 0] * p0[0] + normals[fi, 1] * p0[1] + normals[fi, 2] * p0[2]
            valid[fi] = True
    return normals, offsets, valid


@njit(cache=True)
def _adjacency(faces, nv):
    """The per-vertex linked lists of face slots (head, tail, nxt, slot_face) and the face count per vertex."""
    nf = faces.shape[0]
    head = -np.ones(nv, np.int64)
    tail = -np.ones(nv, np.int64)
    nxt = -np.ones(3 * nf, np.int64)
    slot_face = np.empty(3 * nf, np.int64)
    deg = np.zeros(nv, np.int64)
    k = 0
    for fi in range(nf):
        for j in range(3):
            x = faces[fi, j]
            slot_face[k] = fi
            if head[x] < 0:
                head[x] = k
            else:
                nxt[tail[x]] = k
            tail[x] = k
            deg[x] += 1
            k += 1
    return head, tail, nxt, slot_face, deg


@njit(cache=True, inline="always")
def _fan(u, fl, m, faces, mark, pos, stamp):
    """u's fan: its neighbours `nbr[:n]`, each with the one or two faces on edge (u, neighbour) (`cnt`,
    `f1`, `f2`); `pos[x]` becomes x's slot. n is -1 when an edge has more than two faces (non-manifold)."""
    nbr = np.empty(2 * m, np.int64)
    cnt = np.zeros(2 * m, np.int64)
    f1 = np.empty(2 * m, np.int64)
    f2 = np.empty(2 * m, np.int64)
    n = 0
    bad = False
    for i in range(m):
        fi = fl[i]
        for j in range(3):
            x = faces[fi, j]
            if x == u:
                continue
            if mark[x] != stamp:
                mark[x] = stamp
                pos[x] = n
                nbr[n] = x
                n += 1
            s = pos[x]
            if cnt[s] == 0:
                f1[s] = fi
            elif cnt[s] == 1:
                f2[s] = fi
            else:
                bad = True  # non-manifold edge
            cnt[s] += 1
    return nbr, cnt, f1, f2, (-1 if bad else n)


@njit(cache=True, inline="always")
def _is_one_disk(u, fl, m, n, cnt, f1, f2, faces, pos, fmark, stamp):
    """Whether u's fan is one connected disk: closed (no border edge) or open with exactly two border edges."""
    borders = 0
    for s in range(n):
        borders += cnt[s] == 1
    if not ((borders == 0 and m == n) or (borders == 2 and m == n - 1)):
        return False
    stack = np.empty(m, np.int64)  # walk the fan from its first face across shared edges
    stack[0] = fl[0]
    fmark[fl[0]] = stamp
    top, seen = 1, 1
    while top > 0:
        top -= 1
        fi = stack[top]
        for j in range(3):
            x = faces[fi, j]
            if x == u:
                continue
            s = pos[x]
            for fj in (f1[s], f2[s]) if cnt[s] == 2 else (f1[s], f1[s]):
                if fmark[fj] != stamp:
                    fmark[fj] = stamp
                    stack[top] = fj
                    top += 1
                    seen += 1
    return seen == m


@njit(cache=True, inline="always")
def _targets(u, n, nbr, cnt, f1, f2, faces, normals, offsets, valid, vertices, dist_tol):
    """Fan slots u may collapse towards: every neighbour when no edge of u is a feature (border or crease),
    the two ends when exactly two are and u lies on the segment between them, else none."""
    nfeat = 0
    fa, fb = -1, -1
    for s in range(n):
        if cnt[s] == 1 or not _coplanar(f1[s], f2[s], u, nbr[s], faces, normals, offsets, valid, vertices, dist_tol):
            nfeat += 1
            if nfeat == 1:
                fa = s
            elif nfeat == 2:
                fb = s
    if nfeat == 0:
        return np.arange(n)
    if nfeat == 2 and _on_segment(vertices, u, nbr[fa], nbr[fb], dist_tol):
        return np.array([fa, fb])
    return np.empty(0, np.int64)


@njit(cache=True, inline="always")
def _target_order(u, targets, nbr, vertices, deg):
    """Low-degree targets first (so no hub vertex with a huge fan forms), then the nearest."""
    d2 = np.empty(targets.shape[0])
    for i in range(targets.shape[0]):
        dv = vertices[nbr[targets[i]]] - vertices[u]
        d2[i] = dv[0] * dv[0] + dv[1] * dv[1] + dv[2] * dv[2]
    if targets.shape[0] == 0:
        return np.empty(0, np.int64)
    scale = d2.max() + 1e-300
    key = np.empty(targets.shape[0])
    for i in range(targets.shape[0]):
        key[i] = deg[nbr[targets[i]]] + 0.5 * d2[i] / scale
    return np.argsort(key)


@njit(cache=True, inline="always")
def _can_collapse(u, w, s, fl, m, nbr, n, cnt, f1, f2, faces, normals, valid, vertices, min_area2,
                  head, nxt, slot_face, alive, wl, mark_w, wstamp):
    """Whether u may collapse into w (fan slot s): the link condition holds and no remaining face flips
    or degenerates."""
    # link condition: the common neighbours of u and w are exactly the apexes of edge (u, w)
    apex1 = _apex(faces, f1[s], u, w)
    apex2 = _apex(faces, f2[s], u, w) if cnt[s] == 2 else -1
    mw = _faces_of(w, head, nxt, slot_face, alive, faces, wl)
    for i in range(mw):
        for j in range(3):
            mark_w[faces[wl[i], j]] = wstamp
    for t in range(n):
        x = nbr[t]
        if x != w and x != apex1 and x != apex2 and mark_w[x] == wstamp:
            return False
    for i in range(m):
        fi = fl[i]
        if fi == f1[s] or (cnt[s] == 2 and fi == f2[s]):
            continue
        p = np.empty((3, 3))
        for j in range(3):
            x = faces[fi, j]
            p[j] = vertices[w if x == u else x]
        c = np.cross(p[1] - p[0], p[2] - p[0])
        if not valid[fi] or c[0] * normals[fi, 0] + c[1] * normals[fi, 1] + c[2] * normals[fi, 2] <= min_area2:
            return False
    return True


@njit(cache=True, inline="always")
def _collapse(u, w, s, fl, m, cnt, f1, f2, faces, alive, normals, offsets, vertices, deg, head, tail, nxt):
    """Collapse u into w: drop the faces on edge (u, w), move u's other faces to w, update their planes."""
    for fi in (f1[s], f2[s]) if cnt[s] == 2 else (f1[s], f1[s]):
        if alive[fi]:
            alive[fi] = False
            for j in range(3):
                deg[faces[fi, j]] -= 1
    for i in range(m):
        fi = fl[i]
        if not alive[fi]:
            continue
        for j in range(3):
            if faces[fi, j] == u:
                faces[fi, j] = w
        p0, p1, p2 = vertices[faces[fi, 0]], vertices[faces[fi, 1]], vertices[faces[fi, 2]]
        c = np.cross(p1 - p0, p2 - p0)
        normals[fi] = c / np.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
        offsets[fi] = normals[fi, 0] * p0[0] + normals[fi, 1] * p0[1] + normals[fi, 2] * p0[2]
        deg[w] += 1
    deg[u] = 0
    nxt[tail[w]] = head[u]  # u's faces now belong to w
    tail[w] = tail[u]
    head[u] = -1
