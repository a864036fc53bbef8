"""Importing tiny EdgeRunner checkpoints in the official layouts: the point encoder and the context
aggregator against functional references written from official-weights.md §3.2, the base pair's new
tensors, the source layouts (sharded, .bin, hub cache) and the errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from official_format import SIZES, base_pair, official_checkpoint
from safetensors.torch import save_file

from pixarmesh.models.convert import NEW, import_weights, open_source
from pixarmesh.models.pretrained import from_pretrained
from pixarmesh.models.weights import WeightLoadError

TINY = Path(__file__).resolve().parents[2] / "configs/models/tiny.yaml"


@pytest.fixture(scope="module")
def official(tmp_path_factory):
    root = tmp_path_factory.mktemp("official")
    _, tensors = official_checkpoint(root / "src", seed=3)
    report = import_weights("edgerunner", root / "src", root / "run", config=TINY)
    model = from_pretrained(root / "run", pretrained_image_encoder=False).eval()
    return tensors, model, report, root


def _mha(q_in, kv_in, wq, bq, wk, bk, wv, bv, wo, bo, heads):
    """Multi-head attention from its formula: softmax(q k^T / sqrt(d_head)) v per head, then out_proj."""
    b, n, _ = q_in.shape
    q = (q_in @ wq.T + bq).view(b, n, heads, -1).transpose(1, 2)
    k = (kv_in @ wk.T + bk).view(b, kv_in.shape[1], heads, -1).transpose(1, 2)
    v = (kv_in @ wv.T + bv).view(b, kv_in.shape[1], heads, -1).transpose(1, 2)
    w = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(q.shape[-1]), dim=-1)
    return (w @ v).transpose(1, 2).reshape(b, n, -1) @ wo.T + bo


def reference_encoder(t, points, feat, uv):
    """EdgeRunnerPointEncoder with extra features (§3.2): one LN on the point features, none before `linear`."""
    e = "cond_encoder.encoder."
    proj = points @ t[e + "point_embed.basis"]  # (B, N, 24): x 2^k pi, then y, then z
    x = torch.cat([proj.sin(), proj.cos(), points], dim=-1) @ t[e + "point_embed.mlp.weight"].T + t[e + "point_embed.mlp.bias"]
    sampled = F.grid_sample(feat, uv[:, :, None], mode="bilinear", padding_mode="zeros", align_corners=False)[..., 0]
    x = x + sampled.transpose(1, 2) @ t[e + "extra_feat_proj.weight"].T + t[e + "extra_feat_proj.bias"]
    w = x.shape[-1]
    x = F.layer_norm(x, (w,), t[e + "ln.weight"], t[e + "ln.bias"])
    q = t[e + "query_embed"].expand(points.shape[0], -1, -1)
    a = e + "cross_att.att."
    h = F.layer_norm(q, (w,), t[e + "cross_att.ln1.weight"], t[e + "cross_att.ln1.bias"])
    q = q + _mha(h, x, *(t[f"{a}{p}_proj.{s}"] for p in ("q", "k", "v", "out") for s in ("weight", "bias")),
                 heads=SIZES["enc_heads"])
    h = F.layer_norm(q, (w,), t[e + "cross_att.ln2.weight"], t[e + "cross_att.ln2.bias"])
    val, gate = (h @ t[e + "cross_att.mlp.net.0.weight"].T + t[e + "cross_att.mlp.net.0.bias"]).chunk(2, dim=-1)
    q = q + (val * F.gelu(gate)) @ t[e + "cross_att.mlp.net.2.weight"].T + t[e + "cross_att.mlp.net.2.bias"]
    return q @ t[e + "linear.weight"].T + t[e + "linear.bias"]


def reference_context(t, z, s):
    """z + MHA(z, s, s) with nn.MultiheadAttention's packed in_proj (8 heads), no LayerNorm (§3.2 P8)."""
    c = "ctx_aggregator.cross_attn."
    wq, wk, wv = t[c + "in_proj_weight"].chunk(3)
    bq, bk, bv = t[c + "in_proj_bias"].chunk(3)
    return z + _mha(z, s, wq, bq, wk, bk, wv, bv, t[c + "out_proj.weight"], t[c + "out_proj.bias"], heads=8)


def test_point_encoder_equals_the_functional_reference(official):
    tensors, model, _, _ = official
    g = torch.Generator().manual_seed(0)
    points = torch.rand(2, 40, 3, generator=g) * 2 - 1
    uv = torch.rand(2, 40, 2, generator=g) * 2.4 - 1.2  # some outside the map: zeros padding matters
    feat = torch.randn(2, SIZES["image_channels"], 5, 7, generator=g)
    with torch.no_grad():
        got = model.point_encoder(points, None, feat, torch.tensor([1, 0]), uv)
        want = reference_encoder(tensors, points, feat[[1, 0]], uv)
    assert got.shape == (2, SIZES["latents"], SIZES["latent_dim"])
    assert (got - want).abs().max().item() < 1e-5


def test_context_aggregator_equals_the_functional_reference(official):
    tensors, model, _, _ = official
    g = torch.Generator().manual_seed(1)
    z = torch.randn(3, SIZES["latents"], SIZES["latent_dim"], generator=g)
    scene = torch.randn(2, SIZES["latents"], SIZES["latent_dim"], generator=g)
    index = torch.tensor([0, 1, 1])
    with torch.no_grad():
        got = model.context(z, scene, index)
    want = reference_context(tensors, z, scene[index])
    assert (got - want).abs().max().item() < 1e-5


def test_official_import_leaves_nothing_new_and_reports_every_tensor(official):
    tensors, model, report, root = official
    doc = json.loads((root / "run" / "import_report.json").read_text())
    assert doc["form"] == "pixarmesh"
    assert set(doc["source_tensors"]) == {f"decoder:{k}" for k in tensors}
    assert set(doc["model_tensors"]) == set(model.state_dict())
    assert not [k for k, e in doc["model_tensors"].items() if e["how"] == NEW]
    assert doc["source_tensors"]["decoder:cond_encoder.encoder.point_embed.basis"]["action"] == "dropped"
    assert doc["model_tensors"]["decoder.blocks.0.attn.qkv.weight"]["how"] == "concatenated"
    assert (root / "run" / "checkpoints" / "last" / "model.safetensors").is_file()


def test_base_pair_leaves_new_only_what_the_paper_adds(tmp_path):
    ref, dec, enc = base_pair(tmp_path, seed=4)
    report = import_weights("edgerunner", tmp_path / "decoder", tmp_path / "run", encoder=tmp_path / "encoder",
                            config=TINY)
    new = sorted(k for k, e in report.model.items() if e["how"] == NEW)
    assert new == sorted(["point_encoder.image_proj.weight", "point_encoder.image_proj.bias",
                          "context.attn.in_proj_weight", "context.attn.in_proj_bias",
                          "context.attn.out_proj.weight", "context.attn.out_proj.bias"])
    assert "rows 70..127 new" in report.model["decoder.wte.weight"]["detail"]  # <sep> = 70, then padding
    model = from_pretrained(tmp_path / "run", pretrained_image_encoder=False)
    assert torch.equal(model.decoder.wte.weight[:70], dec["model.decoder.embed_tokens.weight"])
    assert torch.equal(model.point_encoder.queries, enc["query_embed"][0])
    assert model.cfg.encoder_heads == SIZES["enc_heads"]  # from the encoder's config.json


def test_sharded_and_bin_sources_read_the_same(tmp_path, official):
    tensors = official[0]
    names = sorted(tensors)
    config = json.loads((official[3] / "src" / "config.json").read_text())
    sharded = tmp_path / "sharded"
    sharded.mkdir()
    halves = {"a.safetensors": names[::2], "b.safetensors": names[1::2]}
    for file, keys in halves.items():
        save_file({k: tensors[k].contiguous() for k in keys}, str(sharded / file))
    (sharded / "model.safetensors.index.json").write_text(json.dumps(
        {"weight_map": {k: f for f, ks in halves.items() for k in ks}}))
    binary = tmp_path / "bin"
    binary.mkdir()
    torch.save(tensors, binary / "pytorch_model.bin")
    for folder in (sharded, binary):
        (folder / "config.json").write_text(json.dumps(config))
        src = open_source(folder)
        assert sorted(src.tensors) == names
        assert all(torch.equal(src.tensors[k], tensors[k]) for k in names[:20])


def test_unrepresentable_config_names_the_field(tmp_path):
    official_checkpoint(tmp_path / "src")
    cfg = json.loads((tmp_path / "src" / "config.json").read_text())
    contradicting = (("vocab_size", cfg["vocab_size"] - 1), ("max_position_embeddings", cfg["max_position_embeddings"] + 1))
    for key, value in (("activation_function", "silu"), ("word_embed_proj_dim", 16), *contradicting):
        (tmp_path / "src" / "config.json").write_text(json.dumps({**cfg, key: value}))
        with pytest.raises(WeightLoadError, match=f"config.json: {key}="):
            import_weights("edgerunner", tmp_path / "src", tmp_path / "run", config=TINY)
        assert not (tmp_path / "run").exists()  # nothing half-written


def test_the_other_variants_checkpoint_names_the_right_command(tmp_path):
    from bpt_official_format import official_checkpoint as bpt_checkpoint

    bpt_checkpoint(tmp_path / "bpt")
    with pytest.raises(WeightLoadError, match="not an EdgeRunner decoder.*use import-weights bpt"):
        import_weights("edgerunner", tmp_path / "bpt", tmp_path / "r1", config=TINY)
    official_checkpoint(tmp_path / "er")
    with pytest.raises(WeightLoadError, match="not a BPT decoder.*use import-weights edgerunner"):
        import_weights("bpt", tmp_path / "er", tmp_path / "r2", config=TINY)


def test_a_count_in_config_json_must_be_a_positive_integer(tmp_path):
    official_checkpoint(tmp_path / "src")
    cfg = json.loads((tmp_path / "src" / "config.json").read_text())
    for key, value in (("hidden_size", -32), ("hidden_size", 32.5), ("num_attention_heads", 0), ("ffn_dim", "big")):
        (tmp_path / "src" / "config.json").write_text(json.dumps({**cfg, key: value}))
        with pytest.raises(WeightLoadError, match=f"config.json has {key}={value!r}, expected a positive integer"):
            import_weights("edgerunner", tmp_path / "src", tmp_path / "run", config=TINY)


def test_missing_hub_id_says_how_to_download_it(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "empty_cache"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(WeightLoadError, match="huggingface-cli download zx1239856/edgerunner"):
        open_source("zx1239856/edgerunner")
    (tmp_path / "nothing").mkdir()
    with pytest.raises(WeightLoadError, match="no weights: expected model.safetensors"):
        open_source(tmp_path / "nothing")


def test_hub_id_resolves_through_the_local_cache(tmp_path, monkeypatch):
    ref, _ = official_checkpoint(tmp_path / "src")
    snap = tmp_path / "cache" / "models--someone--tiny-er" / "snapshots" / ("0" * 40)
    snap.mkdir(parents=True)
    for f in ("config.json", "model.safetensors"):
        (snap / f).write_bytes((tmp_path / "src" / f).read_bytes())
    (snap.parent.parent / "refs").mkdir()
    (snap.parent.parent / "refs" / "main").write_text("0" * 40)
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "cache"))
    import huggingface_hub.constants as hc

    monkeypatch.setattr(hc, "HF_HUB_CACHE", str(tmp_path / "cache"))
    src = open_source("someone/tiny-er")
    assert src.config["hidden_size"] == SIZES["width"] and "lm_head.weight" in src.tensors


def test_cli_errors_are_one_line_naming_the_problem(tmp_path, capsys):
    from pixarmesh.cli import main

    assert main(["import-weights", "meshgpt", str(tmp_path), "--out", str(tmp_path / "run")]) == 2
    assert "unknown variant 'meshgpt'; known: edgerunner" in capsys.readouterr().err
    assert main(["import-weights", "edgerunner", str(tmp_path / "missing"), "--out", str(tmp_path / "run")]) == 2
    assert "no such file or folder" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
