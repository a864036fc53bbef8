"""The per-tensor import report: what became of every source tensor, where every model tensor came from.

Source side, one entry per tensor of each source: ``action`` is one of renamed, concatenated,
permuted, sliced, squeezed, bucket-mapped, padded, folded (BPT's start and id-range vectors into
the token and position tables), or dropped (with ``why``), and ``to`` names the
model tensor(s). Model side, one entry per tensor of the model's state dict: ``from`` (the source
tensors) and ``how``, or ``how: "new (not in the source)"`` with ``why``, or, with no source but fixed by the official
function, a ``how`` such as ``zero-filled`` (`filled`). `check` fails when a source
tensor is unaccounted for or a model tensor is neither filled nor allowed to be new.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

from pixarmesh.io import atomic_write_text
from pixarmesh.models.weights import WeightLoadError

__all__ = ["ImportReport", "NEW"]

NEW = "new (not in the source)"


class ImportReport:
    def __init__(self, variant: str, form: str, sources: dict[str, str]):
        self.variant, self.form, self.sources = variant, form, sources
        self.source: dict[str, dict] = {}  # "<role>:<name>" -> entry
        self.model: dict[str, dict] = {}
        self.settings: dict[str, dict] = {}  # model config field -> {"value", "from"}
        self.notes: list[str] = []

    # --- recording -------------------------------------------------------------------------------
    def setting(self, field: str, value, origin: str) -> None:
        self.settings[field] = {"value": value, "from": origin}

    def consumed(self, role: str, names: list[str], shapes: list[tuple], action: str, to: str, detail: str = "") -> None:
        """Source tensors `names` became model tensor `to` by `action` (renamed, concatenated, ...)."""
        for name, shape in zip(names, shapes, strict=True):
            entry = self.source.setdefault(f"{role}:{name}", {"shape": list(shape), "action": action, "to": []})
            entry["to"].append(to)
            if detail:
                entry["detail"] = detail
        self.model[to] = {"from": [f"{role}:{n}" for n in names], "how": action, **({"detail": detail} if detail else {})}

    def dropped(self, role: str, name: str, shape: tuple, why: str) -> None:
        self.source[f"{role}:{name}"] = {"shape": list(shape), "action": "dropped", "to": [], "why": why}

    def new(self, key: str, why: str) -> None:
        self.model[key] = {"from": [], "how": NEW, "why": why}

    def filled(self, key: str, how: str, why: str) -> None:
        """Model tensor `key` has no source tensor but is fixed by the official function (e.g. zero-filled biases)."""
        self.model[key] = {"from": [], "how": how, "why": why}

    # --- checking and output ---------------------------------------------------------------------
    def check(self, source_keys: list[str], model_shapes: dict[str, tuple], allowed_new: set[str]) -> None:
        """Every source tensor accounted for; every model tensor filled or allowed new; nothing extra."""
        unaccounted = sorted(k for k in source_keys if k not in self.source)
        unknown = sorted(k for k in self.model if k not in model_shapes)
        unfilled = sorted(k for k in model_shapes if k not in self.model)
        bad_new = sorted(k for k, e in self.model.items() if e["how"] == NEW and k not in allowed_new)
        problems = []
        if unaccounted:
            problems.append(f"source tensor(s) the {self.variant} mapping does not know: {', '.join(unaccounted)}")
        if unknown:
            problems.append(f"mapped to tensor(s) the model does not have: {', '.join(unknown)}")
        if unfilled:
            problems.append(f"model tensor(s) with no source: {', '.join(unfilled)}")
        if bad_new:
            problems.append(f"model tensor(s) a {self.form} import must not leave new: {', '.join(bad_new)}")
        if problems:
            raise WeightLoadError("; ".join(problems))

    def counts(self) -> dict:
        src = Counter(e["action"] for e in self.source.values())
        mdl = Counter("new" if e["how"] == NEW else "from source" if e["from"] else e["how"] for e in self.model.values())
        return {"source_tensors": len(self.source), "source_by_action": dict(sorted(src.items())),
                "model_tensors": len(self.model), "model_by_origin": dict(sorted(mdl.items()))}

    def to_dict(self) -> dict:
        return {"variant": self.variant, "form": self.form, "sources": self.sources, "counts": self.counts(),
                "settings": self.settings, "notes": self.notes, "source_tensors": self.source,
                "model_tensors": self.model}

    def write(self, path: str | Path) -> None:
        atomic_write_text(path, json.dumps(self.to_dict(), indent=1) + "\n")

    def summary(self) -> str:
        c = self.counts()
        new = sorted(k for k, e in self.model.items() if e["how"] == NEW)
        lines = [f"{self.variant} import ({self.form}): {c['source_tensors']} source tensors "
                 f"({', '.join(f'{n} {a}' for a, n in c['source_by_action'].items())}) -> "
                 f"{c['model_tensors']} model tensors ({', '.join(f'{n} {o}' for o, n in c['model_by_origin'].items())})"]
        if new:
            lines.append("new (not in the source): " + ", ".join(new))
        lines.extend(f"note: {n}" for n in self.notes)
        return "\n".join(lines)
