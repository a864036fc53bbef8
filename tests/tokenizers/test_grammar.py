"""The generic DFA: building, stepping a batch, accepting and rejecting."""

from __future__ import annotations

import numpy as np
import pytest

from pixarmesh.tokenizers.grammar import DEAD, GrammarBuilder


def ab_star_c():
    """Vocabulary {0: a, 1: b, 2: c}; sentences a b* c."""
    g = GrammarBuilder(3)
    s0, s1, s2 = g.state("start"), g.state("loop"), g.state("end")
    g.allow(s0, [0], s1)
    g.allow(s1, [1], s1)
    g.allow(s1, [2], s2)
    g.accept(s2)
    return g.build(s0)


def test_accepts_and_rejects():
    g = ab_star_c()
    assert g.accepts([0, 2]) and g.accepts([0, 1, 1, 1, 2])
    assert not g.accepts([0, 1])  # a prefix, not a sentence
    assert g.accepts_prefix([0, 1])
    assert not g.accepts_prefix([1])
    assert g.run([0, 1, 0, 2]) == (DEAD, 2)
    assert g.run([0, 7]) == (DEAD, 1)  # out-of-range id is rejected, not an IndexError


def test_batched_step_matches_sequential():
    g = ab_star_c()
    rows = [[0, 1, 2], [0, 2, 2], [1, 0, 0]]
    states = np.full(3, g.start)
    for t in range(3):
        states = g.step(states, np.array([r[t] for r in rows]))
    assert states.tolist() == [g.run(r)[0] for r in rows] == [g.state("end"), DEAD, DEAD]
    assert g.step(np.array([g.start]), np.array([99])).tolist() == [DEAD]


def test_conflicting_transitions_are_an_error():
    g = GrammarBuilder(2)
    s = g.state("s")
    g.allow(s, [0, 1], s)
    g.allow(s, [1], DEAD)
    with pytest.raises(ValueError, match="two transitions"):
        g.build(s)
    with pytest.raises(ValueError, match="already exists"):
        g.state("s")
