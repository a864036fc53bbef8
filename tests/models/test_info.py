"""`model info`: meta-device parameter counts, their agreement with a real build, the paper scales."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from pixarmesh.cli import main
from pixarmesh.config import load_config
from pixarmesh.models.info import model_info
from pixarmesh.models.pixarmesh import build_model

ROOT = Path(__file__).resolve().parents[2]


def test_meta_counts_equal_a_real_build_of_the_tiny_preset():
    cfg = load_config(ROOT / "configs/toy/tiny.yaml")
    info = model_info(cfg)
    model = build_model(cfg)
    assert info["trainable"] == sum(p.numel() for p in model.parameters())
    assert info["frozen"] == sum(p.numel() for p in model.image_encoder.parameters())
    assert info["parameters"] == info["trainable"] + info["frozen"] == sum(info["breakdown"].values())
    assert info["prefix_tokens"] == cfg.model.num_latents + 1


@pytest.mark.parametrize("variant,low,high", [("edgerunner", 0.70e9, 0.80e9), ("bpt", 0.58e9, 0.60e9)])
def test_paper_scale_stage2_configs(variant, low, high, capsys):
    path = ROOT / f"configs/front3d/{variant}/stage2.yaml"
    assert main(["model", "info", str(path)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    info = json.loads(lines[0])
    assert low <= info["trainable"] <= high
    # the frozen DINOv2-reg small: 22.06M parameters, counted but not trainable
    assert 21e6 < info["breakdown"]["image_encoder_frozen"] == info["frozen"] < 23e6
    # the same config without image features loses the encoder and exactly the projection (384 -> width)
    abl = model_info(load_config(path, ["model.image_features=false"]))
    width = 1024 if variant == "edgerunner" else 768
    assert info["trainable"] - abl["trainable"] == 384 * width + width and abl["frozen"] == 0


def test_model_info_bad_config_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("model:\n  n_layr: 3\n")
    assert main(["model", "info", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "n_layr" in err and "n_layer" in err and str(bad) in err


def test_meta_build_allocates_nothing():
    cfg = load_config(ROOT / "configs/front3d/edgerunner/stage2.yaml")
    with torch.device("meta"):
        model = build_model(cfg, pretrained_image_encoder=False)
    assert all(p.is_meta for p in model.parameters())
    assert all(p.is_meta for p in model.image_encoder.parameters())
