"""The object sequence `<bos> pose <sep> mesh <eos>` with EdgeRunner: grammar acceptance and
rejection, token types, and the parser round trip."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from pixarmesh.geometry.boxes import box_corners
from pixarmesh.tokenizers import build_tokenizer
from pixarmesh.tokenizers.grammar import DEAD
from pixarmesh.tokenizers.sequence import TokenType, build_object_sequence, parse_object_sequence, token_types

TOK = build_tokenizer("edgerunner", resolution=512)
GRAMMAR = TOK.grammar()


def _mesh(kind: int, seed: int):
    rng = np.random.default_rng(seed)
    c = trimesh.creation
    m = [c.box(), c.icosphere(subdivisions=1), c.cylinder(0.5, 1.0, sections=9), c.annulus(0.2, 0.6, 0.3)][kind % 4]
    v = m.vertices * rng.uniform(0.3, 0.45, size=3)
    f = m.faces
    if seed % 2:  # holes: several sub-meshes
        f = f[rng.random(len(f)) > 0.3]
    return v, f


@st.composite
def object_sequences(draw):
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    corners = box_corners(rng.uniform(-0.5, 0.5, 3), rng.uniform(0.05, 0.8, 3), rng.uniform(-np.pi, np.pi))
    v, f = _mesh(draw(st.integers(0, 3)), seed)
    mesh = TOK.encode(v, f)
    tokens, types = build_object_sequence(TOK, corners, mesh)
    return corners, mesh, tokens, types


@settings(max_examples=40, deadline=None)
@given(object_sequences())
def test_grammar_accepts_encoder_output_and_types_match(case):
    corners, mesh, tokens, types = case
    assert GRAMMAR.accepts(tokens)
    assert GRAMMAR.accepts(np.r_[tokens, [TOK.pad_id] * 3])  # padding after EOS
    assert np.array_equal(token_types(TOK, tokens), types)
    assert (types == TokenType.POSE).sum() == 24 and (types == TokenType.MESH).sum() == len(mesh)
    # batched stepping gives the same states as the sequential run, and every token is allowed
    state = GRAMMAR.start
    for t in tokens:
        assert GRAMMAR.mask(state)[t]
        state = int(GRAMMAR.step(np.array([state]), np.array([t]))[0])
    assert GRAMMAR.accepting[state]
    # stage-1 prefix ends exactly in the mesh entry state
    stage1, stage1_types = build_object_sequence(TOK, corners)
    assert np.array_equal(stage1, tokens[:26]) and GRAMMAR.run(stage1) == (GRAMMAR.mesh_start, -1)
    assert stage1_types.tolist() == [TokenType.BOS] + [TokenType.POSE] * 24 + [TokenType.SEP]
    # swapping L and R keeps the sequence grammatical (the grammar does not know the mesh)
    swapped = tokens.copy()
    ops = 26 + np.flatnonzero(np.isin(tokens[26:], [3, 4]))  # L/R ids (coordinates start at 6)
    swapped[ops] = 7 - swapped[ops]
    assert GRAMMAR.accepts(swapped)


def _mutations(tokens: np.ndarray, rng):
    """Single-token mutations that a correct grammar must reject: every kind at random positions."""
    n = len(tokens)
    coord = lambda: int(rng.integers(6, 518))  # noqa: E731
    # drop any token
    for i in rng.choice(n, size=min(n, 12), replace=False):
        yield "drop", i, np.delete(tokens, i)
    # insert a coordinate, an op, a BOM or a special anywhere before the end
    for i in rng.choice(n, size=min(n, 12), replace=False):
        for ins in (coord(), 3, 4, 5, TOK.pad_id, TOK.bos_id, TOK.sep_id):
            yield f"insert {ins}", i, np.insert(tokens, i, ins)
    yield "insert eos", n - 1, np.insert(tokens, n - 1, TOK.eos_id)  # EOS EOS
    # replace a token by one of another class
    for i in rng.choice(n, size=min(n, 12), replace=False):
        t = tokens[i]
        is_coord = 6 <= t < 518
        for rep in ((3, 5, TOK.eos_id, TOK.sep_id, TOK.pad_id) if is_coord else (coord(), TOK.pad_id)):
            if rep == t or (t in (3, 4) and rep in (3, 4)):
                continue
            out = tokens.copy()
            out[i] = rep
            yield f"replace {t}->{rep}", i, out
    yield "out of range", 5, np.r_[tokens[:5], 10**6, tokens[6:]]


@settings(max_examples=25, deadline=None)
@given(object_sequences(), st.integers(0, 2**31 - 1))
def test_grammar_rejects_mutated_sequences(case, seed):
    _, _, tokens, _ = case
    rng = np.random.default_rng(seed)
    count = 0
    for what, where, mutated in _mutations(tokens, rng):
        assert not GRAMMAR.accepts(mutated), f"{what} at {where} was accepted"
        count += 1
    assert count > 20


def test_grammar_states_by_hand():
    g = GRAMMAR
    pose = [6 + i for i in range(24)]
    s, bad = g.run([1, *pose, 518])
    assert bad == -1 and s == g.mesh_start
    assert np.flatnonzero(g.mask(s)).tolist() == [5]  # BOM first
    s, _ = g.run([1, *pose, 518, 5, *[6] * 9])
    assert np.flatnonzero(g.mask(s)).tolist() == [2, 3, 4, 5]  # EOS, L, R, BOM after a face
    s, _ = g.run([1, *pose, 518, 5, *[6] * 9, 3])
    assert np.flatnonzero(g.mask(s)).tolist() == list(range(6, 518))  # 3 coordinates after L
    s, _ = g.run([1, *pose, 518, 5, *[6] * 9, 3, 6, 6, 6, 2])
    assert g.accepting[s] and np.flatnonzero(g.mask(s)).tolist() == [0]
    assert g.run([1, *pose[:23], 518])[1] == 24  # SEP where the 24th coordinate belongs
    assert g.step(np.array([g.start]), np.array([518])).tolist() == [DEAD]


@settings(max_examples=30, deadline=None)
@given(object_sequences())
def test_parse_round_trip(case):
    corners, mesh, tokens, _ = case
    parsed = parse_object_sequence(TOK, tokens)
    assert parsed.complete and parsed.error is None
    assert np.abs(parsed.corners - corners).max() <= 1 / 512 + 1e-12  # half a bin
    assert np.array_equal(parsed.mesh_tokens, mesh)
    # without BOS, too; with padding after EOS the mesh is unchanged
    again = parse_object_sequence(TOK, np.r_[tokens[1:], 0, 0])
    assert np.array_equal(again.mesh_tokens, mesh) and again.complete


def test_parse_broken_sequences():
    corners = box_corners([0, 0, 0], [0.5, 0.5, 0.5], 0.3)
    v, f = _mesh(0, 0)
    tokens, _ = build_object_sequence(TOK, corners, TOK.encode(v, f))
    cut = parse_object_sequence(TOK, tokens[:-1])
    assert not cut.complete and "cut off" in cut.error and np.array_equal(cut.mesh_tokens, tokens[26:-1])
    short = parse_object_sequence(TOK, tokens[:10])
    assert short.corners is None and "inside the pose" in short.error
    bad_pose = tokens.copy()
    bad_pose[3] = 3
    assert parse_object_sequence(TOK, bad_pose).corners is None
    stage1 = parse_object_sequence(TOK, tokens[:26], stage1=True)
    assert stage1.complete and stage1.corners is not None


@pytest.mark.parametrize("n_faces", [0, 1])
def test_tiny_meshes_build_valid_sequences(n_faces):
    v = np.array([[0.0, 0, 0], [0.5, 0, 0], [0, 0.5, 0]])
    f = np.array([[0, 1, 2]])[:n_faces]
    mesh = TOK.encode(v, f)
    tokens, _ = build_object_sequence(TOK, box_corners([0, 0, 0], [1, 1, 1], 0), mesh)
    # an empty mesh gives "<bos> pose <sep> <eos>", which the grammar rejects (BOM must come first)
    assert GRAMMAR.accepts(tokens) == (n_faces == 1)


def test_max_mesh_tokens_keeps_the_start_of_mesh_eos():
    corners = box_corners(np.zeros(3), np.full(3, 0.5), 0.0)
    mesh = TOK.encode(*_mesh(0, 0))[:3]  # three mesh tokens a, b, c
    full, full_types = build_object_sequence(TOK, corners, mesh)
    p = TOK.pose_length
    for k, (n_mesh, eos) in {0: (0, False), 2: (2, False), 3: (3, False), 4: (3, True), 9: (3, True)}.items():
        tokens, types = build_object_sequence(TOK, corners, mesh, max_mesh_tokens=k)
        assert len(tokens) == p + 2 + n_mesh + eos
        np.testing.assert_array_equal(tokens, full[: len(tokens)])
        assert list(types[p + 2:]) == [TokenType.MESH] * n_mesh + [TokenType.EOS] * eos
        np.testing.assert_array_equal(types, token_types(TOK, tokens))  # the parser's types agree
        assert parse_object_sequence(TOK, tokens, stage1=True).complete
    with pytest.raises(ValueError, match="max_mesh_tokens"):
        build_object_sequence(TOK, corners, mesh, max_mesh_tokens=-1)
    with pytest.raises(ValueError, match="come with mesh_tokens"):
        build_object_sequence(TOK, corners, max_mesh_tokens=2)
