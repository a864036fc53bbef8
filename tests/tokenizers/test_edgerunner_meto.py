"""EdgeRunner `order: meto`: the reference tokenizer's streams token for token, and the setting itself.

`tests/fixtures/edgerunner_meto.npz` holds what EdgeRunner's own `meto` consumed and produced on 37
meshes (with the pipeline's `clean_mesh`) and on 10 raw ones (without it); see
`tests/fixtures/edgerunner_meto.md`. The vertices are given at their bin centres, as the tokenizer's
float input.
"""

from __future__ import annotations

import typing
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pixarmesh.geometry.mesh import face_key_set
from pixarmesh.geometry.quantize import dequantize
from pixarmesh.tokenizers import build_tokenizer, has_default_settings
from pixarmesh.tokenizers._edgerunner_meto import meto_tokens
from pixarmesh.tokenizers.edgerunner import EdgeRunnerTokenizer

REPO = Path(__file__).resolve().parents[2]
TOK = build_tokenizer("edgerunner", order="meto")


def _fixture() -> dict[str, dict[str, np.ndarray]]:
    """{mesh name: {vertices, faces, tokens, face_order}}; raw (no-clean) meshes are named `noclean:NAME`."""
    out: dict[str, dict[str, np.ndarray]] = {}
    with np.load(REPO / "tests" / "fixtures" / "edgerunner_meto.npz") as z:
        for key in z.files:
            name, field = key.rsplit("/", 1)
            kind = np.float64 if field == "input_vertices" else np.int64
            out.setdefault(name, {})[field] = z[key].astype(kind)
    return out


MESHES = _fixture()
CLEAN = sorted(k for k in MESHES if not k.startswith("noclean:"))
RAW = sorted(k for k in MESHES if k.startswith("noclean:"))


def test_fixture_holds_every_reference_mesh():
    assert len(CLEAN) == 37 and len(RAW) == 10
    assert sum(len(MESHES[k]["faces"]) for k in CLEAN) == 24594


@pytest.mark.parametrize("name", CLEAN + RAW)
def test_every_token_of_the_reference_stream_is_reproduced(name):
    m = MESHES[name]
    tokens = TOK.encode(dequantize(m["vertices"], 512), m["faces"])
    ref = m["tokens"]
    mismatch = np.flatnonzero(tokens[:len(ref)] != ref[:len(tokens)])
    assert len(tokens) == len(ref) and mismatch.size == 0, (
        f"{name}: {len(tokens)} tokens against {len(ref)}, first difference at {mismatch[:1]}")


def test_float32_quantizer():
    from pixarmesh.geometry.quantize import quantize, quantize_float32

    x = -1.4542680739874819e-16  # a vertex of cone_8: meto consumed bin 256 (1 + x is 1.0 in float32)
    assert (quantize_float32(np.array([x]), 512)[0], quantize(np.array([x]), 512)[0]) == (256, 255)
    for n in (7, 512):
        bins = np.arange(n)
        assert np.array_equal(quantize_float32(dequantize(bins, n), n), bins)
    assert quantize_float32(np.array([-1.0, 1.0, 1.5, -2.0]), 512).tolist() == [0, 511, 511, 0]
    with pytest.raises(ValueError, match="NaN or infinite"):
        quantize_float32(np.array([np.nan]), 512)


def test_float_input_is_quantized_as_meto_does():
    """On these meshes float32 rounding moves some normalized coordinates across a bin edge, so a
    float64 floor gives other bins; the encoder uses meto's rule and gets the reference's stream."""
    from pixarmesh.geometry.quantize import quantize

    names = [k for k in CLEAN if "input_vertices" in MESHES[k]]
    assert len(names) == 6
    for name in names:
        m = MESHES[name]
        assert not np.array_equal(quantize(m["input_vertices"], 512), m["vertices"])
        assert np.array_equal(TOK.encode(m["input_vertices"], m["faces"]), m["tokens"]), name


@pytest.mark.parametrize("name", CLEAN + RAW)
def test_faces_are_visited_in_the_reference_order(name):
    m = MESHES[name]
    _, order, kinds = meto_tokens(m["vertices"], m["faces"], 6, 3, 4, 5)
    assert np.array_equal(order, m["face_order"])
    assert len(m["tokens"]) == 4 * len(order) + 6 * int((kinds == 2).sum())  # one BOM per branch end


@pytest.mark.parametrize("name", [k for k in CLEAN if len(MESHES[k]["faces"]) <= 1500])
def test_decoding_a_reference_stream_gives_the_consumed_triangles(name):
    m = MESHES[name]
    v, f = TOK.decode(m["tokens"])
    assert face_key_set(v, f) == face_key_set(dequantize(m["vertices"], 512), m["faces"])


def test_faces_with_equal_centres_come_in_libstdcxx_order():
    """200 separate triangles around one centre: meto's face sort sees 200 equal keys, and g++'s
    `std::sort` (its recorded permutation of 200 equal keys) decides the order, not input order. Each
    lone triangle is a sub-mesh from its gate, slot 2 (borders sort in descending slot order):
    `BOM tri[2] tri[0] tri[1]`."""
    import json

    cases = json.loads((REPO / "tests" / "fixtures" / "stl_sort_gcc12.json").read_text())["cases"]
    gcc = next(c["sort"] for c in cases if len(c["keys"]) == 200 and set(c["keys"]) == {0})
    rng = np.random.default_rng(3)
    a, b = rng.integers(-40, 41, (2, 200, 3))
    grid = (256 + np.stack([a, b, -a - b], axis=1)).reshape(-1, 3)  # (600, 3): every centre is 256
    faces = np.arange(600).reshape(200, 3)  # no shared vertex index: 200 components
    tokens = TOK.encode(dequantize(grid, 512), faces)
    expected = np.concatenate([np.r_[5, 6 + grid[faces[f, [2, 0, 1]]].reshape(-1)] for f in gcc])
    assert gcc != list(range(200)) and np.array_equal(tokens, expected)


def test_meto_object_sequences_are_in_the_grammar():
    from pixarmesh.tokenizers.sequence import build_object_sequence

    corners = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    for name in CLEAN:
        seq, _ = build_object_sequence(TOK, corners, MESHES[name]["tokens"])
        assert TOK.grammar().accepts(seq), name


def test_split_vertices_stay_apart():
    """`clean_mesh` splits non-manifold vertices in place: two indices share a cell, and meto keeps
    them apart (the compact order, which merges cells, gives another stream)."""
    m = MESHES["furniture_12_shelf"]
    assert len(np.unique(m["vertices"], axis=0)) < len(m["vertices"])
    v = dequantize(m["vertices"], 512)
    assert np.array_equal(TOK.encode(v, m["faces"]), m["tokens"])
    assert not np.array_equal(build_tokenizer("edgerunner").encode(v, m["faces"]), m["tokens"])


@st.composite
def _soups(draw):
    """Small random triangle soups: non-manifold edges, mixed windings, repeated vertices."""
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    nv = draw(st.integers(3, 9))
    return rng.integers(0, 512, (nv, 3)), rng.integers(0, nv, (draw(st.integers(1, 16)), 3))


@settings(max_examples=200, deadline=None)
@given(_soups())
def test_any_soup_is_walked_to_the_end(soup):
    """Every face is entered (a face repeating a vertex possibly twice, as meto does), the stream has
    meto's length 4 * entries + 6 * sub-meshes, and the decoder gives back every proper triangle."""
    grid, faces = soup
    tokens, order, _ = meto_tokens(grid, faces, 6, 3, 4, 5)
    assert set(order.tolist()) == set(range(len(faces)))
    proper = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    assert len(order) == len(faces) or not proper.all()
    assert len(tokens) == 4 * len(order) + 6 * int((tokens == 5).sum())
    v, f = TOK.decode(tokens)
    cells = dequantize(grid, 512)
    keys = face_key_set(cells, faces[proper])
    assert face_key_set(v, f) == {k for k in keys if len(set(k)) == 3}  # cells shared by two indices drop out


def test_the_setting():
    assert TOK.settings() == {"resolution": 512, "order": "meto"}
    assert not has_default_settings(TOK)
    assert build_tokenizer("edgerunner").order == "compact"
    with pytest.raises(ValueError, match="order must be one of compact, meto, got 'edgebreaker'"):
        build_tokenizer("edgerunner", order="edgebreaker")
    assert TOK.encode(np.zeros((0, 3)), np.zeros((0, 3), np.int64)).size == 0
    with pytest.raises(ValueError, match="out of range"):
        TOK.encode(np.zeros((3, 3)), np.array([[0, 1, 3]]))


def test_config_order_reaches_the_tokenizer_and_the_paper_configs_use_meto():
    from pixarmesh.config import ConfigError, config_from_dict, load_config
    from pixarmesh.schema import Config, TokenizerConfig
    from pixarmesh.tokenizers import tokenizer_from_config

    assert TokenizerConfig().options() == {"resolution": 512, "order": "compact"}
    order_type = typing.get_type_hints(TokenizerConfig)["order"]
    assert typing.get_args(typing.get_args(order_type)[0]) == EdgeRunnerTokenizer.orders
    assert tokenizer_from_config(TokenizerConfig(order="meto")).order == "meto"
    assert "order" not in TokenizerConfig(name="bpt").options()
    with pytest.raises(ConfigError, match="order"):
        config_from_dict(Config, {"tokenizer": {"order": "edgebreaker"}})
    for stage in ("stage1", "stage2"):
        assert load_config(REPO / "configs" / "front3d" / "edgerunner" / f"{stage}.yaml").tokenizer.order == "meto"
