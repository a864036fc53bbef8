"""EdgeRunner codec: exact round trips over mesh families, orientation, the token layout, and a
decoder that survives any integer stream."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from pixarmesh.geometry.mesh import face_key_set, normalize_to_unit_cube, quantize_mesh
from pixarmesh.geometry.quantize import dequantize
from pixarmesh.tokenizers import build_tokenizer
from pixarmesh.tokenizers.edgerunner import EdgeRunnerTokenizer

N = 512
TOK = build_tokenizer("edgerunner", resolution=N)


def grid_to_float(g, n=N):
    return (np.asarray(g, dtype=np.float64) + 0.5) / n * 2 - 1


# --- mesh families -----------------------------------------------------------------------------------

def _primitive(kind: int) -> trimesh.Trimesh:
    c = trimesh.creation
    makers = [
        lambda: c.box(),
        lambda: c.icosphere(subdivisions=2),
        lambda: c.uv_sphere(count=[10, 12]),
        lambda: c.cylinder(radius=0.5, height=1.3, sections=14),
        lambda: c.capsule(height=1.0, radius=0.4, count=[8, 8]),
        lambda: c.cone(radius=0.6, height=1.0, sections=12),
        lambda: c.annulus(r_min=0.3, r_max=0.7, height=0.4, sections=16),
        lambda: c.torus(major_radius=0.6, minor_radius=0.2, major_sections=16, minor_sections=8),
    ]
    return makers[kind % len(makers)]()


def _random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:  # a proper rotation keeps the orientation of every face
        q[:, 0] = -q[:, 0]
    return q


@st.composite
def mesh_family(draw):
    """(vertices in [-1, 1], faces, consistently_oriented) drawn from several mesh families."""
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    n_parts = draw(st.integers(1, 3))  # several components
    parts_v, parts_f, offset = [], [], 0
    for _ in range(n_parts):
        m = _primitive(draw(st.integers(0, 7)))
        v = m.vertices @ _random_rotation(rng).T * rng.uniform(0.3, 2.0, size=3)  # anisotropic scale
        v = v + rng.uniform(-2, 2, size=3)
        f = m.faces.copy()
        if draw(st.booleans()):  # random holes
            keep = rng.random(len(f)) > draw(st.floats(0.02, 0.4))
            f = f[keep] if keep.any() else f[:1]
        parts_v.append(v)
        parts_f.append(f + offset)
        offset += len(v)
    v = np.concatenate(parts_v)
    f = np.concatenate(parts_f)
    oriented = True
    extra = draw(st.sampled_from(["none", "fan", "bowtie", "dup", "flip", "unused"]))
    if extra == "fan":  # non-manifold edge: three more faces on one edge
        a, b = f[0, 0], f[0, 1]
        tips = rng.uniform(-3, 3, size=(3, 3))
        base = len(v)
        v = np.concatenate([v, tips])
        f = np.concatenate([f, [[a, b, base], [b, a, base + 1], [a, base + 2, b]]])
    elif extra == "bowtie":  # non-manifold vertex: a fan glued at one vertex of the mesh
        apex = f[0, 0]
        ring = rng.uniform(-3, 3, size=(5, 3))
        base = len(v)
        v = np.concatenate([v, ring])
        f = np.concatenate([f, [[apex, base + i, base + (i + 1) % 5] for i in range(5)]])
    elif extra == "dup":  # duplicate (reversed too) and degenerate faces
        f = np.concatenate([f, f[:3], f[3:5, ::-1], [[f[0, 0], f[0, 0], f[0, 1]]]])
        oriented = False
    elif extra == "flip":  # inconsistent orientation
        flip = rng.random(len(f)) < 0.2
        f = np.where(flip[:, None], f[:, ::-1], f)
        oriented = False
    elif extra == "unused":
        v = np.concatenate([v, rng.uniform(-3, 3, size=(7, 3))])
    v, _, _ = normalize_to_unit_cube(v, 0.95)
    return v, f, oriented


def _assert_exact_round_trip(v, f, tok=TOK):
    tokens, submeshes = tok.encode_with_stats(v, f)
    grid, qf = quantize_mesh(v, f, tok.resolution)
    dv, df = tok.decode(tokens)
    assert df.dtype == np.int64 and df.shape == (len(qf), 3)  # nothing lost, nothing doubled
    expect = dequantize(grid, tok.resolution)
    assert face_key_set(dv, df) == face_key_set(expect, qf)
    # the layout: 10 tokens per sub-mesh, 4 per further face
    assert len(tokens) == 10 * submeshes + 4 * (len(qf) - submeshes)
    return tokens, grid, qf, dv, df


@settings(max_examples=60, deadline=None)
@given(mesh_family())
def test_round_trip_has_exactly_the_quantized_faces(case):
    v, f, oriented = case
    tokens, grid, qf, dv, df = _assert_exact_round_trip(v, f)
    if oriented:
        assert face_key_set(dv, df, oriented=True) == face_key_set(dequantize(grid, N), qf, oriented=True)


@settings(max_examples=25, deadline=None)
@given(mesh_family(), st.sampled_from([16, 64, 128, 1024]))
def test_round_trip_at_other_resolutions(case, res):
    v, f, _ = case
    tok = EdgeRunnerTokenizer(resolution=res)
    _, grid, qf, dv, df = _assert_exact_round_trip(v, f, tok)
    assert tok.vocab_size == res + 7 and tok.sep_id == res + 6
    # the encoder never flips a face, whatever the input (bad edges are borders)
    assert face_key_set(dv, df, oriented=True) == face_key_set(dequantize(grid, res), qf, oriented=True)


def test_orientation_preserved_on_closed_sphere_and_flip_detected():
    m = trimesh.creation.icosphere(subdivisions=3)
    v, f = m.vertices * 0.9, m.faces
    dv, df = TOK.decode(TOK.encode(v, f))
    grid, qf = quantize_mesh(v, f, N)
    assert face_key_set(dv, df, oriented=True) == face_key_set(dequantize(grid, N), qf, oriented=True)
    assert face_key_set(dv, df[:, ::-1], oriented=True) != face_key_set(dequantize(grid, N), qf, oriented=True)
    # decoded sphere is again a closed, consistently oriented surface
    out = trimesh.Trimesh(dv, df, process=False)
    assert out.is_watertight and out.is_winding_consistent and out.volume > 0


def test_hand_worked_square():
    """The module docstring's example: two faces of a square."""
    grid = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    tokens = TOK.encode(grid_to_float(grid), np.array([[0, 1, 2], [0, 2, 3]]))
    assert tokens.tolist() == [5, 7, 7, 6, 6, 6, 6, 7, 6, 6, 4, 6, 7, 6]
    dv, df = TOK.decode(tokens)
    tris = {tuple(map(tuple, np.round((dv[t] + 1) / 2 * N - 0.5).astype(int).tolist())) for t in df}
    assert tris == {((1, 1, 0), (0, 0, 0), (1, 0, 0)), ((0, 1, 0), (0, 0, 0), (1, 1, 0))}


def test_decoder_state_machine_by_hand():
    """BOM p q r -> (p, q, r); L x -> (x, A, C); R x -> (x, B, A)."""
    p, q, r, x, y = [6, 6, 6], [7, 6, 6], [6, 7, 6], [7, 7, 6], [6, 6, 7]
    tokens = [5, *p, *q, *r, 3, *x, 4, *y]
    dv, df = TOK.decode(tokens)
    cell = {tuple(np.round((c + 1) / 2 * N - 0.5).astype(int).tolist()): i for i, c in enumerate(dv)}
    P, Q, R, X, Y = (cell[tuple(np.array(t) - 6)] for t in (p, q, r, x, y))
    # state after BOM (A, B, C) = (P, Q, R); L x -> (X, P, R); then R y -> (Y, P, X)
    assert df.tolist() == [[P, Q, R], [X, P, R], [Y, P, X]]


def test_empty_and_degenerate_meshes():
    assert TOK.encode(np.zeros((0, 3)), np.zeros((0, 3), int)).shape == (0,)
    v = np.array([[0.0, 0, 0], [1e-5, 0, 0], [0.5, 0.5, 0]])  # first two share a cell
    assert TOK.encode(v, [[0, 1, 2]]).shape == (0,)
    dv, df = TOK.decode([])
    assert dv.shape == (0, 3) and df.shape == (0, 3)


@pytest.mark.parametrize("vertices, faces, message", [
    (np.array([[0, 0, np.nan], [1, 0, 0], [0, 1, 0]]), [[0, 1, 2]], "NaN or infinite"),
    (np.array([[0, 0, np.inf], [1, 0, 0], [0, 1, 0]]), [[0, 1, 2]], "NaN or infinite"),
    (np.zeros((3, 3)), [[0, 1, 3]], "out of range"),
    (np.zeros((3, 3)), [[0, -1, 2]], "out of range"),
    (np.zeros((3, 2)), [[0, 1, 2]], "shape"),
])
def test_bad_input_raises_value_error(vertices, faces, message):
    with pytest.raises(ValueError, match=message):
        TOK.encode(vertices, faces)


def test_closed_sphere_compression():
    """Ratio formula and a bound on sub-meshes on a closed 5,120-face sphere (target ratio <= 0.455)."""
    m = trimesh.creation.icosphere(subdivisions=4)
    tokens, submeshes = TOK.encode_with_stats(m.vertices * 0.95, m.faces)
    ratio = len(tokens) / (9 * len(m.faces))
    assert ratio == pytest.approx(4 / 9 + 6 / 9 * submeshes / len(m.faces))
    assert ratio <= 0.455


def test_pose_round_trip_and_malformed_pose():
    rng = np.random.default_rng(0)
    corners = rng.uniform(-1, 1, size=(8, 3))
    t = TOK.encode_pose(corners)
    assert t.shape == (24,) and t.min() >= 6 and t.max() <= 517
    back = TOK.decode_pose(t)
    assert np.abs(back - corners).max() <= 1 / N + 1e-12  # half a bin (bin = 2 / N)
    assert np.array_equal(t.reshape(8, 3)[1] - 6, np.floor((corners[1] + 1) / 2 * N).astype(int))
    assert TOK.decode_pose(t[:23]) is None
    assert TOK.decode_pose(np.r_[t[:23], TOK.sep_id]) is None
    assert len(TOK.pose_token_sets()) == 24
    with pytest.raises(ValueError, match="shape"):
        TOK.encode_pose(np.zeros((4, 3)))


def test_vocabulary_layout():
    assert (TOK.pad_id, TOK.bos_id, TOK.eos_id, TOK.l_id, TOK.r_id, TOK.bom_id) == (0, 1, 2, 3, 4, 5)
    assert TOK.sep_id == 518 and TOK.vocab_size == 519 and TOK.resolution == 512
    assert build_tokenizer("edgerunner", resolution=128).vocab_size == 135


# --- decoder robustness ------------------------------------------------------------------------------

def _check_decoded(dv, df):
    assert dv.dtype == np.float64 and dv.ndim == 2 and dv.shape[1] == 3
    assert df.dtype == np.int64 and df.ndim == 2 and df.shape[1] == 3
    assert np.isfinite(dv).all() and np.abs(dv).max(initial=0) < 1
    if len(df):
        assert df.min() >= 0 and df.max() < len(dv)
        assert (df[:, 0] != df[:, 1]).all() and (df[:, 1] != df[:, 2]).all() and (df[:, 0] != df[:, 2]).all()


def test_ten_thousand_fuzzed_streams_decode():
    rng = np.random.default_rng(1234)
    m = trimesh.creation.icosphere(subdivisions=1)
    valid = TOK.encode(m.vertices * 0.9, m.faces)
    decoded_faces = 0
    for i in range(10_000):
        kind = i % 4
        if kind == 0:  # anything at all, including out-of-range and negative ids
            t = rng.integers(-3, TOK.vocab_size + 3, size=rng.integers(0, 120))
        elif kind == 1:  # mostly well-shaped: ops and coordinates
            t = rng.choice([3, 4, 5, *rng.integers(6, 518, size=12)], size=rng.integers(0, 120))
        elif kind == 2:  # a valid stream, truncated and with specials spliced in
            t = valid[: rng.integers(0, len(valid) + 1)].copy()
            pos = rng.integers(0, len(t) + 1, size=rng.integers(0, 4))
            t = np.insert(t, pos, rng.choice([0, 1, 2, 3, 4, 5, 518, 10**6, -7], size=len(pos)))
        else:  # a valid stream with random replacements
            t = valid.copy()
            idx = rng.integers(0, len(t), size=rng.integers(1, 6))
            t[idx] = rng.integers(-2, TOK.vocab_size + 2, size=len(idx))
        dv, df = TOK.decode(t)
        _check_decoded(dv, df)
        decoded_faces += len(df)
    assert decoded_faces > 0


def test_decode_odd_inputs():
    bom_face = [5, 6, 6, 6, 7, 6, 6, 6, 7, 6]
    # an op before any BOM is dropped with its coordinates, the face after it survives
    dv, df = TOK.decode([3, 9, 9, 9, *bom_face])
    assert len(df) == 1
    # a BOM cut short by a special: nothing from it, reading resumes at the special
    dv, df = TOK.decode([5, 6, 6, 6, 7, 2, *bom_face])
    assert len(df) == 0  # the EOS inside ended the stream
    dv, df = TOK.decode([5, 6, 6, 6, 7, *bom_face, 3, 9, 9])  # truncated BOM, truncated tail
    assert len(df) == 1
    dv, df = TOK.decode([*bom_face, 0, 3, 9, 9, 9])  # PAD between faces is skipped
    assert len(df) == 2
    for odd in ([10**12, -5, 3], np.array([1.5, 2.0, np.nan]), np.array([2**63 + 5], dtype=np.uint64),
                [[5, 6], [6, 6]], np.array([], dtype=np.float32)):
        _check_decoded(*TOK.decode(odd))
    # floats that are whole numbers decode like ints
    assert len(TOK.decode(np.array(bom_face, dtype=np.float64))[1]) == 1
