"""Learning-rate schedule, decay groups and the batch arithmetic, on hand-worked numbers."""

from __future__ import annotations

import math

import pytest
import torch

from pixarmesh.schema import TrainConfig
from pixarmesh.train.distributed import accumulation_steps
from pixarmesh.train.optim import build_optimizer, lr_at, param_groups


def test_schedule_warmup_then_cosine():
    cfg = TrainConfig(lr=1e-4, min_lr=1e-5, warmup_steps=500, max_steps=30500)
    assert lr_at(0, cfg) == pytest.approx(1e-4 / 500)
    assert lr_at(249, cfg) == pytest.approx(0.5e-4)
    assert lr_at(499, cfg) == pytest.approx(1e-4)
    assert lr_at(500, cfg) == pytest.approx(1e-4)  # cosine starts at the peak
    assert lr_at(500 + 15000, cfg) == pytest.approx(1e-5 + 0.5 * 9e-5)  # half-way: mean of the ends
    assert lr_at(30500, cfg) == pytest.approx(1e-5)
    assert lr_at(40000, cfg) == pytest.approx(1e-5)  # stays at the floor
    quarter = 1e-5 + 0.5 * (1 + math.cos(math.pi * 0.25)) * 9e-5
    assert lr_at(500 + 7500, cfg) == pytest.approx(quarter)
    lrs = [lr_at(s, cfg) for s in range(500, 30500, 100)]
    assert all(a >= b for a, b in zip(lrs[:-1], lrs[1:], strict=True))


def test_decay_only_on_matrices():
    model = torch.nn.Sequential(torch.nn.Embedding(10, 4), torch.nn.Linear(4, 3), torch.nn.LayerNorm(3))
    model[0].weight.requires_grad_(False)  # frozen parameters are left out
    decay, no_decay = param_groups(model, 0.1)
    assert [tuple(p.shape) for p in decay["params"]] == [(3, 4)]
    assert sorted(tuple(p.shape) for p in no_decay["params"]) == [(3,), (3,), (3,)]
    assert (decay["weight_decay"], no_decay["weight_decay"]) == (0.1, 0.0)
    opt = build_optimizer(model, TrainConfig())
    assert opt.defaults["betas"] == (0.9, 0.95)


def test_accumulation_steps():
    assert accumulation_steps(64, 8, 8) == 1
    assert accumulation_steps(64, 4, 2) == 8
    assert accumulation_steps(64, 64, 1) == 1
    with pytest.raises(ValueError, match="not a multiple of micro batch 6 x world size 2"):
        accumulation_steps(64, 6, 2)


def test_objective_weights_pose_targets():
    from pixarmesh.train.trainer import objective

    out = {"loss": torch.tensor(14 / 6), "pose_loss": torch.tensor(1.0), "mesh_loss": torch.tensor(3.0),
           "pose_tokens": torch.tensor(2), "mesh_tokens": torch.tensor(4)}
    assert objective(out) is out["loss"]  # weight 1: the plain token mean
    assert float(objective(out, 1.0 + 1e-12)) == pytest.approx(14 / 6)
    assert float(objective(out, 3.0)) == pytest.approx((3 * 2 * 1.0 + 4 * 3.0) / (3 * 2 + 4))
    assert float(objective(out, 0.0)) == pytest.approx(3.0)  # mesh only
    stage1 = {**out, "mesh_loss": torch.tensor(0.0), "mesh_tokens": torch.tensor(0)}
    assert float(objective(stage1, 5.0)) == pytest.approx(1.0)  # pose only: the weight cancels
