"""BPT tokenizer: vocabulary layout, hand-worked streams, exact round trips, robust decoding, grammar."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from pixarmesh.geometry.mesh import face_key_set, quantize_mesh
from pixarmesh.geometry.quantize import dequantize
from pixarmesh.tokenizers import build_tokenizer
from pixarmesh.tokenizers.sequence import build_object_sequence, parse_object_sequence

N = 128
MODES = [False, True]  # reference_compat


@pytest.fixture(scope="module", params=MODES, ids=["default", "compat"])
def tok(request):
    return build_tokenizer("bpt", reference_compat=request.param)


def grid(points) -> np.ndarray:
    """Float vertices at the centres of the given grid cells (resolution 128)."""
    return dequantize(np.asarray(points), N)


# --- vocabulary -------------------------------------------------------------------------------------------
def test_default_ids():
    t = build_tokenizer("bpt")
    assert (t.n_block_ids, t.offset_base, t.patch_base) == (512, 512, 4608)
    assert (t.eos_id, t.sep_id, t.bos_id, t.pad_id, t.vocab_size) == (5120, 5121, 5122, 5123, 5124)
    assert t.pose_length == 16


def test_paper_vocabulary_at_512():
    t = build_tokenizer("bpt", resolution=512, blocks_per_axis=16)
    assert t.offsets_per_axis == 32
    assert t.eos_id == 16 ** 3 + 32 ** 3 + 16 ** 3 == 40960
    assert t.vocab_size == 40964


def test_bad_options():
    with pytest.raises(ValueError, match="multiple of blocks_per_axis"):
        build_tokenizer("bpt", resolution=100, blocks_per_axis=8)
    with pytest.raises(ValueError, match="at least 2"):
        build_tokenizer("bpt", resolution=1, blocks_per_axis=1)


def test_block_offset_split_is_a_bijection():
    t = build_tokenizer("bpt", resolution=12, blocks_per_axis=3)  # 3 blocks x 4 offsets per axis
    q = np.stack(np.meshgrid(*[np.arange(12)] * 3, indexing="ij"), -1).reshape(-1, 3)
    block, offset = t._split(q)
    assert block.min() == 0 and block.max() == 26 and offset.min() == 27 and offset.max() == 27 + 63
    assert len(set(zip(block.tolist(), offset.tolist(), strict=True))) == len(q)
    assert np.array_equal(t._join(block, offset - t.offset_base), q)
    # hand-worked: (5, 0, 11) -> blocks (1, 0, 2), offsets (1, 0, 3)
    assert t._split(np.array([5, 0, 11])) == (1 * 9 + 0 * 3 + 2, 27 + 1 * 16 + 0 * 4 + 3)


# --- hand-worked streams ----------------------------------------------------------------------------------
# A closed hexagon fan in the plane y = 20 around c = (20, 20, 20), plus a separate triangle.
# Blocks are 16 cells wide: c and the rim are in block (1, 1, 1) = 73 except r3 (x = 14): block
# (0, 1, 1) = 9. The triangle lies in block (6, 6, 6) = 438 (patch-start id 4608 + 438 = 5046).
# Offset id = 512 + 256 ox + 16 oy + oz.
HEX = {
    "c": (20, 20, 20),  # offset (4, 4, 4)  -> 1604
    "r0": (24, 20, 20),  # offset (8, 4, 4)  -> 2628
    "r1": (22, 20, 24),  # offset (6, 4, 8)  -> 2120
    "r2": (18, 20, 24),  # offset (2, 4, 8)  -> 1096
    "r3": (14, 20, 20),  # offset (14, 4, 4) -> 4164, block 9
    "r4": (18, 20, 16),  # offset (2, 4, 0)  -> 1088
    "r5": (22, 20, 16),  # offset (6, 4, 0)  -> 2112
    "t0": (100, 100, 100),  # offset (4, 4, 4) -> 1604
    "t1": (104, 100, 100),  # offset (8, 4, 4) -> 2628
    "t2": (100, 100, 104),  # offset (4, 4, 8) -> 1608
}


def hexagon_and_triangle():
    names = list(HEX)
    v = grid([HEX[k] for k in names])
    ix = {k: i for i, k in enumerate(names)}
    rim = ["r0", "r1", "r2", "r3", "r4", "r5"]
    faces = [[ix["c"], ix[rim[j]], ix[rim[(j + 1) % 6]]] for j in range(6)]
    faces.append([ix["t0"], ix["t1"], ix["t2"]])
    return v, np.array(faces)


def test_hand_worked_default_stream():
    # The hexagon centre has the most faces (6). Its link is the cycle r0 -> r1 -> ... -> r5 -> r0,
    # closed, so the rim starts at its smallest (y, z, x) vertex, r4, and returns to it. The
    # triangle's centre is its smallest (y, z, x) vertex t0, its rim t1 -> t2.
    v, f = hexagon_and_triangle()
    expected = [4608 + 73, 1604,  # patch-start(block 73), c
                1088, 2112, 2628, 2120, 1096,  # r4 r5 r0 r1 r2: all in block 73
                9, 4164,  # r3 changes to block 9
                73, 1088,  # back to r4 in block 73: the fan is closed
                5046, 1604, 2628, 1608]  # patch-start(block 438), t0, t1, t2
    t = build_tokenizer("bpt")
    assert t.encode(v, f).tolist() == expected
    dv, df = t.decode(np.array(expected))
    assert face_key_set(dv, df, oriented=True) == face_key_set(v, f, oriented=True)


def test_hand_worked_reference_compat_stream():
    # The reference first sorts the cells by (block of 32, y, x, z): r3 r4 r2 c r5 r1 r0 t0 t2 t1 get
    # indices 0..9, each face starts at its smallest index and faces are sorted by their sorted
    # indices, so face 0 is (r3, r4, c). Its vertex with the most faces is c: the first patch. c's
    # candidate pairs, sorted: (r3,r4) (r3,r2) (r4,r5) (r2,r1) (r5,r0) (r1,r0); every vertex is in
    # two, so the rim starts at the first pair's r3 and walks r4 r5 r0 r1 r2 r3; (c, r3, r4) is an
    # input face, so it is not reversed. The triangle (t0, t1, t2) is face 6: centre t0 (first of
    # equal degrees), rim t2 -> t1 from the smaller index, reversed because (t0, t2, t1) is not a
    # rotation of the input face.
    v, f = hexagon_and_triangle()
    expected = [73, 1604,  # the first patch opens with a plain block; c
                9, 4164,  # r3 (block 9): after the first centre no forced block, this one is a change
                73, 1088, 2112, 2628, 2120, 1096,  # r4 r5 r0 r1 r2 in block 73
                9, 4164,  # r3 again closes the fan
                5046, 1604,  # later patches open with a patch-start id; t0
                438, 2628,  # t1: the vertex after a patch-start centre re-emits its plain block
                1608]  # t2
    t = build_tokenizer("bpt", reference_compat=True)
    assert t.encode(v, f).tolist() == expected
    dv, df = t.decode(np.array(expected))
    assert face_key_set(dv, df, oriented=True) == face_key_set(v, f, oriented=True)
    assert t.grammar().accepts(build_object_sequence(t, v[:8], np.array(expected))[0])
    assert not build_tokenizer("bpt").grammar().accepts(build_object_sequence(t, v[:8], np.array(expected))[0])


def test_reference_compat_first_rim_vertex_rules():
    # Two triangles in one block, far apart: the first rim vertex of the first patch is a bare offset,
    # the one of the second patch re-emits the block. The grammar holds exactly that rule.
    v = grid([[20, 20, 20], [24, 20, 20], [20, 20, 24], [40, 40, 40], [44, 40, 40], [40, 40, 44]])
    t = build_tokenizer("bpt", reference_compat=True)
    tokens = t.encode(v, np.array([[0, 1, 2], [3, 4, 5]]))
    b1 = 2 * 64 + 2 * 8 + 2  # block (2, 2, 2) of the second triangle
    # each rim starts at its smaller index (the z-larger vertex) and is reversed to keep the winding
    assert tokens.tolist() == [73, 1604, 2628, 1608,  # first patch: c, then r0 (24, 20, 20) without its block
                               4608 + b1, 512 + 8 * 256 + 8 * 16 + 8, b1, 512 + 12 * 256 + 8 * 16 + 8,
                               512 + 8 * 256 + 8 * 16 + 12]
    g = t.grammar()
    corners = v[:1].repeat(8, 0)
    assert g.accepts(build_object_sequence(t, corners, tokens)[0])
    dropped = np.r_[tokens[:6], tokens[7:]]  # the second patch's first rim vertex without its block
    assert not g.accepts(build_object_sequence(t, corners, dropped)[0])
    with_block = np.r_[tokens[:2], 73, tokens[2:]]  # an explicit (unchanged) block is allowed too
    assert g.accepts(build_object_sequence(t, corners, with_block)[0])


def cone(n: int, apex, radius: float, height: float, up: bool = True):
    """An open cone: `n` faces around the apex, consistently oriented. (vertices, faces)."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    apex = np.asarray(apex, float)
    rim = apex + np.stack([radius * np.cos(a), np.full(n, -height if up else height), radius * np.sin(a)], 1)
    v = np.vstack([apex, rim])
    j = np.arange(n)
    f = np.stack([np.zeros(n, int), 1 + (j + 1) % n, 1 + j], 1) if up else np.stack(
        [np.zeros(n, int), 1 + j, 1 + (j + 1) % n], 1)
    return v, f


def test_high_valence_closed_fan_is_one_patch():
    # 200 faces around one apex, one block for the whole grid: one patch (one patch-start, no block
    # changes): the centre, 200 rim vertices and the first rim vertex again.
    n = 200
    v, f = cone(n, apex=(0.0, 0.5, 0.0), radius=0.9, height=0.3)
    t = build_tokenizer("bpt", blocks_per_axis=1)
    qv, qf = quantize_mesh(v, f, N)
    assert len(qf) == n
    tokens = t.encode(v, f)
    assert len(tokens) == 1 + (n + 2)
    assert tokens[0] == t.patch_base and tokens[1] - t.offset_base == (64 * 128 + 96) * 128 + 64
    dv, df = t.decode(tokens)
    assert face_key_set(dv, df, oriented=True) == face_key_set(dequantize(qv, N), qf, oriented=True)


def test_second_fan_around_the_same_vertex():
    # Two cones sharing their apex (an hourglass, non-manifold at the apex): the apex link is two
    # disjoint cycles, so the apex is the centre of two patches, each closed.
    n = 24
    v1, f1 = cone(n, apex=(0.0, 0.0, 0.0), radius=0.6, height=0.3, up=True)
    v2, f2 = cone(n, apex=(0.0, 0.0, 0.0), radius=0.4, height=0.3, up=False)
    v = np.vstack([v1, v2[1:]])
    f2 = np.where(f2 == 0, 0, f2 + n)
    f = np.vstack([f1, f2])
    t = build_tokenizer("bpt", blocks_per_axis=1)
    tokens = t.encode(v, f)
    opens = np.flatnonzero(tokens >= t.patch_base)
    assert len(opens) == 2 and len(tokens) == 2 * (1 + n + 2)  # all in one block: no block changes
    assert tokens[1] == tokens[opens[1] + 1]  # both patches are centred on the apex
    dv, df = t.decode(tokens)
    qv, qf = quantize_mesh(v, f, N)
    assert face_key_set(dv, df, oriented=True) == face_key_set(dequantize(qv, N), qf, oriented=True)


# --- families of meshes for the property tests --------------------------------------------------------------
def _primitive(kind: int, detail: int) -> trimesh.Trimesh:
    c = trimesh.creation
    return [lambda: c.icosphere(subdivisions=detail % 3),
            lambda: c.box(),
            lambda: c.cylinder(radius=0.5, height=1.0, sections=6 + 3 * detail),
            lambda: c.capsule(height=1.0, radius=0.4, count=[6 + detail, 6 + detail]),
            lambda: c.torus(major_radius=1.0, minor_radius=0.3, major_sections=8 + detail,
                            minor_sections=5 + detail),
            lambda: c.cone(radius=0.5, height=1.0, sections=5 + 4 * detail),
            lambda: c.annulus(r_min=0.3, r_max=0.6, height=0.4, sections=6 + detail)][kind]()


def _random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.diag(r))


def _fit_unit_cube(v: np.ndarray, rng) -> np.ndarray:
    v = v - (v.max(0) + v.min(0)) / 2
    return v / np.abs(v).max() * rng.uniform(0.3, 0.99)


@st.composite
def meshes(draw):
    """(vertices, faces, consistently_oriented): primitives with holes, several components, random
    rotations and anisotropic scales, non-manifold books and bowties, and random triangle soups."""
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    family = draw(st.sampled_from(["primitives", "soup", "book"]))
    if family == "soup":
        nv = draw(st.integers(3, 40))
        v = rng.uniform(-1, 1, size=(nv, 3)) * rng.choice([0.05, 0.3, 1.0])
        f = rng.integers(0, nv, size=(draw(st.integers(1, 80)), 3))
        return v, f, False
    if family == "book":  # pages hinged on one edge, plus a fan glued to the hinge ends (non-manifold)
        pages = draw(st.integers(3, 9))
        a = rng.uniform(0, 2 * np.pi, pages)
        v = np.vstack([[0, -0.5, 0], [0, 0.5, 0], np.stack([np.cos(a), np.zeros(pages), np.sin(a)], 1) * 0.7])
        f = np.array([[0, 1, 2 + i] for i in range(pages)] + [[0, 2 + i, 2 + (i + 1) % pages] for i in range(pages)])
        return _fit_unit_cube(v @ _random_rotation(rng).T, rng), f, False
    offset = 0
    vs, fs = [], []
    for _ in range(draw(st.integers(1, 3))):
        m = _primitive(draw(st.integers(0, 6)), draw(st.integers(0, 3)))
        v = m.vertices * rng.uniform(0.3, 2.0, 3)  # anisotropic scale
        v = v @ _random_rotation(rng).T + rng.uniform(-2, 2, 3)
        f = m.faces
        if draw(st.booleans()):  # random holes
            f = f[rng.random(len(f)) > draw(st.floats(0.0, 0.6))]
        vs.append(v)
        fs.append(f + offset)
        offset += len(v)
    v = _fit_unit_cube(np.vstack(vs), rng)
    f = np.vstack(fs) if sum(len(x) for x in fs) else np.zeros((0, 3), int)
    flip = draw(st.booleans()) and len(f) > 0
    if flip:  # flip some faces: still encodable, no longer consistently oriented
        sel = rng.random(len(f)) < 0.3
        f = f.copy()
        f[sel] = f[sel][:, ::-1]
    return v, f, not flip


def _check_round_trip(tok, v, f):
    tokens = tok.encode(v, f)
    qv, qf = tok.consumed_mesh(v, f)  # default: quantize_mesh; compat: the reference's preparation
    dv, df = tok.decode(tokens)
    want = dequantize(qv, tok.resolution)
    assert face_key_set(dv, df) == face_key_set(want, qf)
    assert len(df) == len(qf)  # every face exactly once (compat: duplicate faces too)
    assert len(dv) == len(qv)  # no stray vertices
    return tokens, face_key_set(dv, df, oriented=True) == face_key_set(want, qf, oriented=True)


@pytest.mark.parametrize("compat", MODES, ids=["default", "compat"])
@settings(max_examples=60, deadline=None)
@given(mesh=meshes())
def test_round_trip_exact_face_sets(compat, mesh):
    tok = build_tokenizer("bpt", reference_compat=compat)
    v, f, consistent = mesh
    tokens, same_orientation = _check_round_trip(tok, v, f)
    # default: every face is emitted as a rotation of its input, so orientation survives on any
    # input. Compat, like the reference, enforces only the first face of each rim (a chain through
    # non-manifold or inconsistently wound faces may flip the others): see the icosphere test
    assert same_orientation or compat
    seq, _ = build_object_sequence(tok, np.clip(v[:1].repeat(8, 0), -1, 1), tokens)
    assert tok.grammar().accepts(seq)


@pytest.mark.parametrize("compat", MODES, ids=["default", "compat"])
@settings(max_examples=15, deadline=None)
@given(blocks=st.sampled_from([1, 2, 4, 8, 16]), seed=st.integers(0, 2 ** 16))
def test_round_trip_other_block_layouts(compat, blocks, seed):
    tok = build_tokenizer("bpt", resolution=64 if blocks < 16 else 256, blocks_per_axis=blocks,
                          reference_compat=compat)
    rng = np.random.default_rng(seed)
    m = trimesh.creation.icosphere(subdivisions=2)
    v = m.vertices @ _random_rotation(rng).T * rng.uniform(0.4, 0.99, 3)
    tokens, same_orientation = _check_round_trip(tok, v, m.faces)
    assert same_orientation
    assert tok.grammar().accepts(build_object_sequence(tok, v[:8], tokens)[0])


def test_icosphere_ratio_and_orientation():
    m = trimesh.creation.icosphere(subdivisions=4)  # closed, 5,120 faces
    for compat, bound in [(False, 0.24), (True, 0.25)]:
        tok = build_tokenizer("bpt", reference_compat=compat)
        tokens, same_orientation = _check_round_trip(tok, m.vertices * 0.95, m.faces)
        assert same_orientation
        assert len(tokens) / (9 * 5120) <= bound


def test_empty_and_bad_input(tok):
    assert tok.encode(np.zeros((3, 3)), np.array([[0, 1, 2]])).size == 0  # degenerate after merging
    dv, df = tok.decode(np.zeros(0, np.int64))
    assert dv.shape == (0, 3) and df.shape == (0, 3)
    assert tok.grammar().accepts(build_object_sequence(tok, np.zeros((8, 3)), np.zeros(0, np.int64))[0])
    with pytest.raises(ValueError, match="NaN or infinite"):
        tok.encode(np.array([[0, 0, 0], [np.nan, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]]))
    with pytest.raises(ValueError, match="out of range"):
        tok.encode(np.zeros((3, 3)), np.array([[0, 1, 3]]))
    with pytest.raises(ValueError, match="triangles"):
        tok.encode(np.zeros((4, 3)), np.array([[0, 1, 2, 3]]))
    with pytest.raises(ValueError, match=r"\(8, 3\)"):
        tok.encode_pose(np.zeros((7, 3)))


# --- pose ---------------------------------------------------------------------------------------------------
@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2 ** 16))
def test_pose_round_trip(seed):
    tok = build_tokenizer("bpt")
    corners = np.random.default_rng(seed).uniform(-1, 1, (8, 3))
    tokens = tok.encode_pose(corners)
    assert tokens.shape == (16,)
    assert all(tokens[i] in set(ids.tolist()) for i, ids in enumerate(tok.pose_token_sets()))
    from pixarmesh.geometry.quantize import quantize

    assert np.array_equal(tok.decode_pose(tokens), dequantize(quantize(corners, N), N))
    parsed = parse_object_sequence(tok, build_object_sequence(tok, corners, np.zeros(0, np.int64))[0])
    assert parsed.complete and np.array_equal(parsed.corners, tok.decode_pose(tokens))


def test_pose_hand_worked_and_malformed():
    tok = build_tokenizer("bpt")
    corners = np.tile(grid([[20, 20, 20]]), (8, 1))  # block 73, offset 1604 (see HEX)
    assert tok.encode_pose(corners).tolist() == [73, 1604] * 8
    good = tok.encode_pose(corners)
    assert tok.decode_pose(good[:15]) is None
    assert tok.decode_pose(np.r_[good[1], good[0], good[2:]]) is None  # offset where a block belongs
    assert tok.decode_pose(np.r_[good[:-1], tok.eos_id]) is None


# --- robust decoding ------------------------------------------------------------------------------------------
def _check_decoded(tok, dv, df):
    assert dv.ndim == 2 and dv.shape[1] == 3 and np.isfinite(dv).all() and (np.abs(dv) <= 1).all()
    assert df.ndim == 2 and df.shape[1] == 3 and df.dtype == np.int64
    if len(df):
        assert df.min() >= 0 and df.max() < len(dv)
        assert ((df[:, 0] != df[:, 1]) & (df[:, 1] != df[:, 2]) & (df[:, 0] != df[:, 2])).all()
    assert np.array_equal(np.unique(df), np.arange(len(dv)))  # no unreferenced vertices


def test_fuzzed_streams_decode(tok):
    rng = np.random.default_rng(0)
    m = trimesh.creation.icosphere(subdivisions=1)
    valid = tok.encode(m.vertices * 0.9, m.faces)
    for i in range(10_000):  # per mode
        kind = i % 5
        if kind == 0:  # anything in the vocabulary
            t = rng.integers(0, tok.vocab_size, rng.integers(0, 300))
        elif kind == 1:  # wild integers, negative and huge
            t = rng.integers(-2 ** 62, 2 ** 62, rng.integers(0, 50))
        elif kind == 2:  # a valid stream with random substitutions
            t = valid.copy()
            at = rng.integers(0, len(t), rng.integers(1, 10))
            t[at] = rng.integers(-5, tok.vocab_size + 5, len(at))
        elif kind == 3:  # a valid stream, cut and spliced
            a, b = sorted(rng.integers(0, len(valid), 2))
            t = np.r_[valid[b:], valid[:a], rng.integers(0, tok.vocab_size, 3)]
        else:  # mostly blocks and patch-starts, few offsets
            pool = np.r_[np.arange(tok.n_block_ids), np.arange(tok.patch_base, tok.vocab_size),
                         rng.integers(tok.offset_base, tok.patch_base, 50)]
            t = rng.choice(pool, rng.integers(0, 100))
        _check_decoded(tok, *tok.decode(t))
    for odd in ([], [2 ** 70, -(2 ** 70), 5], np.array([2 ** 63, 2 ** 64 - 1], np.uint64), np.zeros((3, 4), int),
                [1.0, 600.0, 600.0, 700.0], np.array([True, False]), [[1, 2], [3]], [None, "x", 1e300],
                np.array([np.nan, np.inf, 600.0])):
        _check_decoded(tok, *tok.decode(odd))


# --- grammar --------------------------------------------------------------------------------------------------
def _reference_valid(tok, mesh_tokens) -> bool:
    """The mesh stream rules, written out directly: patches of >= 3 vertices, a block is followed by
    an offset, default patches open with a patch-start; compat opens the first patch with a plain
    block and gives the first rim vertex of every later patch a block."""
    n_in, after_block, first, patch = 0, False, True, 0
    for t in mesh_tokens:
        is_block = 0 <= t < tok.n_block_ids
        is_offset = tok.offset_base <= t < tok.patch_base
        is_start = tok.patch_base <= t < tok.eos_id
        if not (is_block or is_offset or is_start):
            return False
        if after_block and not is_offset:
            return False
        if first:
            if is_start != (not tok.reference_compat) or is_offset:
                return False
            first, n_in, after_block = False, 0, True
            continue
        if is_start:
            if n_in < 3:
                return False
            n_in, after_block, patch = 0, True, patch + 1
        elif is_block:
            after_block = True
        else:
            if tok.reference_compat and patch > 0 and n_in == 1 and not after_block:
                return False
            n_in, after_block = n_in + 1, False
    return first or (n_in >= 3 and not after_block)


def test_grammar_matches_reference_rules_on_mutations(tok):
    rng = np.random.default_rng(1)
    g = tok.grammar()
    m = trimesh.creation.cylinder(radius=0.5, height=0.8, sections=12)
    corners = rng.uniform(-1, 1, (8, 3))
    mesh = tok.encode(m.vertices, m.faces)
    seq = build_object_sequence(tok, corners, mesh)[0]
    assert g.accepts(seq) and _reference_valid(tok, mesh.tolist())
    pools = [np.arange(tok.n_block_ids), np.arange(tok.offset_base, tok.patch_base),
             np.arange(tok.patch_base, tok.eos_id), np.arange(tok.eos_id, tok.vocab_size)]
    rejected = 0
    for _ in range(400):
        t = mesh.copy()
        op = rng.integers(3)
        at = int(rng.integers(0, len(t)))
        new = int(rng.choice(pools[rng.integers(4)]))
        if op == 0:
            t[at] = new
        elif op == 1:
            t = np.insert(t, at, new)
        else:
            t = np.delete(t, at)
        want = _reference_valid(tok, t.tolist())
        assert g.accepts(build_object_sequence(tok, corners, t)[0]) == want
        rejected += not want
    assert rejected > 100  # many mutations break the stream, and the grammar says so
    # hand-picked rejections
    bad = [np.r_[mesh[:2], tok.patch_base, mesh[2:]],  # a patch with one vertex
           np.r_[mesh, 3],  # a block before EOS
           np.r_[mesh[:-1], 3, 4, mesh[-1]],  # two blocks in a row
           mesh[1:]]  # the stream starts with an offset
    for t in bad:
        assert not g.accepts(build_object_sequence(tok, corners, t)[0])
    assert not g.accepts(seq[:-1])  # no EOS
    assert not g.accepts(np.r_[seq[:5], seq[6:]])  # pose one token short


def _reference_faces(tok, mesh_tokens):
    """Fan faces of each patch from an independent parse: (faces as coordinate triples, expected
    count = sum over patches of (vertices - 2) minus faces with a repeated vertex)."""
    patches, block = [], None
    for t in mesh_tokens:
        if tok.patch_base <= t < tok.eos_id:
            block = t - tok.patch_base
            patches.append([])
        elif 0 <= t < tok.n_block_ids:
            if not patches:
                patches.append([])
            block = t
        else:
            q = tok._join(np.array(block), np.array(t - tok.offset_base))
            patches[-1].append(tuple(dequantize(q, tok.resolution).tolist()))
    faces, expected = set(), 0
    for p in patches:
        assert len(p) >= 3  # the grammar guarantees complete patches
        expected += len(p) - 2
        for j in range(1, len(p) - 1):
            tri = (p[0], p[j], p[j + 1])
            if len(set(tri)) < 3:
                expected -= 1
            else:
                faces.add(tuple(sorted(tri)))
    return faces, expected


def test_grammar_constrained_sampling_gives_decodable_meshes(tok):
    rng = np.random.default_rng(2)
    g = tok.grammar()
    n_faces_total = 0
    for _ in range(60):
        s, seq = g.start, []
        while True:
            allowed = np.flatnonzero(g.mask(s))
            if tok.eos_id in allowed and (len(seq) > 120 or rng.random() < 0.08):
                t = tok.eos_id
            elif len(seq) > 17 and rng.random() < 0.5:  # keep vertices local: prefer offsets
                offsets = allowed[(allowed >= tok.offset_base) & (allowed < tok.patch_base)]
                t = int(rng.choice(offsets if len(offsets) else allowed))
            else:
                t = int(rng.choice(allowed))
            seq.append(t)
            s = int(g.step(s, t))
            assert s != 0
            if t == tok.eos_id:
                break
        assert g.accepts(seq)
        parsed = parse_object_sequence(tok, np.array(seq))
        assert parsed.complete and parsed.corners is not None
        dv, df = tok.decode(parsed.mesh_tokens)
        _check_decoded(tok, dv, df)
        faces, expected = _reference_faces(tok, parsed.mesh_tokens.tolist())
        assert len(df) == expected
        assert face_key_set(dv, df) == faces
        n_faces_total += len(df)
    assert n_faces_total > 100
