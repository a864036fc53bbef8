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


def test_objective_weights_mesh_head_targets():
    from pixarmesh.train.trainer import objective

    # 2 pose targets of mean nll 1, 4 mesh targets of mean 3, of which the 2 head targets have mean 5
    out = {"loss": torch.tensor(14 / 6), "pose_loss": torch.tensor(1.0), "mesh_loss": torch.tensor(3.0),
           "pose_tokens": torch.tensor(2), "mesh_tokens": torch.tensor(4),
           "head_loss": torch.tensor(5.0), "head_tokens": torch.tensor(2)}
    # head targets counted 4 times, the other 2 mesh targets (mean 1) once, pose twice
    assert float(objective(out, 2.0, 4.0)) == pytest.approx((2 * 2 * 1.0 + 4 * 2 * 5.0 + 2 * 1.0) / (2 * 2 + 4 * 2 + 2))
    assert float(objective(out, 1.0, 0.0)) == pytest.approx((2 * 1.0 + 2 * 1.0) / 4)  # head left out
    with pytest.raises(ValueError, match="mesh_head > 0"):
        objective({k: v for k, v in out.items() if not k.startswith("head")}, 1.0, 3.0)


def test_objective_equals_an_explicitly_weighted_token_mean():
    from pixarmesh.models.decoder import segment_losses
    from pixarmesh.tokenizers.sequence import TokenType as T
    from pixarmesh.train.trainer import objective

    torch.manual_seed(0)
    logits = torch.randn(3, 9, 7, requires_grad=True)  # (B, T, V)
    targets = torch.randint(0, 7, (3, 9))
    types = torch.tensor([[T.POSE, T.POSE, T.SEP] + [T.MESH] * 5 + [T.EOS],
                          [T.POSE, T.POSE, T.SEP] + [T.MESH] * 3 + [T.EOS] + [T.PAD] * 2,
                          [T.POSE, T.POSE, T.SEP, T.MESH, T.EOS] + [T.PAD] * 4], dtype=torch.int8)
    k, w_pose, w_head = 3, 2.5, 7.0
    loss = objective(segment_losses(logits, targets, types, mesh_head=k), w_pose, w_head)
    # the same by hand: a weight per target, then the weighted mean
    nll = torch.nn.functional.cross_entropy(logits.flatten(0, 1), targets.flatten(), reduction="none").view(3, 9)
    weight = torch.zeros(3, 9)
    for b in range(3):
        seen = 0
        for i, t in enumerate(types[b].tolist()):
            if t in (T.POSE, T.SEP):
                weight[b, i] = w_pose
            elif t in (T.MESH, T.EOS):
                seen += 1
                weight[b, i] = w_head if seen <= k else 1.0
    expected = (nll * weight).sum() / weight.sum()
    assert loss.item() == pytest.approx(expected.item(), rel=1e-6)
    (g,) = torch.autograd.grad(loss, logits)
    (g_ref,) = torch.autograd.grad(expected, logits)
    assert torch.allclose(g, g_ref, atol=1e-7)
