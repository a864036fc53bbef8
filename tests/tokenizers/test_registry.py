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
