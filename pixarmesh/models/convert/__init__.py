"""Importers of released checkpoints: the official tensors -> this project's `PixARMesh`, exactly.

    pixarmesh import-weights {edgerunner,bpt} SRC [--encoder SRC] --out RUN_DIR

`import_weights(variant, src, encoder, out)` reads the source(s) (`source.open_source`: a local
folder in the Hugging Face layout, a file, or a hub id from the local cache), converts them with the
variant's mapping module (`edgerunner.py`, `bpt.py`; one module per variant, each with a
`convert(sources, cfg, tokenizer, build)` and optionally a `prepare_config(cfg, sources)` for the
settings the weights fix before the model is built, e.g. BPT's tokenizer) into the state dict of a freshly built model (every key, every shape
checked), and writes

    RUN_DIR/config.yaml                          the resolved config (the source's settings applied)
    RUN_DIR/checkpoints/last/model.safetensors   the weights
    RUN_DIR/import_report.json                   per source tensor and per model tensor (`report.py`)

all at once (the folder is built under a temporary name and renamed into place). The run dir then
loads with `pixarmesh.models.from_pretrained`, `pixarmesh infer --checkpoint` and `train.init_from`.
"""

from __future__ import annotations

from pathlib import Path

import torch

from pixarmesh.models.convert import bpt, edgerunner
from pixarmesh.models.convert.report import NEW, ImportReport
from pixarmesh.models.convert.source import LazyTensors, Source, open_source
from pixarmesh.models.weights import WeightLoadError

__all__ = ["VARIANTS", "import_weights", "convert_sources", "open_source", "Source", "LazyTensors",
           "ImportReport", "NEW", "REPORT"]

VARIANTS = {"edgerunner": edgerunner, "bpt": bpt}
REPORT = "import_report.json"


def convert_sources(variant: str, sources: dict[str, Source], cfg, device: str | torch.device = "cpu",
                    seed: int = 0):
    """(resolved config, state dict, report); on ``device="meta"`` a shapes-only dry run."""
    from pixarmesh.models.pixarmesh import build_model
    from pixarmesh.tokenizers import tokenizer_from_config

    if variant not in VARIANTS:
        raise WeightLoadError(f"unknown variant {variant!r}; known: {', '.join(VARIANTS)}")
    prepare = getattr(VARIANTS[variant], "prepare_config", None)  # settings the weights fix before the build
    if prepare is not None:
        cfg = prepare(cfg, sources)
    tokenizer = tokenizer_from_config(cfg.tokenizer)

    def build(c):
        with torch.device(device):
            torch.manual_seed(seed)  # new tensors (the paper's additions) start from the model's own init
            return build_model(c, tokenizer, pretrained_image_encoder=False)

    return VARIANTS[variant].convert(sources, cfg, tokenizer, build)


def import_weights(variant: str, src: str | Path, out: str | Path, encoder: str | Path | None = None,
                   config: str | Path | None = None, overrides: list[str] | tuple[str, ...] = (),
                   overwrite: bool = False) -> ImportReport:
    """Convert `src` (+ `encoder`) into the run dir `out`; `config` + `overrides`: the base config
    (data, tokenizer, image encoder; default: the schema's paper settings). Returns the report.

    `out` may be new, empty, or an earlier import's folder; a non-empty folder it did not write is
    refused unless `overwrite`, and even then only the import's own entries are replaced
    (`pixarmesh.io.atomic_output_dir`)."""
    from pixarmesh.config import load_config, save_config
    from pixarmesh.io import atomic_output_dir, check_output_dir
    from pixarmesh.models.weights import WEIGHTS, save_weights

    if variant not in VARIANTS:
        raise WeightLoadError(f"unknown variant {variant!r}; known: {', '.join(VARIANTS)}")
    check_output_dir(out, "import-weights", overwrite)  # before the conversion, which takes minutes at paper size
    sources = {"decoder": open_source(src)}
    if encoder is not None:
        sources["encoder"] = open_source(encoder)
    base = load_config(config, list(overrides))
    cfg, state, report = convert_sources(variant, sources, base)  # every model key, shapes checked (report.check)
    with atomic_output_dir(out, "import-weights", overwrite) as tmp:
        save_config(cfg, tmp / "config.yaml")
        save_weights(state, tmp / "checkpoints" / "last" / WEIGHTS)
        report.write(tmp / REPORT)
    return report
