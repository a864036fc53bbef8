"""Parameter counts of a configured model, built on the meta device (nothing is allocated).

`model_info(cfg)` returns ``{"parameters", "trainable", "frozen", "breakdown": {...}}``: the frozen
DINOv2 counts toward `parameters` and `frozen` only (it is never trained nor saved).
"""

from __future__ import annotations

import torch

from pixarmesh.models.pixarmesh import build_model

__all__ = ["model_info", "count_parameters"]


def count_parameters(module: torch.nn.Module | None) -> int:
    return 0 if module is None else sum(p.numel() for p in module.parameters())


def model_info(cfg) -> dict:
    with torch.device("meta"):
        model = build_model(cfg, pretrained_image_encoder=False)
    dec = model.decoder
    embeddings = sum(count_parameters(m) for m in (dec.wte, dec.wpe, dec.face_emb, dec.cond_proj))
    breakdown = {
        "point_encoder": count_parameters(model.point_encoder),
        "context_aggregator": count_parameters(model.context),
        "decoder_embeddings": embeddings,
        "decoder_blocks": count_parameters(dec.blocks),
        "decoder_head": count_parameters(dec.ln_f) + count_parameters(dec.lm_head) + count_parameters(dec.cond_norm),
        "image_encoder_frozen": count_parameters(model.image_encoder),
    }
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    frozen = breakdown["image_encoder_frozen"] + sum(p.numel() for p in model.parameters() if not p.requires_grad)
    return {
        "parameters": trainable + frozen,
        "trainable": trainable,
        "frozen": frozen,
        "breakdown": breakdown,
        "vocab_size": dec.vocab_size,
        "prefix_tokens": dec.prefix_len,
    }
