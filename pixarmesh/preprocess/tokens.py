"""Token counts of a mesh under the tokenizers; a tokenizer failure is recorded, never raised."""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["DEFAULT_TOKENIZERS", "token_counts"]

DEFAULT_TOKENIZERS = ("edgerunner", "bpt")


@functools.cache
def _tokenizer(name: str):
    from pixarmesh.tokenizers import build_tokenizer

    return build_tokenizer(name)


def token_counts(vertices: np.ndarray, faces: np.ndarray, names=DEFAULT_TOKENIZERS) -> tuple[dict, dict]:
    """({name: mesh token count or None}, {name: error message}) for canonical-frame `vertices` (V, 3)."""
    counts, errors = {}, {}
    for name in names:
        try:
            counts[name] = int(len(_tokenizer(name).encode(vertices, faces)))
        except Exception as e:  # a missing or failing tokenizer must not stop preprocessing
            counts[name] = None
            errors[name] = f"{type(e).__name__}: {e}"
    return counts, errors
