"""Progress reporting: a bar on a terminal, a plain line every so often anywhere else.

`progress_bar(total, desc, unit)` returns a tqdm bar when stderr is a terminal. Off a terminal (a
log file, a pipe, a SLURM log) a bar's carriage-return frames would pile up, so it returns a
`LineProgress` instead: the same `update` / `set_postfix` / `write` / `close` methods, writing one
line `desc: n/total unit (postfix)` to stderr every `every` steps (default: every 5 % of the total)
and at the end.
"""

from __future__ import annotations

import sys

__all__ = ["progress_bar", "LineProgress"]


class LineProgress:
    """A tqdm stand-in for logs: one line every `every` steps and one at the end."""

    def __init__(self, total: int, desc: str, unit: str, initial: int = 0, every: int | None = None, file=None):
        self.total, self.desc, self.unit, self.n = total, desc, unit, initial
        self.every = every or max(1, total // 20)
        self.file = file or sys.stderr
        self.postfix = ""
        self._last = initial

    def update(self, k: int = 1) -> None:
        self.n += k
        if self.n // self.every > self._last // self.every or self.n == self.total:
            self._line()

    def set_postfix(self, **values) -> None:
        self.postfix = ", ".join(f"{k}={v}" for k, v in values.items())

    def write(self, text: str) -> None:
        print(text, file=sys.stdout, flush=True)

    def _line(self) -> None:
        extra = f" ({self.postfix})" if self.postfix else ""
        print(f"{self.desc}: {self.n}/{self.total} {self.unit}{extra}", file=self.file, flush=True)
        self._last = self.n

    def close(self) -> None:
        if self._last != self.n:
            self._line()

    def __enter__(self) -> LineProgress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def progress_bar(total: int, desc: str, unit: str, initial: int = 0, disable: bool = False, every: int | None = None):
    """A tqdm bar on a terminal, a `LineProgress` elsewhere; with `disable`, a bar that prints nothing."""
    from tqdm import tqdm

    if disable:
        return tqdm(total=total, disable=True)
    if sys.stderr.isatty():
        return tqdm(total=total, initial=initial, desc=desc, unit=unit, dynamic_ncols=True)
    return LineProgress(total, desc, unit, initial, every)
