"""The shared precision rule: what train.precision means on each device, and the autocast it opens."""

from __future__ import annotations

import logging

import pytest
import torch

from pixarmesh.models.precision import autocast, autocast_dtype


def test_explicit_precisions_hold_on_every_device():
    for device in ("cpu", "cuda"):  # a torch.device("cuda") needs no GPU
        assert autocast_dtype("bf16", device) == torch.bfloat16
        assert autocast_dtype("fp32", device) is None
    with pytest.raises(ValueError, match="precision"):
        autocast_dtype("fp16", "cpu")


def test_auto_is_bf16_only_on_a_gpu_that_supports_it(monkeypatch, caplog):
    assert autocast_dtype("auto", "cpu") is None
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: True)
    assert autocast_dtype("auto", torch.device("cuda", 0)) == torch.bfloat16
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: False)
    with caplog.at_level(logging.WARNING, logger="pixarmesh.models.precision"):
        assert autocast_dtype("auto", torch.device("cuda", 0)) is None
    assert "no bf16 support" in caplog.text


def test_autocast_context_follows_the_dtype():
    with autocast(torch.bfloat16, "cpu"):
        assert torch.is_autocast_enabled("cpu") and torch.get_autocast_dtype("cpu") == torch.bfloat16
        assert torch.nn.Linear(4, 4)(torch.randn(2, 4)).dtype == torch.bfloat16
    with autocast(None, "cpu"):
        assert not torch.is_autocast_enabled("cpu")
