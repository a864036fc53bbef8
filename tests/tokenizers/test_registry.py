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
