"""Procedural furniture for the ten object classes, built from primitives with random proportions.

`make_furniture(class_id, rng, high_poly)` returns a mesh in the object's local frame (metres): it
stands on y = 0, is centred in x and z, and its front faces +z. Most pieces are low-poly part
assemblies (artist-like: a few boxes and frusta); with `high_poly` the main body is a marching-cubes
rounded box (thousands of faces), so preprocessing has real decimation work to do.
"""

from __future__ import annotations

import numpy as np

from pixarmesh.data.toy.primitives import Mesh, box, frustum, merge, sdf_mesh, sdf_round_box

__all__ = ["make_furniture", "FURNITURE_CLASSES"]


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _body(lo, hi, high_poly: bool, rng: np.random.Generator) -> Mesh:
    """A box part; in high-poly mode a rounded box by marching cubes."""
    if not high_poly:
        return box(lo, hi)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    half = (hi - lo) / 2
    radius = min(half.min() * 0.9, _u(rng, 0.02, 0.06))
    return sdf_mesh(sdf_round_box((lo + hi) / 2, half, radius), lo, hi, resolution=36)


def _legs(w: float, d: float, h: float, t: float, inset: float = 0.0, round_legs: bool = False) -> list[Mesh]:
    out = []
    for sx in (-1, 1):
        for sz in (-1, 1):
            x = sx * (w / 2 - inset - t / 2)
            z = sz * (d / 2 - inset - t / 2)
            if round_legs:
                out.append(frustum((x, z), 0.0, h, t / 2, t / 2, sections=8))
            else:
                out.append(box([x - t / 2, 0, z - t / 2], [x + t / 2, h, z + t / 2]))
    return out


def _cabinet(rng, hp) -> Mesh:
    w, d, h = _u(rng, 0.6, 1.2), _u(rng, 0.4, 0.6), _u(rng, 0.8, 2.0)
    parts = [_body([-w / 2, 0.05, -d / 2], [w / 2, h, d / 2], hp, rng), box([-w / 2 + 0.02, 0, -d / 2 + 0.02],
                                                                             [w / 2 - 0.02, 0.05, d / 2 - 0.02])]
    doors = int(rng.integers(1, 3))
    for k in range(doors):
        x0 = -w / 2 + k * w / doors + 0.01
        x1 = x0 + w / doors - 0.02
        parts.append(box([x0, 0.08, d / 2], [x1, h - 0.03, d / 2 + 0.02]))
        hx = x1 - 0.06 if k == 0 else x0 + 0.04
        parts.append(box([hx, h / 2 - 0.08, d / 2 + 0.02], [hx + 0.02, h / 2 + 0.08, d / 2 + 0.05]))
    return merge(parts)


def _bed(rng, hp) -> Mesh:
    w, d = _u(rng, 1.0, 1.9), _u(rng, 1.9, 2.2)
    fh, mh = _u(rng, 0.2, 0.35), _u(rng, 0.15, 0.25)
    hb = _u(rng, 0.8, 1.3)
    parts = [box([-w / 2, 0, -d / 2], [w / 2, fh, d / 2]),
             _body([-w / 2 + 0.03, fh, -d / 2 + 0.05], [w / 2 - 0.03, fh + mh, d / 2 - 0.03], hp, rng),
             box([-w / 2, 0, -d / 2 - 0.06], [w / 2, hb, -d / 2])]
    for sx in ((-1, 1) if w > 1.3 else (0,)):
        cx = sx * w / 4
        parts.append(box([cx - 0.25, fh + mh, -d / 2 + 0.1], [cx + 0.25, fh + mh + 0.12, -d / 2 + 0.45]))
    return merge(parts)


def _chair(rng, hp) -> Mesh:
    w, d = _u(rng, 0.4, 0.55), _u(rng, 0.4, 0.55)
    sh, bh, t = _u(rng, 0.42, 0.5), _u(rng, 0.35, 0.5), _u(rng, 0.03, 0.05)
    round_legs = bool(rng.integers(2))
    parts = _legs(w, d, sh, t, round_legs=round_legs)
    parts.append(_body([-w / 2, sh, -d / 2], [w / 2, sh + 0.05, d / 2], hp, rng))
    parts.append(box([-w / 2, sh + 0.05, -d / 2], [w / 2, sh + 0.05 + bh, -d / 2 + 0.04]))
    if rng.random() < 0.4:  # arm rests
        for sx in (-1, 1):
            x = sx * (w / 2 - 0.02)
            parts.append(box([x - 0.02, sh + 0.2, -d / 2], [x + 0.02, sh + 0.24, d / 2 - 0.05]))
    return merge(parts)


def _sofa(rng, hp) -> Mesh:
    w, d = _u(rng, 1.4, 2.4), _u(rng, 0.8, 1.0)
    sh, bh, aw = _u(rng, 0.38, 0.45), _u(rng, 0.35, 0.5), _u(rng, 0.12, 0.22)
    parts = [_body([-w / 2 + aw, 0.08, -d / 2 + 0.2], [w / 2 - aw, sh, d / 2], hp, rng),
             _body([-w / 2, 0.08, -d / 2], [w / 2, sh + bh, -d / 2 + 0.2], hp, rng)]
    for sx in (-1, 1):
        x0, x1 = sorted((sx * w / 2, sx * (w / 2 - aw)))
        parts.append(box([x0, 0.08, -d / 2 + 0.2], [x1, sh + 0.18, d / 2]))
    parts += _legs(w, d, 0.08, 0.05, inset=0.03)
    return merge(parts)


def _table(rng, hp) -> Mesh:
    w, d, h = _u(rng, 0.8, 1.8), _u(rng, 0.6, 1.0), _u(rng, 0.7, 0.78)
    tt = _u(rng, 0.03, 0.06)
    parts = [_body([-w / 2, h - tt, -d / 2], [w / 2, h, d / 2], hp, rng)]
    if rng.random() < 0.3:  # pedestal
        parts.append(frustum((0, 0), 0.05, h - tt, 0.06, 0.05, sections=12))
        parts.append(frustum((0, 0), 0.0, 0.05, min(w, d) / 3, min(w, d) / 3, sections=16))
    else:
        parts += _legs(w, d, h - tt, _u(rng, 0.04, 0.07), inset=0.03, round_legs=bool(rng.integers(2)))
    return merge(parts)


def _desk(rng, hp) -> Mesh:
    w, d, h = _u(rng, 1.0, 1.6), _u(rng, 0.5, 0.75), _u(rng, 0.72, 0.78)
    parts = [_body([-w / 2, h - 0.04, -d / 2], [w / 2, h, d / 2], hp, rng),
             box([-w / 2, 0, -d / 2], [-w / 2 + 0.04, h - 0.04, d / 2]),
             box([w / 2 - 0.4, 0, -d / 2], [w / 2, h - 0.04, d / 2 - 0.02])]
    for k in range(3):
        y0 = 0.05 + k * (h - 0.1) / 3
        parts.append(box([w / 2 - 0.38, y0, d / 2 - 0.02], [w / 2 - 0.02, y0 + (h - 0.1) / 3 - 0.02, d / 2]))
    return merge(parts)


def _dresser(rng, hp) -> Mesh:
    w, d, h = _u(rng, 0.8, 1.5), _u(rng, 0.4, 0.55), _u(rng, 0.7, 1.1)
    rows = int(rng.integers(3, 6))
    parts = [_body([-w / 2, 0.06, -d / 2], [w / 2, h, d / 2], hp, rng)]
    parts += _legs(w, d, 0.06, 0.05, inset=0.02)
    for k in range(rows):
        y0 = 0.08 + k * (h - 0.1) / rows
        y1 = y0 + (h - 0.1) / rows - 0.02
        parts.append(box([-w / 2 + 0.02, y0, d / 2], [w / 2 - 0.02, y1, d / 2 + 0.02]))
        parts.append(box([-0.06, (y0 + y1) / 2 - 0.01, d / 2 + 0.02], [0.06, (y0 + y1) / 2 + 0.01, d / 2 + 0.04]))
    return merge(parts)


def _lamp(rng, hp) -> Mesh:
    h = _u(rng, 0.4, 1.7)
    rb, rs = _u(rng, 0.08, 0.18), _u(rng, 0.12, 0.25)
    sh = _u(rng, 0.15, 0.3)
    sections = 32 if hp else 12
    parts = [frustum((0, 0), 0.0, 0.03, rb, rb, sections),
             frustum((0, 0), 0.03, h - sh * 0.8, 0.015, 0.015, 8),
             frustum((0, 0), h - sh, h, rs, rs * _u(rng, 0.5, 0.8), sections)]
    if hp:  # a bulb-like finial on top: a marching-cubes sphere
        r = 0.04
        parts.append(sdf_mesh(lambda p: np.linalg.norm(p - [0, h + r, 0], axis=-1) - r,
                              [-r, h, -r], [r, h + 2 * r, r], resolution=20))
    return merge(parts)


def _nightstand(rng, hp) -> Mesh:
    w, d, h = _u(rng, 0.35, 0.6), _u(rng, 0.3, 0.45), _u(rng, 0.4, 0.65)
    parts = [_body([-w / 2, 0.1, -d / 2], [w / 2, h, d / 2], hp, rng)]
    parts += _legs(w, d, 0.1, 0.03, inset=0.01)
    parts.append(box([-w / 2 + 0.02, h * 0.55, d / 2], [w / 2 - 0.02, h - 0.03, d / 2 + 0.02]))
    return merge(parts)


def _bookshelf(rng, hp) -> Mesh:
    w, d, h = _u(rng, 0.6, 1.2), _u(rng, 0.25, 0.4), _u(rng, 1.0, 2.1)
    t = 0.025
    shelves = int(rng.integers(2, 6))
    parts = [box([-w / 2, 0, -d / 2], [-w / 2 + t, h, d / 2]), box([w / 2 - t, 0, -d / 2], [w / 2, h, d / 2]),
             box([-w / 2, 0, -d / 2], [w / 2, h, -d / 2 + 0.01])]
    for k in range(shelves + 2):
        y = k * (h - t) / (shelves + 1)
        parts.append(box([-w / 2 + t, y, -d / 2 + 0.01], [w / 2 - t, y + t, d / 2]))
    if hp:  # a rounded ornament box on the top shelf
        parts.append(_body([-0.1, h, -0.08], [0.1, h + 0.12, 0.08], True, rng))
    return merge(parts)


def _other(rng, hp) -> Mesh:  # a plant pot: frustum pot and a box-ish crown
    r, h = _u(rng, 0.1, 0.25), _u(rng, 0.2, 0.5)
    return merge([frustum((0, 0), 0, h, r * 0.7, r, 10), _body([-r, h, -r], [r, h + 2 * r, r], hp, rng)])


FURNITURE_CLASSES = {1: _cabinet, 2: _bed, 3: _chair, 4: _sofa, 5: _table, 6: _desk, 7: _dresser,
                     8: _lamp, 9: _nightstand, 10: _bookshelf, 11: _other}


def make_furniture(class_id: int, rng: np.random.Generator, high_poly: bool = False) -> Mesh:
    """A random piece of class `class_id` (1..11): (vertices (V, 3) float64 metres, faces (F, 3) int64).

    Standing on y = 0 and centred in x, z (so its local AABB is [-w/2, 0, -d/2] .. [w/2, h, d/2]).
    """
    if class_id not in FURNITURE_CLASSES:
        raise ValueError(f"no toy furniture for class {class_id}; known: {sorted(FURNITURE_CLASSES)}")
    v, f = FURNITURE_CLASSES[class_id](rng, high_poly)
    lo, hi = v.min(axis=0), v.max(axis=0)
    v = v - [(lo[0] + hi[0]) / 2, lo[1], (lo[2] + hi[2]) / 2]
    return v, f
