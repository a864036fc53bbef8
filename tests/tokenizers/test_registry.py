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
