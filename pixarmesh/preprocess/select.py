"""The quality-selection rule: one candidate per mesh from all (q, target) simplifications.

tau rule (paper, supplementary): among the candidates whose Hausdorff distance to the original is
below tau, the one with the fewest faces; when none is below tau, the one with the lowest distance.
Ties break deterministically: then lower distance (resp. fewer faces), then coarser q, then the
smaller target.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

__all__ = ["Candidate", "select_candidate", "TAU"]

TAU = 0.01  # Hausdorff threshold in the canonical frame (longest side spans [-0.95, 0.95])


@dataclass(frozen=True)
class Candidate:
    q: int  # quantization level: vertices closer than 1/q were merged
    target_faces: int  # the face target of the quadric collapse
    faces: int  # faces of the result
    vertices: int  # vertices of the result
    hausdorff: float  # symmetric Hausdorff distance to the original, canonical frame

    def to_dict(self) -> dict:
        return asdict(self)


def select_candidate(candidates: list[Candidate], tau: float = TAU) -> Candidate:
    """The candidate the tau rule picks; `ValueError` for an empty list."""
    if not candidates:
        raise ValueError("no candidate to select from")
    under = [c for c in candidates if c.hausdorff < tau]
    if under:
        return min(under, key=lambda c: (c.faces, c.hausdorff, c.q, c.target_faces))
    return min(candidates, key=lambda c: (c.hausdorff, c.faces, c.q, c.target_faces))
