"""The tau rule on hand-made candidate lists."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pixarmesh.preprocess.select import TAU, Candidate, select_candidate


def c(q, target, faces, h):
    return Candidate(q=q, target_faces=target, faces=faces, vertices=faces // 2 + 2, hausdorff=h)


def test_fewest_faces_among_those_under_tau():
    cands = [c(128, 800, 800, 0.012), c(256, 2000, 2000, 0.004), c(512, 4000, 3900, 0.001), c(1024, 2000, 1990, 0.009)]
    # 800 faces is over tau, so the smallest under-tau candidate is the 1990-face one
    assert select_candidate(cands) == cands[3]


def test_lowest_hausdorff_when_none_is_under_tau():
    cands = [c(128, 800, 800, 0.05), c(256, 4000, 4000, 0.02), c(512, 2000, 2000, 0.03)]
    assert select_candidate(cands) == cands[1]


def test_exactly_tau_is_not_under_tau():
    cands = [c(128, 800, 800, TAU), c(128, 2000, 2000, 0.002)]
    assert select_candidate(cands) == cands[1]
    assert select_candidate(cands, tau=0.0100001) == cands[0]


def test_ties_break_on_distance_then_coarser_q_then_smaller_target():
    a, b, d = c(512, 800, 800, 0.004), c(128, 800, 800, 0.004), c(256, 800, 800, 0.003)
    assert select_candidate([a, b, d]) == d  # same faces: lower distance
    assert select_candidate([a, b]) == b  # same faces and distance: coarser q


def test_empty_list_raises():
    with pytest.raises(ValueError, match="no candidate"):
        select_candidate([])


candidate = st.builds(
    c, st.sampled_from([128, 256, 512, 1024]), st.sampled_from([800, 2000, 4000]), st.integers(4, 4000),
    st.floats(0.0, 0.05),
)


@settings(max_examples=200, deadline=None)
@given(st.lists(candidate, min_size=1, max_size=12), st.floats(0.001, 0.03))
def test_rule_matches_its_statement(cands, tau):
    best = select_candidate(cands, tau)
    under = [x for x in cands if x.hausdorff < tau]
    if under:
        assert best in under and best.faces == min(x.faces for x in under)
        assert best.hausdorff == min(x.hausdorff for x in under if x.faces == best.faces)
    else:
        assert best.hausdorff == min(x.hausdorff for x in cands)
