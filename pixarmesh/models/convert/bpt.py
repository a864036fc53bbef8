"""The released BPT-variant weights -> this project's `PixARMesh` state dict.

Three source forms, recognised by their tensor names (``official_keys.txt`` trees (b) and (d)):

- ``pixarmesh``: a PixARMesh-BPT checkpoint (HF `BPTModel`: ``token_embed``, ``abs_pos_emb``,
  ``sos_token``, the block/offset/special-block vectors, ``decoder.*`` (x-transformers 1.26.6),
  ``to_logits``, ``projector.*``, ``cond_encoder.encoder.encoder.*`` with ``extra_feat_proj``,
  ``ctx_aggregator.*``): every model tensor has a source;
- ``base``: the BPT base pair, the decoder folder (``zx1239856/bpt-8-16-500m``) plus the
  Michelangelo encoder folder (``zx1239856/miche-encoder-bpt``, root names ``encoder.query`` ...);
- ``upstream``: upstream BPT's ``.pt`` file (``{'model': state_dict}``, read by `source.py`) with
  ``conditioner.point_encoder.model.shape_model.*`` and ``conditioner.cond_{head_,}proj``, no config.

Names are first brought to the PixARMesh-BPT ones (`canonical_name`), then `map_tensors` fills the
model. BPT's start vector and its id-range vectors become rows of the token table, exactly
(official-weights.md §3.3 B7, B8): the model's sequence starts with ``<bos>`` at position 0, so

    wte[bos] = sos_token,  wpe[0] = 0,  wpe[p] = abs_pos_emb[p - 1] (p >= 1),
    wte[id] = token_embed[id] + block_embed (block ids), + offset_embed (offset ids),
              + sp_block_embed (patch-start ids),

which gives every input position the vector the official model adds there. Folding keeps one
embedding path (and the KV cache) for both variants; the function is the official one, and so is
the function class a fine-tune can reach (token_embed + a shared vector is no more than one free row
per id); only the optimiser's steps differ, as the shared vectors' gradients are no longer pooled
over their id range. The Michelangelo attention rows are regrouped from per head [q|k|v] ([k|v]) to
``nn.MultiheadAttention``'s [q; k; v]; its absent q/k/v biases are zero-filled (exact). The VAE part
of the encoder (``pre_kl``, ``post_kl``, ``transformer.*``) and any geometry decoder or CLIP-aligned
module of the upstream conditioner are dropped and listed. A base import leaves new exactly what the
paper adds to the base: the image-feature projection, the context aggregator and the ``<sep>`` row.
"""

from __future__ import annotations

import dataclasses
import re

import torch

from pixarmesh.models.convert.common import (
    ENC,
    CanonicalView,
    Mapper,
    check_rows,
    complete,
    map_context,
    rename,
    resolve_model_config,
    source_form,
)
from pixarmesh.models.convert.report import ImportReport
from pixarmesh.models.decoder import padded_vocab
from pixarmesh.models.weights import WeightLoadError

__all__ = ["detect_form", "canonical_name", "prepare_config", "model_settings", "map_tensors", "convert",
           "OFFICIAL_SETTINGS"]

MICHE = ENC + "encoder."  # the Michelangelo PointCloudEncoder's CrossAttentionEncoder inside PixARMesh-BPT
UPSTREAM = (("conditioner.point_encoder.model.shape_model.", ENC), ("conditioner.cond_head_proj.", "projector.cond_head_proj."),
            ("conditioner.cond_proj.", "projector.cond_proj."))
UNUSED = {ENC + "pre_kl.": "the VAE's KL projection (Michelangelo pre_kl): computed but unused by PixARMesh-BPT",
          ENC + "post_kl.": "the VAE's KL projection (Michelangelo post_kl): computed but unused by PixARMesh-BPT",
          ENC + "transformer.": "the VAE decoder transformer: its decoded latents are ignored (MicheProjectorBPT)",
          ENC + "geo_decoder.": "Michelangelo's geometry decoder: not part of the condition",
          "conditioner.point_encoder.": "the upstream conditioner's CLIP-aligned module: not part of the condition"}
MODEL_TYPES = ("bpt",)  # config.json model_type of the decoder sources
CONTEXT_HEADS = 8  # ContextAggregator(ctx_dim=768, num_heads=8) in the official code; not in the shapes
QK_NORM_SCALE = 10.0  # x-transformers 1.26.6 attn_qk_norm: fixed qk_norm_scale, no learned scale tensors
# Behaviour of the released model that the tensors do not show (official-weights.md §3.3 - §3.5).
OFFICIAL_SETTINGS = {"conditioning": "cross_attention", "norm_position": "pre", "final_norm": True, "activation": "gelu",
                     "mlp": "geglu", "attn_qk_norm_scale": QK_NORM_SCALE, "attn_bias": False, "lm_head_bias": True,
                     "cond_head_proj": True, "cond_norm": False, "fourier_include_pi": False, "encoder_ff": "gelu",
                     "encoder_kv_norm": False, "latent_proj": False, "context_heads": CONTEXT_HEADS,
                     "context_norm": False, "context_skip_first": True, "image_pad": "center", "grid_padding": "zeros",
                     "uv_frame": "official_inference", "decode_constraint": "official", "mesh_cleanup": "official"}


def detect_form(decoder_names: list[str], has_encoder: bool) -> str:
    """``pixarmesh``, ``base`` or ``upstream`` (module doc) from the decoder source's tensor names."""
    names = set(decoder_names)
    if "sos_token" not in names or "token_embed.weight" not in names:
        hint = "; it holds an OPT decoder: use import-weights edgerunner" if any(
            n.startswith(("model.decoder.", "mesh_decoder.")) for n in names) else ""
        raise WeightLoadError(f"the source is not a BPT decoder: it has no sos_token / token_embed.weight{hint}")
    return source_form(names, has_encoder, "conditioner.", MICHE, "PixARMesh-BPT", "conditioner.",
                       " (miche-encoder-bpt)")


def canonical_name(role: str, name: str, form: str) -> str:
    """The PixARMesh-BPT name of source tensor `name` (role "decoder" or "encoder")."""
    if role == "encoder":
        return ENC + name
    return rename(name, UPSTREAM) if form == "upstream" else name


def _why_unused(canon: str) -> str | None:
    return next((why for prefix, why in UNUSED.items() if canon.startswith(prefix)), None)


def _block_sizes(dec_cfg: dict | None, tok_cfg, where: str) -> tuple[int, int, str]:
    """(blocks per axis, offsets per axis, where they came from)."""
    if dec_cfg is not None and "block_size" in dec_cfg and "offset_size" in dec_cfg:
        return int(dec_cfg["block_size"]), int(dec_cfg["offset_size"]), f"{where} block_size, offset_size"
    if tok_cfg.name == "bpt":
        return tok_cfg.blocks_per_axis, tok_cfg.resolution // tok_cfg.blocks_per_axis, "the base config's tokenizer"
    return 8, 16, "BPTConfig's defaults (block_size 8, offset_size 16)"


def prepare_config(cfg, sources: dict):
    """The base config with the tokenizer the weights were trained on: BPT, the source's block and
    offset sizes, the reference serializer (`reference_compat`); points with normals when the
    encoder's input takes them."""
    dec = sources["decoder"]
    where = str(dec.path / "config.json")
    blocks, offsets, _ = _block_sizes(dec.config, cfg.tokenizer, where)
    tok = dataclasses.replace(cfg.tokenizer, name="bpt", resolution=blocks * offsets, blocks_per_axis=blocks,
                              reference_compat=True, order=None)
    return dataclasses.replace(cfg, tokenizer=tok)


def _layers(names, pattern: str) -> int:
    found = [int(m.group(1)) for m in (re.match(pattern, n) for n in names) if m]
    return 1 + max(found) if found else 0


def _decoder_settings(cfg: dict | None, view, report: ImportReport, where: str, tok) -> dict:
    """Decoder fields from the tensor shapes, checked against the BPTConfig config.json when there is one."""
    emb = view("token_embed.weight")
    width = emb[1]
    mem = view("decoder.layers.1.1.mem_k")  # (H, M, hd): heads and memory slots of cross-attention
    depth = _layers(view.names, r"decoder\.layers\.(\d+)\.")
    if depth % 3:
        raise WeightLoadError(f"{where}: {depth} x-transformers layers are not (self, cross, feed-forward) triples")
    heads, head_dim = mem[0], mem[2]
    out = {"n_layer": depth // 3, "n_embd": width, "n_head": heads, "head_dim": head_dim, "cross_mem_kv": mem[1],
           "mlp_ratio": view("decoder.layers.2.1.ff.0.proj.weight")[0] / 2 / width}
    for k, v in out.items():
        report.setting(k, v, "tensor shapes")
    if view("decoder.layers.0.1.to_q.weight") != (heads * head_dim, width):
        raise WeightLoadError(f"{where}: to_q {view('decoder.layers.0.1.to_q.weight')} does not fit {heads} heads "
                              f"of {head_dim} (mem_k) at width {width}")
    if cfg is None:
        report.notes.append("no config.json: sizes from the tensor shapes, pre-LN GEGLU x-transformers decoder "
                            "with qk-norm x 10 assumed from upstream BPT's code")
        return out
    if cfg.get("model_type", "bpt") not in MODEL_TYPES:
        raise WeightLoadError(f"{where}: model_type {cfg['model_type']!r} is not a BPT decoder")
    for key, want in (("hidden_size", width), ("num_hidden_layers", depth // 3), ("num_attention_heads", heads),
                      ("cross_attn_num_mem_kv", mem[1]), ("do_layer_norm_before", True), ("ff_glu", True),
                      ("block_size", tok.blocks_per_axis), ("offset_size", tok.offsets_per_axis)):
        if key in cfg and cfg[key] != want:
            raise WeightLoadError(f"{where}: {key}={cfg[key]!r} cannot be represented with these tensors "
                                  f"(the model needs {want!r})")
    check_rows(cfg, where, "vocab_size", emb[0], "token_embed.weight")
    check_rows(cfg, where, "max_position_embeddings", view("abs_pos_emb.weight")[0], "abs_pos_emb.weight")
    out["dropout"] = float(cfg.get("dropout", 0.0))
    report.setting("dropout", out["dropout"], "config.json dropout")
    return out


def _encoder_settings(cfg: dict | None, view, report: ImportReport, base_heads: int) -> dict:
    """Point-encoder fields from the tensor shapes; heads from the encoder's config.json, else 12 at
    the released width 768, else the base config's `encoder_heads`."""
    q, inp = view(MICHE + "query"), view(MICHE + "input_proj.weight")  # (L, W), (W, 3 + 6F [+ 3])
    width = q[1]
    normals = (inp[1] - 3) % 6 == 3
    freqs = (inp[1] - 6) // 6 if normals else (inp[1] - 3) // 6
    if cfg and "heads" in cfg:
        heads, origin = int(cfg["heads"]), "encoder config.json heads"
    elif width == 768:
        heads, origin = 12, "the released encoder (width 768, 12 heads)"
    else:
        heads, origin = base_heads, "the base config's encoder_heads"
    if width % heads:
        raise WeightLoadError(f"point encoder: width {width} is not divisible by {heads} heads ({origin})")
    out = {"num_latents": q[0], "encoder_width": width, "encoder_heads": heads, "latent_dim": width,
           "fourier_frequencies": freqs, "encoder_self_layers": _layers(view.names, re.escape(MICHE) + r"self_attn\.resblocks\.(\d+)\."),
           "encoder_ff_ratio": view(MICHE + "cross_attn.mlp.c_fc.weight")[0] / width,
           "encoder_out_norm": MICHE + "ln_post.weight" in view.names}
    for k, v in out.items():
        report.setting(k, v, origin if k == "encoder_heads" else "tensor shapes")
    if cfg and "include_pi" in cfg:  # Michelangelo's FourierEmbedder option (the released encoder: false)
        out["fourier_include_pi"] = bool(cfg["include_pi"])
        report.setting("fourier_include_pi", out["fourier_include_pi"], "encoder config.json include_pi")
    out["_normals"] = normals
    if MICHE + "extra_feat_proj.weight" in view.names:
        out["image_features"] = True
        out["image_channels"] = view(MICHE + "extra_feat_proj.weight")[1]
        report.setting("image_channels", out["image_channels"], "extra_feat_proj shape")
    return out


def model_settings(dec_cfg, enc_cfg, view, report: ImportReport, tok, where: str = "decoder",
                   base_heads: int = 12) -> dict:
    """`ModelConfig` fields the source fixes (and ``_normals``: the encoder input takes normals)."""
    out = dict(OFFICIAL_SETTINGS)
    for k, v in OFFICIAL_SETTINGS.items():
        report.setting(k, v, "the released BPT model's code (not in the tensors)")
    out.update(_decoder_settings(dec_cfg, view, report, where, tok))
    out.update(_encoder_settings(enc_cfg, view, report, base_heads))
    if "ctx_aggregator.cross_attn.in_proj_weight" in view.names:
        out["context_aggregation"] = True  # else the base config says (the aggregator is the paper's addition)
    rows = view("token_embed.weight")[0]
    if rows < tok.eos_id + 1:
        raise WeightLoadError(f"token_embed has {rows} rows; the tokenizer's codes and <eos> need {tok.eos_id + 1}")
    multiple = next((m for m in (1, 8, 16, 32, 64, 128) if padded_vocab(tok.vocab_size, m) == rows), 64)
    out["vocab_pad_multiple"] = multiple  # a base file (codes + <eos>, no <sep>) is padded as HF's resize does
    report.setting("vocab_pad_multiple", multiple, f"token_embed rows {rows} over {tok.vocab_size} token ids")
    out["max_seq_len"] = view("abs_pos_emb.weight")[0] + 1
    report.setting("max_seq_len", out["max_seq_len"], "abs_pos_emb rows + 1 (<bos>, the start vector, has none)")
    return out


def _embeddings(m: Mapper, view, init: dict, tok) -> None:
    """Token and position tables with the start vector and the id-range vectors folded in (module doc)."""
    t = view.get("token_embed.weight")
    rows, have = init["decoder.wte.weight"].shape[0], t.shape[0]
    wte = torch.cat([t[:rows], init["decoder.wte.weight"][have:].to(t.dtype)]) if have < rows else t[:rows].clone()
    ranges = (("block_embed", 0, tok.n_block_ids), ("offset_embed", tok.offset_base, tok.offset_base + tok.n_offset_ids),
              ("sp_block_embed", tok.patch_base, tok.patch_base + tok.n_block_ids))
    for name, lo, hi in ranges:
        wte[lo:hi] += view.get(name).reshape(-1)
    wte[tok.bos_id] = view.get("sos_token").reshape(-1)
    new = f"; rows {have}..{rows - 1} but {tok.bos_id} new (not in the source)" if have < rows else ""
    m.put("decoder.wte.weight", ["token_embed.weight", "block_embed", "offset_embed", "sp_block_embed", "sos_token"],
          wte, "folded", f"token_embed rows + block_embed on ids 0..{tok.n_block_ids - 1}, offset_embed on "
          f"{tok.offset_base}..{tok.offset_base + tok.n_offset_ids - 1}, sp_block_embed on {tok.patch_base}.."
          f"{tok.patch_base + tok.n_block_ids - 1}; row {tok.bos_id} (<bos>) = sos_token{new}")
    pos = view.get("abs_pos_emb.weight")
    m.put("decoder.wpe.weight", ["abs_pos_emb.weight"], torch.cat([torch.zeros_like(pos[:1]), pos]), "folded",
          "row 0 (<bos>, the start vector has no position) zeros; row p = abs_pos_emb row p - 1")
    for part in ("weight", "bias"):
        m.rows(f"decoder.lm_head.{part}", f"to_logits.{part}",
               what=f"row {tok.sep_id} is <sep>, the rest vocabulary padding, never generated")


def _map_decoder(m: Mapper, init: dict) -> None:
    n = sum(1 for k in init if k.startswith("decoder.blocks.") and k.endswith(".ln_1.weight"))
    for i in range(n):
        a, c, f, dst = f"decoder.layers.{3 * i}.", f"decoder.layers.{3 * i + 1}.", f"decoder.layers.{3 * i + 2}.", f"decoder.blocks.{i}."
        for part in ("weight", "bias"):
            m.copy(f"{dst}ln_1.{part}", f"{a}0.0.{part}")
            m.copy(f"{dst}ln_c.{part}", f"{c}0.0.{part}")
            m.copy(f"{dst}ln_2.{part}", f"{f}0.0.{part}")
            m.copy(f"{dst}mlp.fc.{part}", f"{f}1.ff.0.proj.{part}")
            m.copy(f"{dst}mlp.proj.{part}", f"{f}1.ff.2.{part}")
        m.cat(f"{dst}attn.qkv.weight", [f"{a}1.to_{p}.weight" for p in "qkv"])
        m.copy(f"{dst}attn.proj.weight", f"{a}1.to_out.weight")
        m.copy(f"{dst}cross.q.weight", f"{c}1.to_q.weight")
        m.cat(f"{dst}cross.kv.weight", [f"{c}1.to_{p}.weight" for p in "kv"])
        m.copy(f"{dst}cross.proj.weight", f"{c}1.to_out.weight")
        m.copy(f"{dst}cross.mem_k", f"{c}1.mem_k")
        m.copy(f"{dst}cross.mem_v", f"{c}1.mem_v")
    for part in ("weight", "bias"):
        m.copy(f"decoder.ln_f.{part}", f"decoder.final_norm.{part}")
        m.copy(f"decoder.cond_proj.{part}", f"projector.cond_proj.{part}")
        m.copy(f"decoder.cond_head_proj.{part}", f"projector.cond_head_proj.{part}")


def per_head_rows(w: torch.Tensor, heads: int, parts: int) -> torch.Tensor:
    """Michelangelo's packed rows, per head [p_1 | .. | p_parts] (each hd rows), -> [p_1 of all heads; ..]."""
    return w.reshape(heads, parts, -1, *w.shape[1:]).transpose(0, 1).reshape(w.shape)


def _packed(view, names: list[str], parts: list[int], heads: int) -> torch.Tensor:
    return torch.cat([per_head_rows(view.get(n), heads, p) if p > 1 else view.get(n)
                      for n, p in zip(names, parts, strict=True)])


def _attention(m: Mapper, view, dst: str, src: str, packs: list[tuple[str, int]], heads: int) -> None:
    """``nn.MultiheadAttention`` `dst` from Michelangelo's attention `src` (`packs`: c_q / c_kv / c_qkv
    with their parts per head, whose rows are regrouped to [q; k; v] of all heads)."""
    names, parts = [f"{src}{n}.weight" for n, _ in packs], [p for _, p in packs]
    layout = " + ".join(f"{n} per head [{' | '.join('qkv'[3 - sum(parts[i:]):][:p])}]" for i, (n, p) in enumerate(packs))
    m.put(dst + "in_proj_weight", names, _packed(view, names, parts, heads), "permuted",
          f"rows regrouped from {layout} to [q; k; v] of all {heads} heads")
    biases = [f"{src}{n}.bias" for n, _ in packs]
    if all(b in view.names for b in biases):  # qkv_bias=True in the encoder's config
        m.put(dst + "in_proj_bias", biases, _packed(view, biases, parts, heads), "permuted", "regrouped as the weight rows")
    else:
        with torch.no_grad():  # in place, as `Mapper.put` writes every tensor
            m.out[dst + "in_proj_bias"] = m.init[dst + "in_proj_bias"].zero_()
        m.report.filled(dst + "in_proj_bias", "zero-filled", "the official q/k/v projections have no bias "
                        "(qkv_bias=False): zero is the same function")
    for part in ("weight", "bias"):
        m.copy(f"{dst}out_proj.{part}", f"{src}c_proj.{part}")


def _map_encoder(m: Mapper, view, init: dict, heads: int) -> None:
    e, p = MICHE, "point_encoder."
    m.copy(p + "queries", e + "query")
    pairs = [("input_proj", "input_proj"), ("cross_attn.ln_1", "cross.ln_q"), ("cross_attn.ln_2", "ln_in"),
             ("cross_attn.ln_3", "cross.ln_ff"), ("cross_attn.mlp.c_fc", "cross.ff.fc"),
             ("cross_attn.mlp.c_proj", "cross.ff.proj")]
    if e + "ln_post.weight" in view.names:
        pairs.append(("ln_post", "ln_out"))
    if e + "extra_feat_proj.weight" in view.names:
        pairs.append(("extra_feat_proj", "image_proj"))
    for i in range(sum(1 for k in init if k.startswith(p + "layers.") and k.endswith(".ln_q.weight"))):
        s, d = f"self_attn.resblocks.{i}.", f"layers.{i}."
        pairs += [(s + "ln_1", d + "ln_q"), (s + "ln_2", d + "ln_ff"), (s + "mlp.c_fc", d + "ff.fc"),
                  (s + "mlp.c_proj", d + "ff.proj")]
        _attention(m, view, f"{p}{d}attn.", f"{e}{s}attn.", [("c_qkv", 3)], heads)
    for part in ("weight", "bias"):
        for a, b in pairs:
            m.copy(f"{p}{b}.{part}", f"{e}{a}.{part}")
    _attention(m, view, p + "cross.attn.", e + "cross_attn.attn.", [("c_q", 1), ("c_kv", 2)], heads)
    map_context(m, view)


def map_tensors(view, init: dict[str, torch.Tensor], report: ImportReport, tok, heads: int) -> dict[str, torch.Tensor]:
    """The model state dict from the source (`init`: the freshly built model's, for new tensors and shapes)."""
    m = Mapper(view, init, report)
    for canon in sorted(view.names):
        why = _why_unused(canon)
        if why is not None:
            role, name = view.origin(canon)
            report.dropped(role, name, view.shape(canon), why)
    _embeddings(m, view, init, tok)
    _map_decoder(m, init)
    _map_encoder(m, view, init, heads)
    return m.out


def convert(sources: dict, cfg, tokenizer, build) -> tuple[object, dict, ImportReport]:
    """(the resolved config, the model state dict, the report) for `sources` ({"decoder": Source[, "encoder"]}).

    `cfg`: the base config after `prepare_config`; `build(cfg)` builds the model whose state dict
    gives the shapes and the values of new tensors (on the meta device for a dry run).
    """
    if tokenizer.name != "bpt":
        raise WeightLoadError(f"a BPT checkpoint needs tokenizer.name bpt, got {tokenizer.name!r}")
    form = detect_form(list(sources["decoder"].tensors), "encoder" in sources)
    report = ImportReport("bpt", form, {r: str(s.path) for r, s in sources.items()})
    view = CanonicalView(sources, form, canonical_name)
    dec_cfg = sources["decoder"].config
    enc_cfg = sources["encoder"].config if "encoder" in sources else None
    if form == "base" and dec_cfg is None:
        raise WeightLoadError(f"{sources['decoder'].path}: no config.json beside the decoder weights")
    fields = model_settings(dec_cfg, enc_cfg, view, report, tokenizer, where=str(sources["decoder"].path / "config.json"),
                            base_heads=cfg.model.encoder_heads)
    normals = fields.pop("_normals")
    report.setting("data.point_normals", normals, "encoder input_proj columns (3 + 6F + 3 with normals)")
    if "image_channels" not in fields:  # a base encoder: the image-feature projection is the paper's addition
        report.setting("image_features", cfg.model.image_features, "the base config (the source has no extra_feat_proj)")
    model_cfg = resolve_model_config(cfg, fields)
    cfg = dataclasses.replace(cfg, model=model_cfg, data=dataclasses.replace(cfg.data, point_normals=normals))
    if (cfg.data.object_points, cfg.data.normal_estimator) != (4096, "knn"):  # data the tensors do not fix
        report.notes.append(f"the base config samples {cfg.data.object_points} object points with "
                            f"{cfg.data.normal_estimator!r} normals; the released BPT used 4096 with Open3D KNN "
                            f"normals (--config configs/models/bpt.yaml)")
    init = build(cfg).state_dict()
    state = map_tensors(view, init, report, tokenizer, model_cfg.encoder_heads)
    return cfg, complete(view, init, state, report), report
