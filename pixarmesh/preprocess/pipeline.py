"""One mesh through the whole preprocessing: canonical frame, candidates, Hausdorff, selection, tokens.

Order of the steps: weld coincident vertices (closer than 1e-6), planar decimation of that mesh
(exact: the surface does not change), then per q: merge vertices closer than 1/q, planar decimation
again (what the merge made flat), quadric collapse. Merging after the exact planar pass rather than
before it keeps the paper's steps and saves three of the four expensive planar passes; the merge then
acts on the vertices that carry geometry. The Hausdorff reference is the welded planar mesh: the
original surface (within 1e-5) with fewer faces to sample and query.

Candidates (documented choice): for each q, the merged + planar-decimated mesh is collapsed to every
target it exceeds; for the smallest target it already meets, the planar result itself is the
candidate (no collapse: a 12-face box is not a candidate for 800 *and* 2000 *and* 4000, and is never
"collapsed" to a target above its size). A collapse that cannot reach its target is not a candidate.
"""

from __future__ import annotations

import numpy as np

from pixarmesh.geometry.distance import HausdorffReference
from pixarmesh.geometry.mesh import normalize_to_unit_cube, validate_mesh
from pixarmesh.preprocess.meshlab import bulk_reduce, merge_close_vertices, quadric_decimate
from pixarmesh.preprocess.planar import planar_decimate
from pixarmesh.preprocess.select import TAU, Candidate, select_candidate
from pixarmesh.preprocess.tokens import DEFAULT_TOKENIZERS, token_counts

__all__ = ["process_mesh", "candidates_for", "QS", "TARGETS", "BOUND"]

QS = (128, 256, 512, 1024)
TARGETS = (800, 2000, 4000)
BOUND = 0.95  # canonical frame: longest side spans [-BOUND, BOUND]
WELD = 1e-6  # canonical-frame distance under which vertices are the same point (before any decimation)


def candidates_for(
    vertices: np.ndarray, faces: np.ndarray, qs=QS, targets=TARGETS, hausdorff_samples: int = 20000
) -> list[tuple[Candidate, np.ndarray, np.ndarray]]:
    """Every (candidate, vertices (V', 3), faces (F', 3)) of a canonical-frame mesh, per q in order."""
    targets = sorted(targets)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)  # the original's AABB
    # planar decimation changes no geometry, so it runs once on the original (the expensive pass);
    # after each merge a second pass removes only what the merge made flat. The planar mesh is also
    # the Hausdorff reference: the same surface with fewer faces to sample and query.
    # weld exact duplicates first (UV seams, per-face vertices) so both sides of a seam are decimated
    # as one surface and the later merges create no T-junctions
    welded_v, welded_f = merge_close_vertices(vertices, faces, WELD)
    if len(welded_f) == 0:
        raise ValueError(f"every one of the {len(faces)} faces is degenerate (zero area or a repeated vertex)")
    flat_v, flat_f = planar_decimate(welded_v, welded_f)
    reference = HausdorffReference(flat_v, flat_f, hausdorff_samples)  # sampled and indexed once for every candidate
    out = []
    for q in qs:
        mv, mf = merge_close_vertices(flat_v, flat_f, 1.0 / q)
        if len(mf) == 0:
            continue
        pv, pf = planar_decimate(mv, mf)
        meets = [t for t in targets if len(pf) <= t]
        if meets:  # already small enough: the planar mesh itself, for the smallest target it meets
            h = reference.to(pv, pf)
            out.append((Candidate(q, meets[0], len(pf), len(pv), h), pv, pf))
        cv, cf = bulk_reduce(pv, pf, targets[-1])
        for t in reversed([t for t in targets if t < len(pf)]):
            # cascade: each target from the previous (larger) result — measured on 100k-face shapes and
            # the bunny: as close to the original as collapsing each from the full mesh, ~2.5x faster
            cv, cf = quadric_decimate(cv, cf, t)
            if len(cf) > t or len(cf) == 0:
                break
            # optimal placement may push a vertex a little outside the original's AABB: clamp it
            # back (projection onto the box never moves a point away from the surface inside it)
            cv = np.clip(cv, lo, hi)
            h = reference.to(cv, cf)
            out.append((Candidate(q, t, len(cf), len(cv), h), cv, cf))
    return out


def process_mesh(
    vertices, faces, *, qs=QS, targets=TARGETS, tau: float = TAU, tokenizers=DEFAULT_TOKENIZERS,
    max_tokens: int | None = None, hausdorff_samples: int = 20000,
) -> tuple[dict, tuple[np.ndarray, np.ndarray]]:
    """(record, (vertices (V', 3), faces (F', 3))) for one mesh given in its own (local) frame.

    The chosen mesh is in the canonical frame (local = canonical / scale + centre). The record has
    `status` "ok", or "rejected" with a `reason` when `max_tokens` is set and a configured tokenizer
    needs more tokens (or could not count them). `ValueError` on bad input (empty, no faces, NaN).
    """
    v, f = validate_mesh(vertices, faces)
    if len(f) == 0:
        raise ValueError("mesh has no faces")
    used, f = np.unique(f, return_inverse=True)  # drop unreferenced vertices: they are no surface
    f = f.reshape(-1, 3)
    canon, centre, scale = normalize_to_unit_cube(v[used], BOUND)  # (V', 3) canonical frame
    cands = candidates_for(canon, f, qs, targets, hausdorff_samples)
    if not cands:
        raise ValueError("no candidate: every merge/decimation left no faces or missed its target")
    best = select_candidate([c for c, _, _ in cands], tau)
    _, bv, bf = next(item for item in cands if item[0] == best)
    counts, errors = token_counts(bv, bf, tokenizers)
    record = {
        "status": "ok",
        "q": best.q,
        "target_faces": best.target_faces,
        "faces": best.faces,
        "vertices": best.vertices,
        "hausdorff": best.hausdorff,
        "centre": [float(x) for x in centre],
        "scale": float(scale),
        "tokens": counts,
        "input_faces": int(len(f)),
        "input_vertices": int(len(used)),
        "candidates": [c.to_dict() for c, _, _ in cands],
    }
    if errors:
        record["token_errors"] = errors
    if max_tokens is not None:
        over = {k: n for k, n in counts.items() if n is None or n > max_tokens}
        if over:
            record["status"] = "rejected"
            record["reason"] = "; ".join(
                f"{k}: token count unavailable ({errors.get(k)})" if n is None else f"{k}: {n} tokens > {max_tokens}"
                for k, n in over.items()
            )
    return record, (bv, bf)
