"""`from_pretrained(path)`: a `PixARMesh` with its weights and config from a run, a checkpoint or an import.

`path` is anything `resolve_weights_path` accepts: a run dir (its `checkpoints/last`), a
`checkpoints/` folder, a step folder (or `last` / `best`), a `model.safetensors` file, or a run dir
written by `pixarmesh import-weights`. The run's `config.yaml` is found beside or above the weights
(`find_run_config`), the model is built from it and the weights are loaded strictly: a missing,
unexpected or mis-shaped tensor is a `WeightLoadError` naming it.
"""

from __future__ import annotations

from pathlib import Path

import torch

from pixarmesh.models.weights import find_run_config, load_state_into, read_weights

__all__ = ["from_pretrained"]


def from_pretrained(path: str | Path, device: str | torch.device | None = None, overrides: list[str] | tuple[str, ...] = (),
                    pretrained_image_encoder: bool = True):
    """The model at `path` in eval mode on `device` (default CPU); its config is ``model.full_config``.

    `overrides`: ``section.key=value`` applied to the run's config (e.g. ``model.decode_constraint=grammar``).
    `pretrained_image_encoder=False` builds DINOv2 with random weights (no download; shapes only).
    """
    from pixarmesh.config import load_config
    from pixarmesh.models.pixarmesh import build_model
    from pixarmesh.tokenizers import tokenizer_from_config

    cfg = load_config(find_run_config(path), list(overrides))
    tokenizer = tokenizer_from_config(cfg.tokenizer)
    model = build_model(cfg, tokenizer, pretrained_image_encoder=pretrained_image_encoder)
    load_state_into(model, read_weights(path), source=str(path))
    model.full_config = cfg
    model.tokenizer = tokenizer
    return model.to(torch.device(device or "cpu")).eval()
