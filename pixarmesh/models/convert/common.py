"""What both importers share: the canonical view of the sources, the writer of model tensors, the
config.json row checks, and the end of a conversion (the paper's additions left new, the report
checked). The variant modules (`edgerunner.py`, `bpt.py`) hold their names and mapping tables.
"""

from __future__ import annotations

import dataclasses

import torch

from pixarmesh.models.convert.report import ImportReport
from pixarmesh.models.weights import WeightLoadError

__all__ = ["CanonicalView", "Mapper", "check_rows", "rename", "source_form", "map_context", "PAPER_ADDITIONS",
           "resolve_model_config", "complete"]

ENC = "cond_encoder.encoder."  # the point encoder inside a PixARMesh checkpoint (both variants)

# What the paper adds to a base model (EdgeRunner's or BPT's): the only tensors a base import may leave new.
PAPER_ADDITIONS = {"point_encoder.image_proj.weight", "point_encoder.image_proj.bias", "context.attn.in_proj_weight",
                   "context.attn.in_proj_bias", "context.attn.out_proj.weight", "context.attn.out_proj.bias"}


def rename(name: str, table) -> str:
    """`name` with the first matching prefix of `table` ((old, new) pairs, longest first) replaced."""
    for old, new in table:
        if name.startswith(old):
            return new + name[len(old):]
    return name


def source_form(names: set[str], has_encoder: bool, upstream: str, own_encoder: str, checkpoint: str,
                upstream_encoder: str, encoder_folder: str) -> str:
    """The form of a decoder source with tensor `names`.

    Returns ``upstream`` (a name starts with `upstream`; its point encoder is `upstream_encoder`*),
    ``pixarmesh`` (one starts with `own_encoder`: a `checkpoint` holding its point encoder, which
    takes no --encoder) or ``base`` (the encoder comes from --encoder, `encoder_folder`).
    """
    if any(n.startswith(upstream) for n in names):
        return "upstream"
    if any(n.startswith(own_encoder) for n in names):
        if has_encoder:
            raise WeightLoadError(f"the decoder source already holds the point encoder ({ENC}*): "
                                  f"a {checkpoint} checkpoint takes no --encoder")
        return "pixarmesh"
    if not has_encoder:
        raise WeightLoadError(f"the source holds no point encoder ({ENC}* or {upstream_encoder}*): "
                              f"give the base pair's encoder folder{encoder_folder} with --encoder")
    return "base"


def check_rows(cfg: dict, where: str, key: str, rows: int, tensor: str, also: tuple[int, ...] = ()) -> None:
    """A config.json size `key` must give the row count `rows` of `tensor` (or one of `also`)."""
    if key in cfg and cfg[key] != rows and cfg[key] not in also:
        raise WeightLoadError(f"{where}: {key}={cfg[key]!r} contradicts the tensors ({tensor} has {rows} rows)")


class CanonicalView:
    """Source tensors of one import under the variant's PixARMesh names: shape(), get(), origin()."""

    def __init__(self, sources: dict, form: str, canonical):
        """`sources`: role -> `Source`; `canonical(role, name, form)`: the variant's naming."""
        self.form = form
        self._where: dict[str, tuple[str, str]] = {}  # canonical -> (role, source name)
        self._sources = sources  # role -> Source
        for role, src in sources.items():
            for name in src.tensors:
                canon = canonical(role, name, form)
                if canon in self._where:
                    raise WeightLoadError(f"{canon} comes from both {self._where[canon]} and {(role, name)}")
                self._where[canon] = (role, name)
        self.names = set(self._where)

    def __call__(self, canon: str) -> tuple[int, ...]:
        return self.shape(canon)

    def shape(self, canon: str) -> tuple[int, ...]:
        role, name = self.origin(canon)
        return self._sources[role].shape(name)

    def origin(self, canon: str) -> tuple[str, str]:
        if canon not in self._where:
            raise WeightLoadError(f"the source has no tensor {canon!r} (form {self.form})")
        return self._where[canon]

    def get(self, canon: str) -> torch.Tensor:
        role, name = self.origin(canon)
        return self._sources[role].tensors[name].float()

    def source_keys(self) -> list[str]:
        return [f"{role}:{name}" for role, name in self._where.values()]


class Mapper:
    """Writes source tensors into the built model's state dict (`init`), in place, and records each in the report."""

    def __init__(self, view: CanonicalView, init: dict, report: ImportReport):
        self.view, self.init, self.report, self.out = view, init, report, {}

    def put(self, key: str, canons: list[str], tensor: torch.Tensor, action: str, detail: str = "") -> None:
        want = tuple(self.init[key].shape)
        if tuple(tensor.shape) != want:
            raise WeightLoadError(f"{', '.join(canons)} {tuple(tensor.shape)} does not fit {key} {want}")
        origins = [self.view.origin(c) for c in canons]
        shapes = [self.view.shape(c) for c in canons]
        role = origins[0][0]
        self.report.consumed(role, [n for _, n in origins], shapes, action, key, detail)
        target = self.init[key]  # the built model's own tensor: written in place, so one copy is held
        with torch.no_grad():
            target.copy_(tensor)
        self.out[key] = target

    def copy(self, key: str, canon: str, action: str = "renamed", fn=None, detail: str = "") -> None:
        t = self.view.get(canon)
        self.put(key, [canon], fn(t) if fn else t, action, detail)

    def cat(self, key: str, canons: list[str]) -> None:
        self.put(key, canons, torch.cat([self.view.get(c) for c in canons], dim=0), "concatenated",
                 "rows in the order " + ", ".join(c.rsplit(".", 2)[-2] for c in canons))

    def rows(self, key: str, canon: str, skip: int = 0, what: str = "") -> None:
        """Rows of a table: source rows from `skip` on, sliced or padded with new rows to the model's count."""
        t = self.view.get(canon)[skip:]
        have, want = t.shape[0], self.init[key].shape[0]
        if have >= want:
            action = "renamed" if have == want and not skip else "sliced"
            detail = f"source rows {skip}..{skip + want - 1}" + (f" ({what})" if what else "")
            self.put(key, [canon], t[:want], action, detail if action == "sliced" else "")
        else:
            fill = self.init[key][have:].clone()  # the model's own initial rows (put overwrites init in place)
            self.put(key, [canon], torch.cat([t, fill]), "padded",
                     f"rows {have}..{want - 1} new (not in the source){': ' + what if what else ''}")


def map_context(m: Mapper, view: CanonicalView) -> None:
    """The context aggregator (``nn.MultiheadAttention`` in both releases), when the source has one."""
    c = "ctx_aggregator.cross_attn."
    if c + "in_proj_weight" in view.names:
        for name in ("in_proj_weight", "in_proj_bias", "out_proj.weight", "out_proj.bias"):
            m.copy("context.attn." + name, c + name)


def resolve_model_config(cfg, fields: dict):
    """`cfg` with the model fields the source fixes, validated; an invalid result is a WeightLoadError."""
    try:
        model_cfg = dataclasses.replace(cfg.model, **fields)
        model_cfg.validate()
    except (TypeError, ValueError) as e:
        raise WeightLoadError(f"the source's settings do not make a valid model config: {e}") from None
    return model_cfg


def _why_new(key: str) -> str:
    if key.startswith("point_encoder.image_proj."):
        return "the image-feature projection the paper adds to the base encoder (extra_feat_proj)"
    if key.startswith("context."):
        return "the context aggregator the paper adds to the base"
    return "no source tensor maps to it"


def complete(view: CanonicalView, init: dict, state: dict, report: ImportReport) -> dict:
    """`state` with every model tensor the mapping left out taken new from `init`, after checking the
    report: every source tensor accounted for, and nothing new but the paper's additions in a base import."""
    for key in init:
        if key not in state:
            report.new(key, _why_new(key))
            state[key] = init[key]
    allowed = set() if view.form == "pixarmesh" else PAPER_ADDITIONS
    report.check(view.source_keys(), {k: tuple(v.shape) for k, v in init.items()}, allowed)
    return state
