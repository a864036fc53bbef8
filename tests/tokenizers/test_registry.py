"""The tokenizer registry: building by name and telling default-settings tokenizers apart."""

from __future__ import annotations

import pytest

from pixarmesh.tokenizers import build_tokenizer, has_default_settings
from tests.models.model_helpers import SoupTokenizer


def test_settings_rebuild_the_tokenizer_and_defaults_are_recognized():
    for name, options in (("edgerunner", {"resolution": 64}), ("bpt", {"resolution": 64, "blocks_per_axis": 4})):
        default, other = build_tokenizer(name), build_tokenizer(name, **options)
        assert has_default_settings(default) and not has_default_settings(other)
        rebuilt = build_tokenizer(name, **other.settings())
        assert rebuilt.settings() == other.settings() and rebuilt.vocab_size == other.vocab_size
    assert not has_default_settings(build_tokenizer("bpt", reference_compat=True))
    assert not has_default_settings(SoupTokenizer())  # not a registered tokenizer
    with pytest.raises(ValueError, match="unknown tokenizer 'meshgpt'"):
        build_tokenizer("meshgpt")


def test_a_config_that_only_names_the_tokenizer_gets_that_tokenizers_defaults():
    """`tokenizer.name: bpt` alone is BPT at 128 x 8 blocks (5,124 ids), not EdgeRunner's 512 with 8 blocks (263k ids)."""
    from pixarmesh.schema import TokenizerConfig
    from pixarmesh.tokenizers import tokenizer_from_config

    bpt = tokenizer_from_config(TokenizerConfig(name="bpt"))
    assert (bpt.resolution, bpt.vocab_size) == (128, 5124) and has_default_settings(bpt)
    edgerunner = tokenizer_from_config(TokenizerConfig())
    assert (edgerunner.resolution, edgerunner.vocab_size) == (512, 519) and has_default_settings(edgerunner)
    set_both = tokenizer_from_config(TokenizerConfig(name="bpt", resolution=512, blocks_per_axis=16))
    assert set_both.vocab_size == 40960 + 4  # the paper's 40,960 layout plus the special ids
    assert tokenizer_from_config(TokenizerConfig(resolution=64, blocks_per_axis=8)).vocab_size == 64 + 7  # BPT-only field ignored
    with pytest.raises(ValueError, match="not divisible"):
        TokenizerConfig(name="bpt", resolution=100, blocks_per_axis=8).validate()


def test_the_schemas_tokenizer_defaults_are_the_tokenizer_classes_own():
    import inspect

    from pixarmesh.config import config_from_dict, dump_config
    from pixarmesh.schema import TOKENIZER_DEFAULTS, Config, TokenizerConfig

    for name, defaults in TOKENIZER_DEFAULTS.items():
        params = inspect.signature(type(build_tokenizer(name)).__init__).parameters
        assert defaults == {k: params[k].default for k in defaults}
    # a loaded config records the values it ran with, so a saved run names its vocabulary
    cfg = config_from_dict(Config, {"tokenizer": {"name": "bpt"}})
    assert (cfg.tokenizer.resolution, cfg.tokenizer.blocks_per_axis) == (128, 8)
    assert "resolution: 128" in dump_config(cfg)
    with pytest.raises(Exception, match="not divisible"):  # checked on the filled-in values at load time
        config_from_dict(Config, {"tokenizer": {"name": "bpt", "resolution": 100}})
    assert TokenizerConfig(name="bpt").options() == {"resolution": 128, "blocks_per_axis": 8, "reference_compat": False}
    assert Config().tokenizer.resolution == 512


def _tetrahedron(scale=0.5):
    import numpy as np

    v = scale * np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], np.float64)
    return v, np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]], np.int64)


@pytest.mark.parametrize("name", ["edgerunner", "bpt"])
def test_encode_refuses_vertices_outside_the_unit_cube(name):
    tok = build_tokenizer(name)
    v, f = _tetrahedron(0.5)
    assert len(tok.encode(v, f)) > 0
    assert len(tok.encode(v * 2.0, f)) > 0  # exactly +-1: inside
    with pytest.raises(ValueError, match=r"4 vertices lie outside \[-1, 1\] \(max \|coordinate\| 1\.5\)"):
        tok.encode(v * 3.0, f)  # clamping would flatten the tetrahedron onto the cube's faces


@pytest.mark.parametrize("name", ["edgerunner", "bpt"])
def test_decode_skips_non_integer_ids_and_reads_integral_floats_alike(name):
    import numpy as np

    tok = build_tokenizer(name)
    tokens = tok.encode(*_tetrahedron(0.5))
    v_int, f_int = tok.decode(tokens)
    v_float, f_float = tok.decode(tokens.astype(np.float64))  # 3.0 is id 3
    assert np.array_equal(v_int, v_float) and np.array_equal(f_int, f_float)
    for bad in (0.3, float("nan"), "x"):
        spoiled = [*tokens.tolist()[:-1], tokens[-1] + bad] if isinstance(bad, float) else [*tokens.tolist()[:-1], bad]
        as_array = tok.decode(np.asarray(spoiled, dtype=object))
        as_list = tok.decode(spoiled)
        without_last = tok.decode(tokens[:-1])  # the non-integer id is skipped as an invalid id, not truncated
        for got in (as_array, as_list):
            assert np.array_equal(got[0], without_last[0]) and np.array_equal(got[1], without_last[1])
