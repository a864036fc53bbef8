"""Tiny checkpoints in the released BPT layouts, with the official tensor names, for importer tests.

The decoder is a real `x_transformers.Decoder` (1.26.6) built with the official call of
official-weights.md §4 (``cross_attn_num_mem_kv=4``, ``ff_glu=True``, ``attn_qk_norm=True``; dim_head
stays x-transformers' 64), plus random ``token_embed``, ``abs_pos_emb``, ``sos_token``, the
block/offset/special-block vectors, ``to_logits`` (with bias) and the projector. The Michelangelo
encoder tensors are random, per-head packed as the official ``c_qkv`` / ``c_kv`` rows.

- `official_checkpoint(folder)`: a PixARMesh-BPT folder (``config.json`` of a BPTConfig +
  ``model.safetensors``, vocabulary padded to a multiple of 64, encoder with ``extra_feat_proj``,
  ``ctx_aggregator``, and the unused VAE tensors ``pre_kl`` / ``post_kl`` / ``transformer.*``);
- `base_pair(root)`: ``decoder/`` (codes + <eos> rows, no <sep>) and ``encoder/`` (root names);
- `upstream_file(path)`: upstream BPT's ``{'model': state_dict}`` ``.pt`` with ``conditioner.*`` keys.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors.torch import save_file

# block 4 x offset 16 per axis (resolution 64, configs/toy/bpt_tiny.yaml): ids 0..63 blocks,
# 64..4159 offsets, 4160..4223 patch-start blocks, <eos> 4224; the project adds <sep>, <bos>, <pad>
SIZES = dict(width=64, depth=2, heads=4, mem=4, block=4, offset=16, positions=96, latents=9, enc_width=64,
             enc_heads=4, enc_layers=2, freqs=8, image_channels=32, vae_layers=2)
ENC = "cond_encoder.encoder."


def n_codes(s: dict = SIZES) -> int:
    """Ids of codes + <eos> (upstream BPT's vocabulary)."""
    return 2 * s["block"] ** 3 + s["offset"] ** 3 + 1


def padded_rows(s: dict = SIZES) -> int:
    vocab = n_codes(s) + 3  # + <sep>, <bos>, <pad> of the project's tokenizer
    return -(-vocab // 64) * 64


def xt_decoder(s: dict = SIZES, seed: int = 0):
    from x_transformers import Decoder

    torch.manual_seed(seed)
    dec = Decoder(dim=s["width"], depth=s["depth"], heads=s["heads"], attn_flash=False, attn_dropout=0.0,
                  ff_dropout=0.0, cross_attend=True, cross_attn_dim_context=s["width"],
                  cross_attn_num_mem_kv=s["mem"], ff_glu=True, attn_qk_norm=True).eval()
    with torch.no_grad():  # LayerNorms away from the identity, so a wrong placement shows
        for name, p in dec.named_parameters():
            if name.endswith(("0.0.weight", "final_norm.weight")):
                p.copy_(1 + 0.3 * torch.randn_like(p))
            elif name.endswith(("0.0.bias", "final_norm.bias")):
                p.copy_(0.2 * torch.randn_like(p))
    return dec


def decoder_tensors(dec, rows: int, seed: int, s: dict = SIZES) -> dict[str, torch.Tensor]:
    """The BPTModel decoder-side tensors around an x-transformers `dec`, with `rows` vocabulary rows."""
    g = torch.Generator().manual_seed(seed + 1)
    w = s["width"]

    def r(*shape, scale=0.3):
        return torch.randn(*shape, generator=g) * scale

    t = {"decoder." + k: v.detach().clone() for k, v in dec.state_dict().items()}
    t.update({"token_embed.weight": r(rows, w), "abs_pos_emb.weight": r(s["positions"], w), "sos_token": r(w),
              "block_embed": r(1, w), "offset_embed": r(1, w), "sp_block_embed": r(1, w),
              "to_logits.weight": r(rows, w, scale=0.2), "to_logits.bias": r(rows, scale=0.2),
              "projector.cond_head_proj.weight": r(w, s["enc_width"]), "projector.cond_head_proj.bias": r(w, scale=0.1),
              "projector.cond_proj.weight": r(w, s["enc_width"]), "projector.cond_proj.bias": r(w, scale=0.1)})
    return t


def _resblock(r, prefix: str, w: int) -> dict[str, torch.Tensor]:
    return {f"{prefix}attn.c_qkv.weight": r(3 * w, w), f"{prefix}attn.c_proj.weight": r(w, w),
            f"{prefix}attn.c_proj.bias": r(w, scale=0.1), f"{prefix}ln_1.weight": 1 + r(w), f"{prefix}ln_1.bias": r(w),
            f"{prefix}ln_2.weight": 1 + r(w), f"{prefix}ln_2.bias": r(w), f"{prefix}mlp.c_fc.weight": r(4 * w, w),
            f"{prefix}mlp.c_fc.bias": r(4 * w, scale=0.1), f"{prefix}mlp.c_proj.weight": r(w, 4 * w),
            f"{prefix}mlp.c_proj.bias": r(w, scale=0.1)}


def encoder_tensors(seed: int, extra: bool, vae: bool, s: dict = SIZES) -> dict[str, torch.Tensor]:
    """Root-named Michelangelo PointCloudEncoder tensors (the miche-encoder-bpt layout)."""
    w = s["enc_width"]
    g = torch.Generator().manual_seed(seed)

    def r(*shape, scale=0.25):
        return torch.randn(*shape, generator=g) * scale

    e = "encoder."
    t = {e + "query": r(s["latents"], w), e + "input_proj.weight": r(w, 6 * s["freqs"] + 6),
         e + "input_proj.bias": r(w, scale=0.1), e + "cross_attn.attn.c_q.weight": r(w, w),
         e + "cross_attn.attn.c_kv.weight": r(2 * w, w), e + "cross_attn.attn.c_proj.weight": r(w, w),
         e + "cross_attn.attn.c_proj.bias": r(w, scale=0.1), e + "cross_attn.mlp.c_fc.weight": r(4 * w, w),
         e + "cross_attn.mlp.c_fc.bias": r(4 * w, scale=0.1), e + "cross_attn.mlp.c_proj.weight": r(w, 4 * w),
         e + "cross_attn.mlp.c_proj.bias": r(w, scale=0.1), e + "ln_post.weight": 1 + r(w), e + "ln_post.bias": r(w)}
    for ln in ("ln_1", "ln_2", "ln_3"):
        t[f"{e}cross_attn.{ln}.weight"], t[f"{e}cross_attn.{ln}.bias"] = 1 + r(w), r(w)
    for i in range(s["enc_layers"]):
        t.update(_resblock(r, f"{e}self_attn.resblocks.{i}.", w))
    if extra:
        t[e + "extra_feat_proj.weight"], t[e + "extra_feat_proj.bias"] = r(w, s["image_channels"]), r(w, scale=0.1)
    if vae:  # no_decoder=False: the VAE path, computed but unused
        t.update({"pre_kl.weight": r(16, w), "pre_kl.bias": r(16), "post_kl.weight": r(w, 8), "post_kl.bias": r(w)})
        for i in range(s["vae_layers"]):
            t.update(_resblock(r, f"transformer.resblocks.{i}.", w))
    return t


def context_tensors(seed: int, s: dict = SIZES) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    d = s["enc_width"]
    c = "ctx_aggregator.cross_attn."
    return {c + "in_proj_weight": torch.randn(3 * d, d, generator=g) * 0.3,
            c + "in_proj_bias": torch.randn(3 * d, generator=g) * 0.1,
            c + "out_proj.weight": torch.randn(d, d, generator=g) * 0.3,
            c + "out_proj.bias": torch.randn(d, generator=g) * 0.1}


def bpt_config(rows: int, s: dict = SIZES) -> dict:
    """The BPTConfig config.json fields (OFF:src/models/bpt.py)."""
    return {"model_type": "bpt", "vocab_size": rows, "hidden_size": s["width"], "num_hidden_layers": s["depth"],
            "ffn_dim": 4 * s["width"], "max_position_embeddings": s["positions"], "do_layer_norm_before": True,
            "dropout": 0.0, "attention_dropout": 0.0, "num_attention_heads": s["heads"],
            "cross_attn_num_mem_kv": s["mem"], "block_size": s["block"], "offset_size": s["offset"], "ff_glu": True,
            "num_mem_kv": 4, "pad_token_id": -1, "eos_token_id": n_codes(s) - 1, "with_ctx_pc": True}


def _write(folder: Path, tensors: dict, config: dict | None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous() for k, v in tensors.items()}, str(folder / "model.safetensors"))
    if config is not None:
        (folder / "config.json").write_text(json.dumps(config))
    return folder


def official_checkpoint(folder: Path, seed: int = 0, s: dict = SIZES):
    """A tiny PixARMesh-BPT folder; returns (the x-transformers decoder, all written tensors)."""
    dec = xt_decoder(s, seed)
    rows = padded_rows(s)
    t = decoder_tensors(dec, rows, seed, s)
    t.update({ENC + k: v for k, v in encoder_tensors(seed + 2, extra=True, vae=True, s=s).items()})
    t.update(context_tensors(seed + 3, s))
    _write(folder, t, bpt_config(rows, s))
    return dec, t


def base_pair(root: Path, seed: int = 0, s: dict = SIZES):
    """decoder/ (codes + <eos> rows, no projector-free parts missing) + encoder/; returns (dec, dec tensors, enc tensors)."""
    dec = xt_decoder(s, seed)
    t = decoder_tensors(dec, n_codes(s), seed, s)
    enc = encoder_tensors(seed + 2, extra=False, vae=True, s=s)
    _write(root / "decoder", t, bpt_config(n_codes(s), s))
    _write(root / "encoder", enc, {"model_type": "pointcloud-encoder", "num_latents": s["latents"] - 1,
                                   "width": s["enc_width"], "heads": s["enc_heads"], "num_freqs": s["freqs"],
                                   "include_pi": False, "qkv_bias": False, "use_ln_post": True, "no_decoder": False})
    return dec, t, enc


def upstream_file(path: Path, seed: int = 0, s: dict = SIZES):
    """Upstream BPT's ``{'model': state_dict}`` file; returns (dec, the state dict)."""
    dec = xt_decoder(s, seed)
    t = decoder_tensors(dec, n_codes(s), seed, s)
    sd = {k.replace("projector.", "conditioner."): v for k, v in t.items()}
    sd.update({"conditioner.point_encoder.model.shape_model." + k: v
               for k, v in encoder_tensors(seed + 2, extra=False, vae=True, s=s).items()})
    sd["conditioner.point_encoder.model.logit_scale"] = torch.tensor(2.5)  # a CLIP-aligned module's tensor
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"model": sd, "version": "1.0"}, path)
    return dec, sd
