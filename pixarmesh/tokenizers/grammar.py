"""Token grammars as deterministic finite automata, for constrained decoding and validation.

A grammar is two tables over S states and the V token ids: `allowed[s, v]` (may token v follow in
state s) and `next_state[s, v]` (the state after it; the dead state where not allowed). Because the
state is a single integer computed from the prefix alone, beams and batch rows are independent, and
advancing a whole batch is one gather: `mask = allowed[states]`, `states = next_state[states, tokens]`.

Each tokenizer describes its mesh grammar with a `GrammarBuilder`; `object_grammar` wraps it into the
object sequence `<bos> pose <sep> mesh <eos>`.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

__all__ = ["TokenGrammar", "GrammarBuilder"]

DEAD = 0  # state 0 of every grammar: nothing is allowed, nothing leaves it


class TokenGrammar:
    """A DFA over token ids (see module docstring). Build it with `GrammarBuilder`."""

    def __init__(self, allowed: np.ndarray, next_state: np.ndarray, start: int, accepting: np.ndarray,
                 names: Sequence[str]):
        self.allowed = allowed  # (S, V) bool
        self.next_state = next_state  # (S, V) int32
        self.start = int(start)
        self.accepting = accepting  # (S,) bool: a sequence may end here
        self.names = list(names)
        self.num_states, self.vocab_size = allowed.shape

    def state(self, name: str) -> int:
        """Id of the state called `name`."""
        return self.names.index(name)

    def mask(self, states: np.ndarray | int) -> np.ndarray:
        """Allowed next tokens: (V,) for one state, (B, V) for a batch of states."""
        return self.allowed[states]

    def step(self, states: np.ndarray | int, tokens: np.ndarray | int) -> np.ndarray:
        """States after `tokens`; a disallowed token leads to the dead state (0). Out-of-range ids too."""
        tokens = np.asarray(tokens)
        in_range = (tokens >= 0) & (tokens < self.vocab_size)
        nxt = self.next_state[states, np.where(in_range, tokens, 0)]
        return np.where(in_range, nxt, DEAD)

    def run(self, tokens: Iterable[int]) -> tuple[int, int]:
        """Feed a sequence from the start state: (final state, index of the first rejected token or -1)."""
        s = self.start
        for i, t in enumerate(tokens):
            t = int(t)
            if not (0 <= t < self.vocab_size) or not self.allowed[s, t]:
                return DEAD, i
            s = int(self.next_state[s, t])
        return s, -1

    def accepts(self, tokens: Iterable[int]) -> bool:
        """True when `tokens` is a complete sentence of the grammar."""
        s, bad = self.run(tokens)
        return bad < 0 and bool(self.accepting[s])

    def accepts_prefix(self, tokens: Iterable[int]) -> bool:
        """True when `tokens` can still be extended into a complete sentence."""
        s, bad = self.run(tokens)
        return bad < 0

    def torch_tables(self, device=None):
        """(allowed (S, V) bool, next_state (S, V) int64) as torch tensors, for batched generation."""
        import torch

        return (torch.as_tensor(self.allowed, device=device),
                torch.as_tensor(self.next_state.astype(np.int64), device=device))


class GrammarBuilder:
    """Collects named states and their transitions, then freezes them into a `TokenGrammar`."""

    def __init__(self, vocab_size: int):
        self.vocab_size = vocab_size
        self._names: list[str] = ["dead"]
        self._edges: list[tuple[int, np.ndarray, int]] = []
        self._accepting: set[int] = set()

    def state(self, name: str) -> int:
        """Create a new state (names are unique)."""
        if name in self._names:
            raise ValueError(f"grammar state {name!r} already exists")
        self._names.append(name)
        return len(self._names) - 1

    def allow(self, state: int, tokens: Iterable[int] | np.ndarray | int, to: int) -> None:
        """In `state`, each of `tokens` is allowed and leads to `to`."""
        ids = np.atleast_1d(np.asarray(tokens, dtype=np.int64))
        if ids.size and (ids.min() < 0 or ids.max() >= self.vocab_size):
            raise ValueError(f"token ids out of range for vocabulary of {self.vocab_size}")
        self._edges.append((state, ids, to))

    def accept(self, state: int) -> None:
        """A sentence may end in `state`."""
        self._accepting.add(state)

    def build(self, start: int) -> TokenGrammar:
        s = len(self._names)
        allowed = np.zeros((s, self.vocab_size), dtype=bool)
        next_state = np.zeros((s, self.vocab_size), dtype=np.int32)
        for state, ids, to in self._edges:
            if allowed[state, ids].any():
                clash = ids[allowed[state, ids]][:5].tolist()
                raise ValueError(f"grammar state {self._names[state]!r}: tokens {clash} given two transitions")
            allowed[state, ids] = True
            next_state[state, ids] = to
        accepting = np.zeros(s, dtype=bool)
        accepting[list(self._accepting)] = True
        return TokenGrammar(allowed, next_state, start, accepting, self._names)
