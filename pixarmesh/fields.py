"""Config fields: `param`, a dataclass field with a one-line help text and an optional numeric range.

The schema (`pixarmesh.schema`) declares its fields with `param`; the loader (`pixarmesh.config`)
reads the help and the range back from each field's metadata. This module imports nothing from the
package, so the schema and the loader both stand on it without importing each other.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

__all__ = ["param", "Range", "range_violation"]


def param(default: Any, help: str, check: str | None = None, **kwargs: Any) -> Any:
    """A dataclass field with a one-line help text (shown in dumped configs and `config show`).

    `check` declares the valid range of a numeric field next to its help: `"> 0"`, `">= 1"`, `"<= 5"`,
    or an interval `"[0, 1]"`, `"(0, 1]"`, `"[0, 1)"`. It applies to each number of a tuple field and
    is skipped for None; a float must also be finite. Loading reports every violation at once.
    Mutable defaults (lists, dicts) are copied per instance.
    """
    if not help or "\n" in help:
        raise ValueError("every config field needs a one-line help text")
    metadata = {"help": help}
    if check is not None:
        metadata["check"] = Range.parse(check)
    if isinstance(default, (list, dict, set)):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata=metadata, **kwargs)
    if dataclasses.is_dataclass(default) and not isinstance(default, type):
        return dataclasses.field(default_factory=lambda: dataclasses.replace(default), metadata=metadata, **kwargs)
    return dataclasses.field(default=default, metadata=metadata, **kwargs)


@dataclasses.dataclass(frozen=True)
class Range:
    """A numeric range: bounds (None: unbounded) and whether each is included."""

    low: float | None
    high: float | None
    low_closed: bool = True
    high_closed: bool = True
    text: str = ""

    @classmethod
    def parse(cls, text: str) -> Range:
        t = text.replace(" ", "")
        try:
            for op, closed in ((">=", True), (">", False)):
                if t.startswith(op):
                    return cls(float(t[len(op):]), None, low_closed=closed, text=text)
            for op, closed in (("<=", True), ("<", False)):
                if t.startswith(op):
                    return cls(None, float(t[len(op):]), high_closed=closed, text=text)
            if t[0] in "[(" and t[-1] in "])":
                lo, hi = t[1:-1].split(",")
                return cls(float(lo), float(hi), t[0] == "[", t[-1] == "]", text=text)
        except (ValueError, IndexError):
            pass
        raise ValueError(f"bad range {text!r}: use '> x', '>= x', '< x', '<= x' or an interval like '[0, 1)'")

    def contains(self, x: float) -> bool:
        if not math.isfinite(x):
            return False
        if self.low is not None and not (x >= self.low if self.low_closed else x > self.low):
            return False
        return self.high is None or (x <= self.high if self.high_closed else x < self.high)

    def describe(self) -> str:
        return ("in " if self.text[0] in "[(" else "") + self.text


def range_violation(f: dataclasses.Field, value: Any) -> str | None:
    """Why `value` is outside the range field `f` declares (None: inside, no range, or None)."""
    rng = f.metadata.get("check")
    if rng is None or value is None:
        return None
    numbers = value if isinstance(value, (tuple, list)) else (value,)
    bad = [x for x in numbers if isinstance(x, (int, float)) and not isinstance(x, bool) and not rng.contains(x)]
    return f"must be {rng.describe()}, got {value!r}" if bad else None
