"""Tiny checkpoints in the released EdgeRunner layouts, with the official tensor names, for importer tests.

`official_checkpoint(folder, pre_ln, ...)` writes a PixARMesh-EdgeRunner folder (`config.json` of an
OPT decoder + `model.safetensors` with ``model.decoder.*``, ``lm_head``, ``embed_num_face``,
``projector.*``, ``cond_encoder.encoder.*``, ``ctx_aggregator.*``) and returns the transformers
`OPTForCausalLM` reference plus the other tensors. The OPT position table is written as the official
code stores it: without HF's offset of 2 (official row p = HF row p + 2). `base_pair` writes the
base form instead: the decoder folder (vocabulary without <sep>) and the encoder folder (root names,
no extra_feat_proj).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch
from safetensors.torch import save_file

SIZES = dict(width=32, layers=2, heads=4, latents=8, latent_dim=16, enc_width=32, enc_heads=4, image_channels=32,
             max_seq_len=64, rows=128, freqs=8)
# the sizes of configs/models/tiny.yaml, so an import loads into the toy world's training config
TINY_PRESET = dict(SIZES, width=64, latents=16, enc_width=64, max_seq_len=2048)


def opt_reference(pre_ln: bool, rows: int, positions: int, seed: int = 0, s: dict = SIZES):
    from transformers import OPTConfig, OPTForCausalLM

    cfg = OPTConfig(vocab_size=rows, hidden_size=s["width"], ffn_dim=4 * s["width"], num_hidden_layers=s["layers"],
                    num_attention_heads=s["heads"], max_position_embeddings=positions, do_layer_norm_before=pre_ln,
                    activation_function="relu", word_embed_proj_dim=s["width"], enable_bias=True,
                    layer_norm_elementwise_affine=True, dropout=0.0, attention_dropout=0.0, pad_token_id=0,
                    bos_token_id=1, eos_token_id=2, tie_word_embeddings=False)
    torch.manual_seed(seed)
    model = OPTForCausalLM(cfg).eval()
    with torch.no_grad():  # LayerNorms away from the identity, so a wrong placement shows
        for name, p in model.named_parameters():
            if "layer_norm" in name:
                p.copy_(torch.randn_like(p) * 0.3 + (1.0 if name.endswith("weight") else 0.0))
    return model


def basis(freqs: int) -> torch.Tensor:
    b = torch.zeros(3, 3 * freqs)
    for a in range(3):
        b[a, a * freqs:(a + 1) * freqs] = (2.0 ** torch.arange(freqs)) * math.pi
    return b


def encoder_tensors(seed: int, extra: bool, s: dict = SIZES) -> dict[str, torch.Tensor]:
    """Root-named EdgeRunnerPointEncoder tensors (the edgerunner-pc-encoder layout)."""
    w, f = s["enc_width"], s["freqs"]
    g = torch.Generator().manual_seed(seed)

    def r(*shape, scale=0.2):
        return torch.randn(*shape, generator=g) * scale

    t = {"query_embed": r(1, s["latents"], w), "point_embed.basis": basis(f), "point_embed.mlp.weight": r(w, 6 * f + 3),
         "point_embed.mlp.bias": r(w), "ln.weight": 1 + r(w), "ln.bias": r(w),
         "cross_att.ln1.weight": 1 + r(w), "cross_att.ln1.bias": r(w),
         "cross_att.ln2.weight": 1 + r(w), "cross_att.ln2.bias": r(w),
         "cross_att.mlp.net.0.weight": r(8 * w, w), "cross_att.mlp.net.0.bias": r(8 * w),
         "cross_att.mlp.net.2.weight": r(w, 4 * w), "cross_att.mlp.net.2.bias": r(w),
         "linear.weight": r(s["latent_dim"], w), "linear.bias": r(s["latent_dim"])}
    for p in ("q", "k", "v", "out"):
        t[f"cross_att.att.{p}_proj.weight"] = r(w, w)
        t[f"cross_att.att.{p}_proj.bias"] = r(w)
    if extra:
        t["extra_feat_proj.weight"] = r(w, s["image_channels"])
        t["extra_feat_proj.bias"] = r(w)
    return t


def decoder_tensors(ref, seed: int, projector: bool = True, s: dict = SIZES) -> dict[str, torch.Tensor]:
    """ShapeOPT decoder tensors: HF OPT's, positions without the offset, plus face table and projector."""
    t = {k: v.detach().clone() for k, v in ref.state_dict().items()}
    t["model.decoder.embed_positions.weight"] = t["model.decoder.embed_positions.weight"][2:].clone()
    g = torch.Generator().manual_seed(seed + 1)
    t["embed_num_face.weight"] = torch.randn(10, s["width"], generator=g) * 0.3
    if projector:
        t["projector.cond_proj.weight"] = torch.randn(s["width"], s["latent_dim"], generator=g) * 0.3
        t["projector.cond_proj.bias"] = torch.randn(s["width"], generator=g) * 0.1
        t["projector.cond_norm.weight"] = 1 + torch.randn(s["width"], generator=g) * 0.2
        t["projector.cond_norm.bias"] = torch.randn(s["width"], generator=g) * 0.1
    return t


def _write(folder: Path, tensors: dict, config: dict | None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous() for k, v in tensors.items()}, str(folder / "model.safetensors"))
    if config is not None:
        (folder / "config.json").write_text(json.dumps(config))
    return folder


def official_checkpoint(folder: Path, pre_ln: bool = False, seed: int = 0, s: dict = SIZES):
    """A tiny PixARMesh-EdgeRunner folder; returns (the OPT reference, all written tensors)."""
    positions = s["latents"] + 1 + s["max_seq_len"]
    ref = opt_reference(pre_ln, s["rows"], positions, seed, s)
    t = decoder_tensors(ref, seed, s=s)
    t.update({"cond_encoder.encoder." + k: v for k, v in encoder_tensors(seed + 2, extra=True, s=s).items()})
    g = torch.Generator().manual_seed(seed + 3)
    d = s["latent_dim"]
    t["ctx_aggregator.cross_attn.in_proj_weight"] = torch.randn(3 * d, d, generator=g) * 0.3
    t["ctx_aggregator.cross_attn.in_proj_bias"] = torch.randn(3 * d, generator=g) * 0.1
    t["ctx_aggregator.cross_attn.out_proj.weight"] = torch.randn(d, d, generator=g) * 0.3
    t["ctx_aggregator.cross_attn.out_proj.bias"] = torch.randn(d, generator=g) * 0.1
    if pre_ln:
        assert "model.decoder.final_layer_norm.weight" in t  # HF OPT's pre-LN tree has the final norm
    _write(folder, t, {**ref.config.to_dict(), "model_type": "shape-opt", "with_ctx_pc": True})  # ShapeOPTConfig's
    return ref, t


def base_pair(root: Path, seed: int = 0, vocab: int = 70, s: dict = SIZES):
    """The base form: decoder folder (vocabulary `vocab`, no <sep>) + encoder folder; returns (ref, dec, enc)."""
    positions = s["latents"] + 1 + s["max_seq_len"]
    ref = opt_reference(False, vocab, positions, seed, s)
    dec = decoder_tensors(ref, seed, s=s)
    enc = encoder_tensors(seed + 2, extra=False, s=s)
    _write(root / "decoder", dec, ref.config.to_dict())
    _write(root / "encoder", enc, {"model_type": "EdgeRunnerPointEncoder", "hidden_dim": s["enc_width"],
                                    "num_heads": s["enc_heads"], "latent_size": s["latents"],
                                    "latent_dim": s["latent_dim"]})
    return ref, dec, enc
