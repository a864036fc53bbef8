"""The precision rule of training and inference: which autocast dtype `train.precision` means on a device.

    dtype = autocast_dtype(cfg.train.precision, device)  # torch.bfloat16 or None (fp32)
    with autocast(dtype, device):
        ...

``bf16``: bf16 autocast on any device; ``fp32``: none; ``auto``: bf16 on a CUDA device that supports it
(`torch.cuda.is_bf16_supported`), else fp32, with a logged warning when a CUDA device lacks bf16.
Training, its validation sampling and inference all resolve the rule here, so a model generates in
the precision it was trained in.
"""

from __future__ import annotations

import contextlib
import logging

import torch

__all__ = ["autocast_dtype", "autocast"]

log = logging.getLogger(__name__)


def autocast_dtype(precision: str, device: torch.device | str) -> torch.dtype | None:
    """torch.bfloat16 when `precision` ("auto", "bf16", "fp32") means bf16 autocast on `device`, else None."""
    device = torch.device(device)
    if precision == "bf16":
        return torch.bfloat16
    if precision == "fp32":
        return None
    if precision != "auto":
        raise ValueError(f"precision must be 'auto', 'bf16' or 'fp32', got {precision!r}")
    if device.type != "cuda":
        return None
    if not torch.cuda.is_bf16_supported():
        log.warning("precision auto: %s has no bf16 support, running in fp32", device)
        return None
    return torch.bfloat16


def autocast(dtype: torch.dtype | None, device: torch.device | str):
    """Autocast to `dtype` on `device`'s type (a no-op context for None)."""
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type=torch.device(device).type, dtype=dtype)
