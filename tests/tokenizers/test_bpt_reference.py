"""BPT `reference_compat`: token-exact against BPT's own serializer, and its mesh preparation.

The expected values are the reference's recorded runs (tests/fixtures/bpt_reference.npz, extracted
from ../shared/reference/tokenizer-fixtures by tests/fixtures/extract_bpt_reference.py): its tokens,
the arrays its serializer consumed, and the input PLYs of the meshes of at most 1,000 faces + cow_4000.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import trimesh

from pixarmesh.geometry.quantize import dequantize, quantize, quantize_nearest
from pixarmesh.tokenizers import build_tokenizer
from pixarmesh.tokenizers._bpt_patches import reference_patches
from pixarmesh.tokenizers.bpt_reference import reference_normalize, reference_pipeline, reference_prepare

FIXTURE = np.load(Path(__file__).parents[1] / "fixtures" / "bpt_reference.npz")
NAMES = sorted({k.split(".")[0] for k in FIXTURE.files})
WITH_PLY = [n for n in NAMES if f"{n}.ply_vertices" in FIXTURE.files]
N = 128


@pytest.fixture(scope="module")
def tok():
    return build_tokenizer("bpt", reference_compat=True)


def consumed(name: str) -> tuple[np.ndarray, np.ndarray]:
    """(grid vertices (V, 3) int64, faces (F, 3) int64) the reference's serializer consumed."""
    return FIXTURE[f"{name}.vertices"].astype(np.int64), FIXTURE[f"{name}.faces"].astype(np.int64)


def oriented_faces(grid: np.ndarray, faces: np.ndarray) -> Counter:
    """Multiset of faces as cell-code triples rotated to start at the smallest code (winding kept)."""
    code = (grid[:, 0] * N + grid[:, 1]) * N + grid[:, 2]
    tri = code[faces]
    first = np.argmin(tri, axis=1)[:, None]
    return Counter(map(tuple, np.take_along_axis(tri, (first + np.arange(3)) % 3, axis=1).tolist()))


def test_fixture_holds_every_recorded_mesh():
    assert len(NAMES) == 37 and len(WITH_PLY) == 31
    assert sum(len(FIXTURE[f"{n}.faces"]) for n in NAMES) == 24_553  # consumed faces, 4 to 5,120 per mesh


@pytest.mark.parametrize("name", NAMES)
def test_every_token_from_what_the_reference_consumed(tok, name):
    grid, faces = consumed(name)
    tokens = tok.encode(dequantize(grid, N), faces)
    assert np.array_equal(tokens, FIXTURE[f"{name}.tokens"].astype(np.int64))


@pytest.mark.parametrize("name", NAMES)
def test_decoding_the_reference_stream(tok, name):
    # unoriented: exactly the consumed faces; oriented: the same faces flipped as in the reference's
    # own decode (only the first face of each rim has its winding enforced)
    grid, faces = consumed(name)
    dv, df = tok.decode(FIXTURE[f"{name}.tokens"])
    dgrid = quantize_nearest(dv, N)
    assert np.array_equal(dequantize(dgrid, N), dv)
    want, got = oriented_faces(grid, faces), oriented_faces(dgrid, df)
    unoriented = Counter(tuple(sorted(t)) for t in want.elements())
    assert Counter(tuple(sorted(t)) for t in got.elements()) == unoriented
    assert sum((want - got).values()) == int(FIXTURE[f"{name}.flipped"])


@pytest.mark.parametrize("name", NAMES)
def test_preparing_a_prepared_mesh_changes_nothing(name):
    grid, faces = consumed(name)
    qv, qf = reference_prepare(dequantize(grid, N), faces, N)
    assert np.array_equal(qv, grid) and np.array_equal(qf, faces)


@pytest.mark.parametrize("name", WITH_PLY)
def test_pipeline_from_the_input_mesh(tok, name):
    v = FIXTURE[f"{name}.ply_vertices"]
    f = FIXTURE[f"{name}.ply_faces"].astype(np.int64)
    grid, faces = consumed(name)
    qv, qf = reference_pipeline(v, f)
    assert np.array_equal(qv, grid) and np.array_equal(qf, faces)
    # the normalized mesh through the tokenizer: the reference's tokens end to end
    assert np.array_equal(tok.encode(reference_normalize(v), f), FIXTURE[f"{name}.tokens"].astype(np.int64))


def test_normalization_hand_worked():
    v = np.array([[0.0, 0.0, 0.0], [4.0, 1.0, 2.0], [2.0, -1.0, 0.5]])
    # centre (2, 0, 1), extents (4, 2, 2): v' = 1.9 (v - c) / (4 + 1e-6)
    out = reference_normalize(v)
    assert np.allclose(out, 1.9 * (v - [2.0, 0.0, 1.0]) / 4.000001, rtol=0, atol=1e-15)
    assert out[:, 0].max() == pytest.approx(0.95 * 4 / 4.000001, abs=1e-15) and out[:, 0].max() < 0.95
    with pytest.raises(ValueError, match=r"\(V, 3\)"):
        reference_normalize(np.zeros((0, 3)))


def test_nearest_quantization_rounds_half_to_even():
    # (x + 1) / 2 * 128 - 0.5 = 63.5 at x = 0: ties go to the even bin 64; at 64.5 to 64 as well
    x = np.array([0.0, 65 / 64 - 1, 66 / 64 - 1, -1.0, 1.0, -2.0, 2.0])
    assert quantize_nearest(x, N).tolist() == [64, 64, 66, 0, 127, 0, 127]
    assert quantize(x, N).tolist() == [64, 65, 66, 0, 127, 0, 127]  # floor differs on the odd edge
    q = np.arange(N)
    assert np.array_equal(quantize_nearest(dequantize(q, N), N), q)
    with pytest.raises(ValueError, match="NaN or infinite"):
        quantize_nearest(np.array([np.nan]), N)


def test_prepare_hand_worked():
    # cells (x, y, z): A (40, 0, 0) has block (0 * 16 + 1 * 4 + 0) = 4, B (0, 33, 0) block 16, C (0, 0, 0)
    # block 0, D = C again (merged); sorted by (block, y, x, z): C A B. The face [D, C, A] is
    # degenerate after the merge and dropped; duplicates are kept and faces sorted stably.
    cells = np.array([[40, 0, 0], [0, 33, 0], [0, 0, 0], [0, 0, 0]])
    faces = np.array([[1, 0, 2], [3, 2, 0], [0, 1, 2], [2, 1, 0]])
    qv, qf = reference_prepare(dequantize(cells, N), faces, N)
    assert qv.tolist() == [[0, 0, 0], [40, 0, 0], [0, 33, 0]]
    # B A C -> [2, 1, 0] -> rotated [0, 2, 1]; A B C -> [1, 2, 0] -> [0, 1, 2]; C B A -> [0, 2, 1]:
    # one triangle three times (sort key (0, 1, 2)), in input order
    assert qf.tolist() == [[0, 2, 1], [0, 1, 2], [0, 2, 1]]
    empty_v, empty_f = reference_prepare(np.zeros((3, 3)), np.array([[0, 1, 2]]), N)
    assert empty_v.shape == (0, 3) and empty_f.shape == (0, 3)


def _rules_written_out(faces: list[tuple[int, int, int]], n_verts: int):
    """BPT's patch rules (tokenizer-fixtures README, "Patch construction") step by step, in plain Python."""
    orient = {}
    for a, b, c in faces:  # every face writes its 6 vertex orders; later faces overwrite
        orient.update({k: True for k in [(a, b, c), (b, c, a), (c, a, b)]})
        orient.update({k: False for k in [(c, b, a), (b, a, c), (a, c, b)]})
    deg = Counter(x for f in faces for x in f)
    visited = [False] * len(faces)
    seq, starts = [], []
    while not all(visited):
        face = faces[visited.index(False)]
        c = max(face, key=lambda x: (deg[x], -face.index(x)))  # the first of the highest degrees
        cand = sorted([*sorted(x for x in faces[g] if x != c), g]
                      for g in range(len(faces)) if not visited[g] and c in faces[g])
        once = [x for x, k in Counter(x for u, v, _ in cand for x in (u, v)).items() if k == 1]
        rim, used = [min(once) if once else cand[0][0]], []
        while len(rim) <= len(cand):
            step = next(((u, v, g) for u, v, g in cand if g not in used and rim[-1] in (u, v)), None)
            if step is None:
                break
            used.append(step[2])
            rim.append(step[1] if step[0] == rim[-1] else step[0])
        if not orient[(c, rim[0], rim[1])]:
            rim = rim[::-1]
        for g in used:
            visited[g] = True
            deg.subtract(faces[g])
        starts.append(len(seq))
        seq += [c, *rim]
    return seq, starts


def test_patch_order_equals_the_rules_on_duplicates_and_flips():
    # beyond the fixtures: duplicate faces in either winding (the orientation dict's last writer
    # decides), flipped faces, holes and random soups
    rng = np.random.default_rng(0)
    sphere = trimesh.creation.icosphere(subdivisions=1)
    for i in range(200):
        if i % 4 == 0:
            n_verts = int(rng.integers(3, 15))
            f = rng.integers(0, n_verts, (int(rng.integers(1, 40)), 3))
        else:
            n_verts = len(sphere.vertices)
            f = sphere.faces[rng.random(len(sphere.faces)) > 0.3]
            if i % 4 >= 2:
                dup = f[rng.integers(0, len(f), 5)]
                f = np.vstack([f, dup[:, ::-1] if i % 4 == 3 else dup])
                rng.shuffle(f)
            flip = rng.random(len(f)) < 0.2
            f[flip] = f[flip][:, ::-1]
        f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
        if len(f):
            seq, starts = reference_patches(f.astype(np.int64), n_verts)
            assert (seq.tolist(), starts.tolist()) == _rules_written_out([tuple(x) for x in f.tolist()], n_verts)
