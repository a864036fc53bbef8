"""At paper size on the meta device (no memory): every tensor of trees (b) and (d) of
official_keys.txt is mapped with its shape or dropped with its reason, into exactly the tree
configs/models/bpt.yaml builds; the test prints the report's counts."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from test_import_paper_size import meta_source, official_tree

from pixarmesh.config import load_config
from pixarmesh.models.convert import NEW, convert_sources

REPO = Path(__file__).resolve().parents[2]
BPT_CONFIG = dict(model_type="bpt", vocab_size=5184, hidden_size=1024, num_hidden_layers=24, ffn_dim=4096,
                  max_position_embeddings=10000, do_layer_norm_before=True, dropout=0.0, num_attention_heads=16,
                  cross_attn_num_mem_kv=4, block_size=8, offset_size=16, ff_glu=True, num_mem_kv=4)
VAE = ("pre_kl.", "post_kl.", "transformer.")
BASE_NEW = sorted(["point_encoder.image_proj.weight", "point_encoder.image_proj.bias", "context.attn.in_proj_weight",
                   "context.attn.in_proj_bias", "context.attn.out_proj.weight", "context.attn.out_proj.bias"])


def paper_model_shapes() -> dict[str, tuple]:
    from pixarmesh.models.pixarmesh import build_model

    with torch.device("meta"):
        model = build_model(load_config(REPO / "configs/models/bpt.yaml"), pretrained_image_encoder=False)
    return {k: tuple(v.shape) for k, v in model.state_dict().items()}


def check(report, state, tree, prefix: str) -> dict:
    """Every official tensor consumed with its shape, or dropped as part of the VAE; the state is the preset's tree."""
    for name, shape in tree.items():
        entry = report.source[f"decoder:{name}"]
        assert tuple(entry["shape"]) == shape
        if entry["action"] == "dropped":
            assert name.startswith(tuple(prefix + v for v in VAE)), name
            assert entry["why"]
        else:
            assert entry["to"], name
    assert {k: tuple(v.shape) for k, v in state.items()} == paper_model_shapes()
    zero = sorted(k for k, e in report.model.items() if e["how"] == "zero-filled")
    assert zero == sorted(["point_encoder.cross.attn.in_proj_bias"] +
                          [f"point_encoder.layers.{i}.attn.in_proj_bias" for i in range(8)])
    return report.counts()


@pytest.mark.parametrize("no_decoder", [True, False], ids=["no_decoder", "with_vae"])
def test_pixarmesh_bpt_tree_b_maps_completely(no_decoder):
    tree, n_tensors, n_elements = official_tree(f"b_pixarmesh_bpt(no_decoder={no_decoder})")
    assert len(tree) == n_tensors and sum(torch.Size(s).numel() for s in tree.values()) == n_elements
    cfg, state, report = convert_sources("bpt", {"decoder": meta_source(tree, BPT_CONFIG)},
                                         load_config(REPO / "configs/models/bpt.yaml"), device="meta")
    counts = check(report, state, tree, "cond_encoder.encoder.")
    assert not [k for k, e in report.model.items() if e["how"] == NEW]  # a PixARMesh-BPT import leaves none
    dropped = sum(1 for e in report.source.values() if e["action"] == "dropped")
    assert dropped == (0 if no_decoder else 180)  # pre_kl, post_kl: 4; transformer.resblocks.0..15: 16 x 11
    m = cfg.model
    assert (m.max_seq_len, m.vocab_pad_multiple, m.n_head, m.head_dim, m.cross_mem_kv) == (10001, 64, 16, 64, 4)
    # the preset's size: the official 592,995,648 less the 3 folded range vectors, plus the zero-filled
    # q/k/v biases of the 9 encoder attentions (the start vector's 1024 became wpe's extra row 0)
    _, _, n_elements_b = official_tree("b_pixarmesh_bpt(no_decoder=True)")
    assert sum(torch.Size(s).numel() for s in paper_model_shapes().values()) == n_elements_b - 3 * 1024 + 9 * 3 * 768
    assert state["decoder.wte.weight"].shape == (5184, 1024) and state["decoder.wpe.weight"].shape == (10001, 1024)
    print(f"\ntree (b) no_decoder={no_decoder}: {counts}")


def test_upstream_bpt_tree_d_maps_completely():
    tree, n_tensors, n_elements = official_tree("d_bpt_upstream_MeshTransformer")
    assert len(tree) == n_tensors and sum(torch.Size(s).numel() for s in tree.values()) == n_elements
    cfg, state, report = convert_sources("bpt", {"decoder": meta_source(tree, None)},
                                         load_config(REPO / "configs/models/bpt.yaml"), device="meta")
    counts = check(report, state, tree, "conditioner.point_encoder.model.shape_model.")
    assert sorted(k for k, e in report.model.items() if e["how"] == NEW) == BASE_NEW
    wte = report.model["decoder.wte.weight"]  # 5121 upstream rows + <sep>, <bos> (= sos_token), padding to 5184
    assert wte["how"] == "folded" and "rows 5121..5183 but 5122 new" in wte["detail"]
    assert (cfg.tokenizer.resolution, cfg.tokenizer.blocks_per_axis, cfg.tokenizer.reference_compat) == (128, 8, True)
    print(f"\ntree (d): {counts}")
