"""Layer 2: mesh tokenizers (EdgeRunner, BPT), the object sequence, and grammar automata.

One entry point: `build_tokenizer(name, **options)` returns a `MeshTokenizer`; tokenizers register
themselves in `_REGISTRY` by module, imported on first use.
"""

from __future__ import annotations

import importlib
import inspect

from pixarmesh.tokenizers.base import MeshTokenizer

__all__ = ["build_tokenizer", "available_tokenizers", "tokenizer_from_config", "has_default_settings", "MeshTokenizer"]

# name -> "module:Class"; the module is imported only when the tokenizer is built
_REGISTRY = {
    "edgerunner": "pixarmesh.tokenizers.edgerunner:EdgeRunnerTokenizer",
    "bpt": "pixarmesh.tokenizers.bpt:BPTTokenizer",
}


def available_tokenizers() -> list[str]:
    return sorted(_REGISTRY)


def build_tokenizer(name: str, **options) -> MeshTokenizer:
    """The tokenizer called `name` ("edgerunner" or "bpt"), with its options (e.g. resolution=512)."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown tokenizer {name!r}; available: {', '.join(available_tokenizers())}")
    module, cls = _REGISTRY[name].split(":")
    return getattr(importlib.import_module(module), cls)(**options)


def has_default_settings(tok: MeshTokenizer) -> bool:
    """Whether `tok` is a registered tokenizer built with its defaults, as `build_tokenizer(name)` builds it."""
    if _REGISTRY.get(tok.name) != f"{type(tok).__module__}:{type(tok).__name__}":
        return False
    params = inspect.signature(type(tok).__init__).parameters
    return all(params[k].default == v for k, v in tok.settings().items())


def tokenizer_from_config(cfg) -> MeshTokenizer:
    """The tokenizer a `TokenizerConfig` describes (its unset fields: the tokenizer's own defaults)."""
    return build_tokenizer(cfg.name, **cfg.options())
