"""Importing tiny BPT checkpoints in the official layouts: the Michelangelo encoder, the context
aggregator and the condition projector against functional references written from
official-weights.md §3.4 (M1-M5, M7) and §3.3 B10, the three source forms (PixARMesh-BPT, the base
pair, upstream BPT's ``{'model': ...}`` file), the report's entries and the errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from bpt_official_format import (
    SIZES,
    base_pair,
    bpt_config,
    n_codes,
    official_checkpoint,
    padded_rows,
    upstream_file,
)

from pixarmesh.models.convert import NEW, import_weights
from pixarmesh.models.pretrained import from_pretrained
from pixarmesh.models.weights import WeightLoadError

TINY = Path(__file__).resolve().parents[2] / "configs/toy/bpt_tiny.yaml"
M = "cond_encoder.encoder.encoder."
HEADS = SIZES["enc_heads"]


@pytest.fixture(scope="module")
def official(tmp_path_factory):
    root = tmp_path_factory.mktemp("official")
    _, tensors = official_checkpoint(root / "src", seed=3)
    report = import_weights("bpt", root / "src", root / "run", config=TINY)
    model = from_pretrained(root / "run", pretrained_image_encoder=False).eval()
    return tensors, model, report, root


def _ln(x, t, name):
    return F.layer_norm(x, (x.shape[-1],), t[name + ".weight"], t[name + ".bias"])


def _lin(x, t, name, bias=True):
    return F.linear(x, t[name + ".weight"], t[name + ".bias"] if bias else None)


def _heads_attention(q, k, v):
    """Michelangelo's QKVMultihead(Cross)Attention on (B, T, H, hd): q and k each scaled by hd^-1/4."""
    scale = q.shape[-1] ** -0.25
    w = torch.softmax(torch.einsum("bthc,bshc->bhts", q * scale, k * scale), dim=-1)
    return torch.einsum("bhts,bshc->bthc", w, v).flatten(2)


def _mlp(x, t, name):
    return _lin(F.gelu(_lin(x, t, name + ".c_fc")), t, name + ".c_proj")  # plain GELU MLP (M4)


def reference_encoder(t, points, normals, sampled):
    """The Michelangelo CrossAttentionEncoder with extra features (M1-M5): 257-style latents after ln_post."""
    freqs = 2.0 ** torch.arange(SIZES["freqs"])  # M1: no pi
    ang = (points[..., None] * freqs).flatten(-2)  # per axis, all frequencies
    data = _lin(torch.cat([points, ang.sin(), ang.cos(), normals], dim=-1), t, M + "input_proj")
    data = data + _lin(sampled, t, M + "extra_feat_proj")  # M2: added straight after input_proj
    b, n, _ = data.shape
    x = t[M + "query"].expand(b, -1, -1)
    c = M + "cross_attn."
    q = _lin(_ln(x, t, c + "ln_1"), t, c + "attn.c_q", bias=False).view(b, x.shape[1], HEADS, -1)
    kv = _lin(_ln(data, t, c + "ln_2"), t, c + "attn.c_kv", bias=False).view(b, n, HEADS, -1)  # M3: per head [k | v]
    k, v = kv.split(kv.shape[-1] // 2, dim=-1)
    x = x + _lin(_heads_attention(q, k, v), t, c + "attn.c_proj")
    x = x + _mlp(_ln(x, t, c + "ln_3"), t, c + "mlp")
    for i in range(SIZES["enc_layers"]):
        r = f"{M}self_attn.resblocks.{i}."
        qkv = _lin(_ln(x, t, r + "ln_1"), t, r + "attn.c_qkv", bias=False).view(b, x.shape[1], HEADS, -1)
        q, k, v = qkv.split(qkv.shape[-1] // 3, dim=-1)  # M3: per head [q | k | v]
        x = x + _lin(_heads_attention(q, k, v), t, r + "attn.c_proj")
        x = x + _mlp(_ln(x, t, r + "ln_2"), t, r + "mlp")
    return _ln(x, t, M + "ln_post")  # M5: no projection


def reference_condition(t, z, z_scene):
    """ContextAggregator on latents 1.. (M7: 8 heads, residual, no LN), then MicheProjectorBPT (B10)."""
    c = "ctx_aggregator.cross_attn."
    lat, ctx = z[:, 1:], z_scene[:, 1:]
    agg = lat + F.multi_head_attention_forward(
        lat.transpose(0, 1), ctx.transpose(0, 1), ctx.transpose(0, 1), lat.shape[-1], 8, t[c + "in_proj_weight"],
        t[c + "in_proj_bias"], None, None, False, 0.0, t[c + "out_proj.weight"], t[c + "out_proj.bias"],
        need_weights=False)[0].transpose(0, 1)
    return torch.cat([_lin(z[:, :1], t, "projector.cond_head_proj"), _lin(agg, t, "projector.cond_proj")], dim=1)


def test_michelangelo_encoder_equals_the_functional_reference(official):
    tensors, model, _, _ = official
    g = torch.Generator().manual_seed(0)
    points, normals = torch.rand(2, 40, 3, generator=g) * 2 - 1, F.normalize(torch.randn(2, 40, 3, generator=g), dim=-1)
    uv = torch.rand(2, 40, 2, generator=g) * 2.4 - 1.2  # some outside the map: zeros padding
    feat = torch.randn(2, SIZES["image_channels"], 5, 7, generator=g)
    sampled = F.grid_sample(feat[[1, 0]], uv[:, :, None], mode="bilinear", padding_mode="zeros",
                            align_corners=False)[..., 0].transpose(1, 2)
    with torch.no_grad():
        got = model.point_encoder(points, normals, feat, torch.tensor([1, 0]), uv)
        want = reference_encoder(tensors, points, normals, sampled)
    assert got.shape == want.shape == (2, SIZES["latents"], SIZES["enc_width"])
    delta = (got - want).abs().max().item()
    print(f"\nMichelangelo encoder |delta| = {delta:.2e}")
    assert delta < 1e-5


def test_aggregated_and_projected_condition_equals_the_reference(official):
    tensors, model, _, _ = official
    g = torch.Generator().manual_seed(1)
    z, z_scene = torch.randn(3, SIZES["latents"], SIZES["enc_width"], generator=g), torch.randn(
        2, SIZES["latents"], SIZES["enc_width"], generator=g)
    index = torch.tensor([0, 1, 1])
    with torch.no_grad():
        got = model.decoder.project_condition(model.context(z, z_scene, index))
        want = reference_condition(tensors, z, z_scene[index])
    assert got.shape == (3, SIZES["latents"], SIZES["width"])
    assert (got - want).abs().max().item() < 1e-6 * want.abs().max().item()  # fp32 rounding at |values| ~ 20


def test_report_of_a_pixarmesh_bpt_import(official):
    tensors, _, report, root = official
    data = json.loads((root / "run" / "import_report.json").read_text())
    assert data["form"] == "pixarmesh" and not [k for k, e in report.model.items() if e["how"] == NEW]
    dropped = {k.split(":", 1)[1]: e["why"] for k, e in report.source.items() if e["action"] == "dropped"}
    assert set(dropped) == {k for k in tensors if k.startswith(("cond_encoder.encoder.pre_kl", "cond_encoder.encoder.post_kl",
                                                                   "cond_encoder.encoder.transformer."))}
    assert all("unused" in why or "ignored" in why for why in dropped.values())
    assert set(report.source) == {f"decoder:{k}" for k in tensors}  # every source tensor accounted for
    wte = report.model["decoder.wte.weight"]
    assert wte["how"] == "folded" and wte["from"] == ["decoder:" + k for k in
                                                      ("token_embed.weight", "block_embed", "offset_embed", "sp_block_embed", "sos_token")]
    zero = sorted(k for k, e in report.model.items() if e["how"] == "zero-filled")
    assert zero == sorted(["point_encoder.cross.attn.in_proj_bias"] +
                          [f"point_encoder.layers.{i}.attn.in_proj_bias" for i in range(SIZES["enc_layers"])])
    assert report.source["decoder:" + M + "self_attn.resblocks.0.attn.c_qkv.weight"]["action"] == "permuted"
    assert data["counts"]["model_by_origin"] == {"from source": len(report.model) - len(zero), "zero-filled": len(zero)}


def test_folded_rows_are_the_official_input_vectors(official):
    tensors, model, _, _ = official
    tok, wte, wpe = model.tokenizer, model.decoder.wte.weight, model.decoder.wpe.weight
    te = tensors["token_embed.weight"]
    assert torch.equal(wte[tok.bos_id], tensors["sos_token"]) and torch.equal(wpe[0], torch.zeros_like(wpe[0]))
    assert torch.equal(wpe[1:], tensors["abs_pos_emb.weight"])
    assert torch.allclose(wte[3], te[3] + tensors["block_embed"][0])
    assert torch.allclose(wte[tok.offset_base + 5], te[tok.offset_base + 5] + tensors["offset_embed"][0])
    assert torch.allclose(wte[tok.patch_base], te[tok.patch_base] + tensors["sp_block_embed"][0])
    assert torch.equal(wte[tok.eos_id], te[tok.eos_id]) and torch.equal(wte[tok.sep_id], te[tok.sep_id])


BASE_NEW = sorted(["point_encoder.image_proj.weight", "point_encoder.image_proj.bias", "context.attn.in_proj_weight",
                   "context.attn.in_proj_bias", "context.attn.out_proj.weight", "context.attn.out_proj.bias"])


def test_base_pair_leaves_new_only_the_papers_additions(tmp_path):
    _, dec, enc = base_pair(tmp_path, seed=4)
    report = import_weights("bpt", tmp_path / "decoder", tmp_path / "run", encoder=tmp_path / "encoder", config=TINY)
    assert report.form == "base"
    assert sorted(k for k, e in report.model.items() if e["how"] == NEW) == BASE_NEW
    model = from_pretrained(tmp_path / "run", pretrained_image_encoder=False)
    tok = model.tokenizer
    assert "rows 4225..4287 but 4226 new" in report.model["decoder.wte.weight"]["detail"]
    assert torch.equal(model.decoder.wte.weight[tok.bos_id], dec["sos_token"])
    assert torch.equal(model.decoder.lm_head.bias[: n_codes()], dec["to_logits.bias"])
    assert torch.equal(model.point_encoder.queries, enc["encoder.query"])
    dropped = sorted(k for k, e in report.source.items() if e["action"] == "dropped")
    assert dropped == sorted(f"encoder:{k}" for k in enc if not k.startswith("encoder."))
    assert model.cfg.encoder_heads == HEADS and model.full_config.data.point_normals
    assert report.settings["fourier_include_pi"] == {"value": False, "from": "encoder config.json include_pi"}


def test_upstream_pt_file_imports_and_drops_the_unused(tmp_path):
    _, sd = upstream_file(tmp_path / "bpt.pt", seed=5)
    report = import_weights("bpt", tmp_path / "bpt.pt", tmp_path / "run", config=TINY)
    assert report.form == "upstream"
    assert sorted(k for k, e in report.model.items() if e["how"] == NEW) == BASE_NEW
    dropped = {k.split(":", 1)[1]: e["why"] for k, e in report.source.items() if e["action"] == "dropped"}
    assert "CLIP" in dropped.pop("conditioner.point_encoder.model.logit_scale")
    assert set(dropped) == {k for k in sd if k.startswith("conditioner.point_encoder.model.shape_model.")
                            and not k.startswith("conditioner.point_encoder.model.shape_model.encoder.")}
    assert set(report.source) == {f"decoder:{k}" for k in sd}
    model = from_pretrained(tmp_path / "run", pretrained_image_encoder=False)
    assert torch.equal(model.decoder.cond_head_proj.weight, sd["conditioner.cond_head_proj.weight"])
    assert any("no config.json" in n for n in report.notes)


def test_errors_name_the_field_or_the_missing_part(tmp_path):
    _, dec, _ = base_pair(tmp_path, seed=6)
    with pytest.raises(WeightLoadError, match="--encoder"):
        import_weights("bpt", tmp_path / "decoder", tmp_path / "r1", config=TINY)
    cfg = json.loads((tmp_path / "decoder" / "config.json").read_text())
    (tmp_path / "decoder" / "config.json").write_text(json.dumps(dict(cfg, num_attention_heads=8)))
    with pytest.raises(WeightLoadError, match="num_attention_heads=8"):
        import_weights("bpt", tmp_path / "decoder", tmp_path / "r2", encoder=tmp_path / "encoder", config=TINY)
    (tmp_path / "decoder" / "config.json").write_text(json.dumps(dict(cfg, do_layer_norm_before=False)))
    with pytest.raises(WeightLoadError, match="do_layer_norm_before=False"):
        import_weights("bpt", tmp_path / "decoder", tmp_path / "r3", encoder=tmp_path / "encoder", config=TINY)
    torch.save({"model": {"a": 1}}, tmp_path / "bad.pt")
    with pytest.raises(WeightLoadError, match=r"bad\.pt: not a state dict"):
        import_weights("bpt", tmp_path / "bad.pt", tmp_path / "r4", config=TINY)
    with pytest.raises(WeightLoadError, match="not a BPT decoder"):
        from official_format import official_checkpoint as edgerunner_checkpoint

        edgerunner_checkpoint(tmp_path / "er")
        import_weights("bpt", tmp_path / "er", tmp_path / "r5", config=TINY)
    assert bpt_config(padded_rows())["block_size"] == SIZES["block"]  # the fixture's sizes drive the tokenizer
