"""On the toy world: `pixarmesh import-weights bpt` output runs under `pixarmesh infer` (the released
BPT's unconstrained decoding, named in the summary and per object; the grammar as the alternative),
and `train.init_from` an imported tiny BPT base pair trains from exactly its weights and resumes."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import torch

from pixarmesh.cli import main
from pixarmesh.config import load_config, save_config
from pixarmesh.models.convert.report import NEW
from pixarmesh.train.checkpoint import read_weights
from tests.models.bpt_official_format import SIZES, base_pair, n_codes, official_checkpoint

REPO = Path(__file__).resolve().parents[2]
TINY = REPO / "configs/toy/bpt_tiny.yaml"
# the sizes of configs/toy/bpt_tiny.yaml, so an import loads into the toy world's training config
TOY = dict(SIZES, latents=16, enc_layers=1, positions=2047)
os.environ["PIXARMESH_NO_PROGRESS"] = "1"


def test_infer_runs_an_imported_bpt_checkpoint(processed_toy_world, tmp_path, capsys):
    official_checkpoint(tmp_path / "src", s=TOY, seed=1)
    run = tmp_path / "imported"
    assert main(["import-weights", "bpt", str(tmp_path / "src"), "--out", str(run), "--config", str(TINY)]) == 0
    printed = capsys.readouterr().out
    assert "bpt import (pixarmesh)" in printed and "new (not in the source)" not in printed
    grammar_run = tmp_path / "imported_grammar"  # the project's grammar instead: the run's config says so
    shutil.copytree(run, grammar_run)
    save_config(load_config(run / "config.yaml", ["model.decode_constraint=grammar"]), grammar_run / "config.yaml")
    for constraint, checkpoint in (("official", run), ("grammar", grammar_run)):
        out = tmp_path / f"pred_{constraint}"
        assert main(["infer", "--checkpoint", str(checkpoint), "--data", str(processed_toy_world), "--out", str(out),
                     "--max-new-tokens", "40"]) == 0
        summary = json.loads((out / "summary.json").read_text())
        assert summary["images"]["done"] == summary["images"]["selected"] > 0
        assert summary["decoding"]["decode_constraint"] == constraint
        assert summary["objects"]["total"] > 0  # random weights: objects may fail, each with its reason


def test_init_from_an_imported_bpt_base_trains_and_resumes(processed_toy_world, tmp_path):
    _, dec, enc = base_pair(tmp_path, s=TOY, seed=2)
    base = tmp_path / "base"
    assert main(["import-weights", "bpt", str(tmp_path / "decoder"), "--encoder", str(tmp_path / "encoder"),
                 "--out", str(base), "--config", str(TINY)]) == 0
    report = json.loads((base / "import_report.json").read_text())
    assert sorted(k for k, e in report["model_tensors"].items() if e["how"] == NEW) == sorted(
        ["point_encoder.image_proj.weight", "point_encoder.image_proj.bias", "context.attn.in_proj_weight",
         "context.attn.in_proj_bias", "context.attn.out_proj.weight", "context.attn.out_proj.bias"])
    from pixarmesh.train.trainer import train

    def cfg(steps: int, lr: str):
        return load_config(TINY, [
            f"data.root={processed_toy_world}", "data.num_workers=0", f"train.run_dir={tmp_path / 'run'}",
            f"train.init_from={base}", f"train.max_steps={steps}", "train.global_batch_size=2",
            "train.micro_batch_size=2", "train.warmup_steps=1", f"train.lr={lr}", f"train.min_lr={lr}",
            "train.val_every=0", "train.save_every=2", "train.log_every=1"])

    first = train(cfg(2, "0.0"))  # lr 0: the saved weights are the imported ones, untouched
    assert first.step == 2
    imported, saved = read_weights(base), read_weights(tmp_path / "run")
    assert imported.keys() == saved.keys()
    assert all(torch.equal(imported[k], saved[k]) for k in imported)
    assert torch.equal(saved["decoder.lm_head.bias"][: n_codes(TOY)], dec["to_logits.bias"])
    assert torch.equal(saved["point_encoder.queries"], enc["encoder.query"])
    second = train(cfg(4, "1e-3"))  # resumes at step 2 from the run's own checkpoint, not init_from
    assert second.step == 4 and [h["step"] for h in second.history if "loss" in h] == [3, 4]
    moved = read_weights(tmp_path / "run")
    assert not torch.equal(moved["decoder.blocks.0.cross.mem_k"], imported["decoder.blocks.0.cross.mem_k"])
