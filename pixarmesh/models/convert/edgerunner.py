"""The released EdgeRunner-variant weights -> this project's `PixARMesh` state dict.

Three source forms, recognised by their tensor names (``official_keys.txt`` trees (a) and (c)):

- ``pixarmesh``: a PixARMesh-EdgeRunner checkpoint (HF `ShapeOPT`: ``model.decoder.*``, ``lm_head``,
  ``embed_num_face``, ``projector.*``, ``cond_encoder.encoder.*`` with ``extra_feat_proj``,
  ``ctx_aggregator.*``): every model tensor has a source;
- ``base``: the EdgeRunner base pair, the decoder folder (``zx1239856/edgerunner``, HF names) plus
  the point-encoder folder (``zx1239856/edgerunner-pc-encoder``, root names ``query_embed`` ...);
- ``upstream``: upstream EdgeRunner's single ``ArAE`` file (``point_encoder.*``, ``proj_cond``,
  ``norm_cond``, ``mesh_decoder.*``), no config.json (its code fixes post-LN and ReLU).

Names are first brought to the PixARMesh-EdgeRunner ones (`canonical_name`), then one table maps
those to the model (`map_tensors`): q/k/v concatenated into the packed projections, the Fourier
input columns permuted from [sin 24, cos 24, xyz] to [xyz, sin, cos], the query tensor squeezed,
vocabulary and position rows sliced or padded, the face-count table kept as its 10 bucket rows
(`model.face_buckets`), the constant Fourier basis dropped after checking it is 2^k pi. A base
import leaves new exactly what the paper adds to the base: the image-feature projection, the
context aggregator and the `<sep>` row (with the vocabulary padding rows beside it).
"""

from __future__ import annotations

import math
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

__all__ = ["detect_form", "canonical_name", "model_settings", "map_tensors", "convert", "OFFICIAL_SETTINGS"]

# Upstream ArAE prefixes -> PixARMesh-EdgeRunner names (longest first).
UPSTREAM = (("mesh_decoder.model.embd.", "model.decoder.embed_tokens."), ("mesh_decoder.model.", "model.decoder."),
            ("mesh_decoder.lm_head.", "lm_head."), ("point_encoder.", ENC), ("proj_cond.", "projector.cond_proj."),
            ("norm_cond.", "projector.cond_norm."))
MODEL_TYPES = ("shape-opt", "shape_opt", "opt")  # config.json model_type of the sources (ShapeOPTConfig: "shape-opt")
FACE_BUCKETS = [1000, 2000, 4000, 8000]  # upstream quantize_num_faces: 0 unknown, 1: 1-1000, ..., 5: > 8000
CONTEXT_HEADS = 8  # nn.MultiheadAttention(64, 8) in the official code; heads are not in the tensor shapes
# Behaviour of the released model that the tensors do not show (official-weights.md §3.1, §3.5, §3.7).
OFFICIAL_SETTINGS = {"image_pad": "center", "grid_padding": "zeros", "uv_frame": "official_inference",
                     "decode_constraint": "official", "mesh_cleanup": "official", "context_norm": False,
                     "encoder_kv_norm": False, "encoder_out_norm": False, "cond_norm": True,
                     "conditioning": "prefix", "encoder_self_layers": 0,
                     "face_count_dropout": 1.0}  # the released model always sees face row 0, training too


def detect_form(decoder_names: list[str], has_encoder: bool) -> str:
    """``pixarmesh``, ``base`` or ``upstream`` (module doc) from the decoder source's tensor names."""
    names = set(decoder_names)
    if not names & {"model.decoder.embed_tokens.weight", "mesh_decoder.model.embd.weight"}:
        hint = "; it holds BPT's sos_token: use import-weights bpt" if "sos_token" in names else ""
        raise WeightLoadError("the source is not an EdgeRunner decoder: it has no model.decoder.embed_tokens.weight "
                              f"(nor upstream mesh_decoder.model.embd.weight){hint}")
    return source_form(names, has_encoder, "mesh_decoder.", ENC, "PixARMesh-EdgeRunner", "point_encoder.", "")


def canonical_name(role: str, name: str, form: str) -> str:
    """The PixARMesh-EdgeRunner name of source tensor `name` (role "decoder" or "encoder")."""
    if role == "encoder":
        return ENC + name
    return rename(name, UPSTREAM) if form == "upstream" else name


_COUNTS = ("hidden_size", "num_hidden_layers", "num_attention_heads", "ffn_dim")  # positive integers


def _need(cfg: dict, key: str, where: str):
    if key not in cfg:
        raise WeightLoadError(f"{where}: config.json has no {key!r}")
    value = cfg[key]
    if key in _COUNTS and (not isinstance(value, int) or isinstance(value, bool) or value < 1):
        raise WeightLoadError(f"{where}: config.json has {key}={value!r}, expected a positive integer")
    return value


def _decoder_settings(cfg: dict | None, shape, report: ImportReport, where: str) -> dict:
    """Decoder fields from the OPT config.json (or, upstream, from the shapes and EdgeRunner's code)."""
    emb = shape("model.decoder.embed_tokens.weight")
    layers = 1 + max(int(m.group(1)) for m in (re.match(r"model\.decoder\.layers\.(\d+)\.", k) for k in shape.names) if m)
    if cfg is None:  # upstream ArAE: no config; ER:core/transformer/modeling_opt.py is post-LN with ReLU
        out = {"norm_position": "post", "final_norm": False, "activation": "relu", "n_layer": layers,
               "n_embd": emb[1], "n_head": emb[1] // 96, "mlp_ratio": shape("model.decoder.layers.0.fc1.weight")[0] / emb[1]}
        for k, v in out.items():
            report.setting(k, v, "upstream EdgeRunner code (no config.json)" if k != "n_layer" else "tensor names")
        report.notes.append("no config.json: post-LN, ReLU and 16 heads of 96 channels assumed from upstream EdgeRunner")
        return out
    if cfg.get("model_type", "opt") not in MODEL_TYPES:
        raise WeightLoadError(f"{where}: model_type {cfg['model_type']!r} is not an OPT decoder")
    hidden = _need(cfg, "hidden_size", where)
    for key, want in (("word_embed_proj_dim", hidden), ("enable_bias", True), ("layer_norm_elementwise_affine", True),
                      ("_remove_final_layer_norm", False)):
        if key in cfg and cfg[key] != want:
            raise WeightLoadError(f"{where}: {key}={cfg[key]!r} cannot be represented (the decoder needs {want!r})")
    act = _need(cfg, "activation_function", where)
    if act not in ("relu", "gelu"):
        raise WeightLoadError(f"{where}: activation_function={act!r} cannot be represented (relu or gelu)")
    pre = bool(cfg.get("do_layer_norm_before", True))  # OPTConfig's default
    out = {"norm_position": "pre" if pre else "post", "final_norm": pre, "activation": act,
           "n_layer": _need(cfg, "num_hidden_layers", where), "n_embd": hidden,
           "n_head": _need(cfg, "num_attention_heads", where), "mlp_ratio": _need(cfg, "ffn_dim", where) / hidden,
           "dropout": float(cfg.get("dropout", 0.0))}
    origin = {"norm_position": "do_layer_norm_before", "final_norm": "do_layer_norm_before",
              "activation": "activation_function", "n_layer": "num_hidden_layers", "n_embd": "hidden_size",
              "n_head": "num_attention_heads", "mlp_ratio": "ffn_dim / hidden_size", "dropout": "dropout"}
    for k, v in out.items():
        report.setting(k, v, f"config.json {origin[k]}")
    if layers != out["n_layer"] or emb[1] != hidden:
        raise WeightLoadError(f"{where}: config.json says {out['n_layer']} layers of {hidden} but the tensors "
                              f"have {layers} of {emb[1]}")
    check_rows(cfg, where, "vocab_size", emb[0], "model.decoder.embed_tokens.weight")
    pos = shape("model.decoder.embed_positions.weight")[0]  # a stock HF OPT table has 2 offset rows more
    check_rows(cfg, where, "max_position_embeddings", pos, "model.decoder.embed_positions.weight", also=(pos - 2,))
    return out


def _encoder_settings(cfg: dict | None, shape, report: ImportReport, base_heads: int) -> dict:
    """Point-encoder fields from the tensor shapes; heads from the encoder's config.json, else 16 at the
    released width 1024, else the base config's `encoder_heads`."""
    q = shape(ENC + "query_embed")  # (1, L, W)
    mlp = shape(ENC + "point_embed.mlp.weight")  # (W, 3 + 6F)
    basis = shape(ENC + "point_embed.basis")  # (3, 3F)
    ff = shape(ENC + "cross_att.mlp.net.0.weight")  # (2 * ratio * W, W)
    if len(q) != 3 or q[0] != 1 or mlp[1] != 3 + 2 * basis[1] or basis[0] != 3:
        raise WeightLoadError(f"point encoder: query_embed {q}, point_embed.mlp {mlp} and basis {basis} "
                              f"do not fit a [1, L, W] query and a [sin, cos, xyz] Fourier input")
    width = q[2]
    if cfg and "num_heads" in cfg:
        heads, origin = cfg["num_heads"], "encoder config.json num_heads"
    elif width == 1024:
        heads, origin = 16, "the released encoder (width 1024, 16 heads)"
    else:
        heads, origin = base_heads, "the base config's encoder_heads"
    if width % int(heads):
        raise WeightLoadError(f"point encoder: width {width} is not divisible by {heads} heads ({origin})")
    out = {"num_latents": q[1], "encoder_width": width, "encoder_heads": int(heads),
           "latent_dim": shape(ENC + "linear.weight")[0], "fourier_frequencies": basis[1] // 3,
           "encoder_ff_ratio": ff[0] / 2 / width}
    for k, v in out.items():
        report.setting(k, v, origin if k == "encoder_heads" else "tensor shapes")
    if ENC + "extra_feat_proj.weight" in shape.names:
        out["image_features"] = True
        out["image_channels"] = shape(ENC + "extra_feat_proj.weight")[1]
        report.setting("image_channels", out["image_channels"], "extra_feat_proj shape")
    return out


def model_settings(dec_cfg: dict | None, enc_cfg: dict | None, shape, report: ImportReport, tok_vocab: int,
                   where: str = "decoder", base_heads: int = 16) -> dict:
    """`ModelConfig` fields the source fixes. `shape(name)` gives canonical-name shapes (`shape.names`: all)."""
    out = dict(OFFICIAL_SETTINGS)
    for k, v in OFFICIAL_SETTINGS.items():
        report.setting(k, v, "the released EdgeRunner model's code (not in the tensors)")
    out.update(_decoder_settings(dec_cfg, shape, report, where))
    out.update(_encoder_settings(enc_cfg, shape, report, base_heads))
    if "ctx_aggregator.cross_attn.in_proj_weight" in shape.names:
        out["context_aggregation"] = True  # else the base config says (the aggregator is the paper's addition)
    out["context_heads"] = CONTEXT_HEADS
    report.setting("context_heads", CONTEXT_HEADS, "the official code's nn.MultiheadAttention(64, 8)")
    faces = shape("embed_num_face.weight")[0]
    if faces < len(FACE_BUCKETS) + 2:
        raise WeightLoadError(f"embed_num_face has {faces} rows; the face-count buckets need {len(FACE_BUCKETS) + 2}")
    out["face_buckets"], out["face_rows"] = list(FACE_BUCKETS), faces
    report.setting("face_buckets", FACE_BUCKETS, "upstream EdgeRunner quantize_num_faces")
    report.setting("face_rows", faces, "embed_num_face shape")
    rows = shape("model.decoder.embed_tokens.weight")[0]
    multiple = next((m for m in (1, 8, 16, 32, 64, 128) if padded_vocab(tok_vocab, m) == rows), 64)
    out["vocab_pad_multiple"] = multiple  # a base file (518 rows, no <sep>) is padded as HF's resize does: to 64
    report.setting("vocab_pad_multiple", multiple, f"embed_tokens rows {rows} over {tok_vocab} token ids")
    pos = shape("model.decoder.embed_positions.weight")[0]
    if dec_cfg is not None and pos == dec_cfg.get("max_position_embeddings", pos) + 2:
        pos -= 2  # a stock HF OPT table: rows 0, 1 are its offset
    out["max_seq_len"] = pos - (out["num_latents"] + 1)
    report.setting("max_seq_len", out["max_seq_len"], f"embed_positions rows {pos} - prefix {out['num_latents'] + 1}")
    if out["max_seq_len"] < 2:
        raise WeightLoadError(f"embed_positions has {pos} rows: no room after the {out['num_latents'] + 1}-token prefix")
    return out


def _check_basis(basis: torch.Tensor, report: ImportReport) -> None:
    """The official PointEmbed basis must be block-diagonal 2^k pi: the project computes it, not loads it.

    A basis stored in 16 bits holds 2^k pi rounded (bf16: pi = 3.140625); that passes with a note,
    since the project's exact frequencies then differ from the file's by that rounding.
    """
    if basis.device.type == "meta":
        return
    f = basis.shape[1] // 3
    want = torch.zeros(3, 3 * f, dtype=torch.float64)
    for a in range(3):
        want[a, a * f:(a + 1) * f] = (2.0 ** torch.arange(f, dtype=torch.float64)) * math.pi
    off = (basis.double() - want).abs().max().item()
    if not torch.allclose(basis.double(), want, rtol=1e-2, atol=1e-6):
        raise WeightLoadError("cond_encoder.encoder.point_embed.basis is not the block-diagonal 2^k pi basis "
                              f"the project's Fourier embedding computes (max deviation {off:.3g})")
    if off > 1e-5 * want.abs().max().item():
        report.notes.append(f"point_embed.basis deviates from 2^k pi by up to {off:.3g} (stored rounded); the "
                            f"model uses the exact frequencies")


def map_tensors(view: CanonicalView, init: dict[str, torch.Tensor], report: ImportReport, sep_id: int,
                dec_cfg: dict | None) -> dict[str, torch.Tensor]:
    """The model state dict from the source. `init`: the freshly built model's state dict, whose
    tensors are overwritten in place (its values stay for new tensors and new rows)."""
    m = Mapper(view, init, report)
    d = "model.decoder."
    pad_note = f"row {sep_id} is <sep>, the rest vocabulary padding, never generated"
    m.rows("decoder.wte.weight", d + "embed_tokens.weight", what=pad_note)
    m.rows("decoder.lm_head.weight", "lm_head.weight", what=pad_note)
    pos = view.shape(d + "embed_positions.weight")[0]
    stock = dec_cfg is not None and pos == dec_cfg.get("max_position_embeddings", -10) + 2
    m.rows("decoder.wpe.weight", d + "embed_positions.weight", skip=2 if stock else 0,
           what="stock OPT offset rows 0, 1 dropped" if stock else "")
    m.copy("decoder.face_emb.weight", "embed_num_face.weight", "bucket-mapped",
           detail="row = bucket of the face count (0 unknown, 1: 1-1000, 2: 1001-2000, 3: 2001-4000, 4: 4001-8000, "
                  "5: > 8000), model.face_buckets")
    for part in ("weight", "bias"):
        m.copy(f"decoder.cond_proj.{part}", f"projector.cond_proj.{part}")
        m.copy(f"decoder.cond_norm.{part}", f"projector.cond_norm.{part}")
    if "decoder.ln_f.weight" in init:
        for part in ("weight", "bias"):
            m.copy(f"decoder.ln_f.{part}", f"{d}final_layer_norm.{part}")
    for i in range(sum(1 for k in init if k.startswith("decoder.blocks.") and k.endswith(".attn.proj.weight"))):
        src, dst = f"{d}layers.{i}.", f"decoder.blocks.{i}."
        for part in ("weight", "bias"):
            m.cat(f"{dst}attn.qkv.{part}", [f"{src}self_attn.{p}_proj.{part}" for p in "qkv"])
            for a, b in (("self_attn.out_proj", "attn.proj"), ("self_attn_layer_norm", "ln_1"), ("fc1", "mlp.fc"),
                         ("fc2", "mlp.proj"), ("final_layer_norm", "ln_2")):
                m.copy(f"{dst}{b}.{part}", f"{src}{a}.{part}")
    _map_encoder(m, view, init)
    return m.out


def _map_encoder(m: Mapper, view: CanonicalView, init: dict) -> None:
    e, p = ENC, "point_encoder."
    m.copy(p + "queries", e + "query_embed", "squeezed", lambda t: t[0], "[1, L, W] -> [L, W]")
    basis = view.get(e + "point_embed.basis")
    _check_basis(basis, m.report)
    role, name = view.origin(e + "point_embed.basis")
    m.report.dropped(role, name, view.shape(e + "point_embed.basis"),
                     "constant 2^k pi Fourier basis (checked), computed by the model")
    n = view.shape(e + "point_embed.mlp.weight")[1]  # 3 + 6F: official [sin, cos, xyz], project [xyz, sin, cos]
    order = torch.tensor([n - 3, n - 2, n - 1, *range(n - 3)])
    m.copy(p + "input_proj.weight", e + "point_embed.mlp.weight", "permuted", lambda t: t[:, order],
           f"columns [xyz, sin, cos] <- official [{n - 3}, {n - 2}, {n - 1}, 0..{n - 4}]")
    m.copy(p + "input_proj.bias", e + "point_embed.mlp.bias")
    pairs = [("ln", "ln_in"), ("cross_att.ln1", "cross.ln_q"), ("cross_att.att.out_proj", "cross.attn.out_proj"),
             ("cross_att.ln2", "cross.ln_ff"), ("cross_att.mlp.net.0", "cross.ff.fc"),
             ("cross_att.mlp.net.2", "cross.ff.proj"), ("linear", "latent_proj")]
    if e + "extra_feat_proj.weight" in view.names:
        pairs.append(("extra_feat_proj", "image_proj"))
    for part in ("weight", "bias"):
        for a, b in pairs:
            m.copy(f"{p}{b}.{part}", f"{e}{a}.{part}")
    m.cat(p + "cross.attn.in_proj_weight", [f"{e}cross_att.att.{x}_proj.weight" for x in "qkv"])
    m.cat(p + "cross.attn.in_proj_bias", [f"{e}cross_att.att.{x}_proj.bias" for x in "qkv"])
    map_context(m, view)


def convert(sources: dict, cfg, tokenizer, build) -> tuple[object, dict, ImportReport]:
    """(the resolved config, the model state dict, the report) for `sources` ({"decoder": Source[, "encoder"]}).

    `cfg`: the base config (data, tokenizer, image encoder); `build(cfg)` builds the model whose
    state dict gives the shapes and the values of new tensors (on the meta device for a dry run).
    """
    import dataclasses

    if tokenizer.name != "edgerunner":
        raise WeightLoadError(f"an EdgeRunner checkpoint needs tokenizer.name edgerunner, got {tokenizer.name!r}")
    form = detect_form(list(sources["decoder"].tensors), "encoder" in sources)
    report = ImportReport("edgerunner", form, {r: str(s.path) for r, s in sources.items()})
    view = CanonicalView(sources, form, canonical_name)
    dec_cfg = sources["decoder"].config
    enc_cfg = sources["encoder"].config if "encoder" in sources else None
    if form == "pixarmesh":
        enc_cfg = None
    if form != "upstream" and dec_cfg is None:
        raise WeightLoadError(f"{sources['decoder'].path}: no config.json beside the decoder weights")
    fields = model_settings(dec_cfg, enc_cfg, view, report, tokenizer.vocab_size,
                            where=str(sources["decoder"].path / "config.json"), base_heads=cfg.model.encoder_heads)
    if "image_channels" not in fields:  # a base encoder: the image-feature projection is the paper's addition
        report.setting("image_features", cfg.model.image_features, "the base config (the source has no extra_feat_proj)")
    cfg = dataclasses.replace(cfg, model=resolve_model_config(cfg, fields))
    if getattr(cfg.tokenizer, "order", None) is not None:  # the released models learned meto's face order
        cfg = dataclasses.replace(cfg, tokenizer=dataclasses.replace(cfg.tokenizer, order="meto"))
        report.setting("tokenizer.order", "meto", "the released EdgeRunner was trained on meto's traversal")
    init = build(cfg).state_dict()
    state = map_tensors(view, init, report, tokenizer.sep_id, dec_cfg)
    return cfg, complete(view, init, state, report), report
