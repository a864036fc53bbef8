"""AdamW with weight decay on matrices only, and the paper's learning-rate schedule.

Schedule: linear warm-up over `warmup_steps` to `lr`, then cosine decay to `min_lr` at `max_steps`
(constant `min_lr` after). Decay applies to parameters with two or more dimensions (weight matrices,
embeddings); biases, norm gains and other vectors are not decayed.
"""

from __future__ import annotations

import math

import torch

from pixarmesh.schema import TrainConfig

__all__ = ["lr_at", "param_groups", "build_optimizer", "set_lr"]


def lr_at(step: int, cfg: TrainConfig) -> float:
    """Learning rate for optimizer step `step` (0-based)."""
    if cfg.warmup_steps > 0 and step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    decay_steps = max(1, cfg.max_steps - cfg.warmup_steps)
    progress = min(1.0, (step - cfg.warmup_steps) / decay_steps)
    return cfg.min_lr + 0.5 * (1.0 + math.cos(math.pi * progress)) * (cfg.lr - cfg.min_lr)


def param_groups(model: torch.nn.Module, weight_decay: float) -> list[dict]:
    """Two groups of trainable parameters: matrices (decayed) and the rest (not decayed)."""
    decay, no_decay = [], []
    for _, p in sorted(model.named_parameters(), key=lambda kv: kv[0]):
        if not p.requires_grad:
            continue
        (decay if p.ndim >= 2 else no_decay).append(p)
    return [{"params": decay, "weight_decay": weight_decay},
            {"params": no_decay, "weight_decay": 0.0}]


def build_optimizer(model: torch.nn.Module, cfg: TrainConfig) -> torch.optim.AdamW:
    """AdamW over the trainable parameters with the paper's betas and decoupled weight decay."""
    groups = param_groups(model, cfg.weight_decay)
    kwargs = {}
    if any(p.is_cuda for g in groups for p in g["params"]):
        kwargs["fused"] = True
    return torch.optim.AdamW(groups, lr=lr_at(0, cfg), betas=tuple(cfg.betas), **kwargs)


def set_lr(optimizer: torch.optim.Optimizer, lr: float) -> None:
    for group in optimizer.param_groups:
        group["lr"] = lr
