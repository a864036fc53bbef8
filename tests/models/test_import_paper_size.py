"""At paper size on the meta device (no memory): the importer maps every official tensor of trees (a)
and (c) of official_keys.txt (copied to tests/fixtures/) with the right shape, and prints the counts."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

from pixarmesh.config import load_config
from pixarmesh.models.convert import NEW, Source, convert_sources

KEYS = Path(__file__).resolve().parents[1] / "fixtures" / "official_keys.txt"
REPO = Path(__file__).resolve().parents[2]


def official_tree(title: str) -> tuple[dict[str, tuple], int, int]:
    """{name: shape} of the tree whose header starts with `title`, with its stated tensor and element counts."""
    tree, header = {}, None
    for line in KEYS.read_text().splitlines():
        if line.startswith("==="):
            if header is not None:
                break
            if line[4:].startswith(title):
                header = line
            continue
        if header is None or not line.strip():
            continue
        name, shape, times = line.split("\t")
        shape = tuple(int(x) for x in re.findall(r"\d+", shape))
        count = int(times[1:])
        for i in range(count):  # {i}, or BPT's x-transformers layer triples {3i+k}
            tree[re.sub(r"\{3i\+(\d)\}", lambda m, i=i: str(3 * i + int(m.group(1))), name).replace("{i}", str(i))] = shape
        assert count == 1 or "{" in name
    m = re.search(r"tensors (\d+), elements (\d+)", header)
    return tree, int(m.group(1)), int(m.group(2))


def meta_source(tree: dict, config: dict | None) -> Source:
    return Source(path=Path("meta"), config=config, tensors={k: torch.empty(s, device="meta") for k, s in tree.items()})


OPT_CONFIG = dict(model_type="opt", vocab_size=576, hidden_size=1536, ffn_dim=6144, num_hidden_layers=24,
                  num_attention_heads=16, max_position_embeddings=43019, do_layer_norm_before=False,
                  activation_function="relu", word_embed_proj_dim=1536, enable_bias=True,
                  layer_norm_elementwise_affine=True, dropout=0.0)


def check_every_tensor(report, state, tree, model_shapes):
    for name, shape in tree.items():  # every official tensor consumed or dropped, with its shape
        entry = report.source[f"decoder:{name}"]
        assert tuple(entry["shape"]) == shape
        assert entry["action"] != "dropped" or name.endswith("point_embed.basis")
    assert {k: tuple(v.shape) for k, v in state.items()} == model_shapes


@pytest.mark.parametrize("pre_ln", [False, True], ids=["post_ln", "pre_ln"])
def test_pixarmesh_edgerunner_tree_a_maps_completely(pre_ln):
    title = "a_pixarmesh_edgerunner(if pre-LN" if pre_ln else "a_pixarmesh_edgerunner(post-LN"
    tree, n_tensors, n_elements = official_tree(title)
    assert len(tree) == n_tensors and sum(torch.Size(s).numel() for s in tree.values()) == n_elements
    cfg, state, report = convert_sources("edgerunner", {"decoder": meta_source(tree, dict(OPT_CONFIG, do_layer_norm_before=pre_ln))},
                                         load_config(None), device="meta")
    from pixarmesh.models.pixarmesh import build_model

    with torch.device("meta"):
        shapes = {k: tuple(v.shape) for k, v in build_model(cfg, pretrained_image_encoder=False).state_dict().items()}
    check_every_tensor(report, state, tree, shapes)
    assert not [k for k, e in report.model.items() if e["how"] == NEW]  # a PixARMesh-EdgeRunner import leaves none
    assert cfg.model.max_seq_len == 40970 and state["decoder.wpe.weight"].shape == (43019, 1536)
    assert state["decoder.wte.weight"].shape == (576, 1536) and cfg.model.vocab_pad_multiple == 64
    print(f"\ntree (a) {'pre' if pre_ln else 'post'}-LN: {report.counts()}")


def test_upstream_edgerunner_tree_c_maps_completely():
    tree, n_tensors, _ = official_tree("c_edgerunner_upstream_ArAE")
    assert len(tree) == n_tensors
    cfg, state, report = convert_sources("edgerunner", {"decoder": meta_source(tree, None)}, load_config(None),
                                         device="meta")
    from pixarmesh.models.pixarmesh import build_model

    with torch.device("meta"):
        shapes = {k: tuple(v.shape) for k, v in build_model(cfg, pretrained_image_encoder=False).state_dict().items()}
    check_every_tensor(report, state, tree, shapes)
    new = sorted(k for k, e in report.model.items() if e["how"] == NEW)
    assert new == sorted(["point_encoder.image_proj.weight", "point_encoder.image_proj.bias",
                          "context.attn.in_proj_weight", "context.attn.in_proj_bias",
                          "context.attn.out_proj.weight", "context.attn.out_proj.bias"])
    wte = report.model["decoder.wte.weight"]  # 518 base rows + the new <sep> row 518 + padding to 576
    assert wte["how"] == "padded" and "rows 518..575 new" in wte["detail"]
    assert (cfg.model.norm_position, cfg.model.final_norm, cfg.model.activation) == ("post", False, "relu")
    print(f"\ntree (c): {report.counts()}")


def test_imported_paper_weights_fit_the_paper_configs_strictly():
    """What stage 1 loads (train.init_from: the imported base) and infer runs have the paper preset's shapes."""
    from pixarmesh.models.pixarmesh import build_model

    for title, config in (("c_edgerunner_upstream_ArAE", None), ("a_pixarmesh_edgerunner(post-LN", OPT_CONFIG)):
        tree, _, _ = official_tree(title)
        _, state, _ = convert_sources("edgerunner", {"decoder": meta_source(tree, config)}, load_config(None),
                                      device="meta")
        paper = load_config(REPO / "configs/front3d/edgerunner/stage1.yaml")
        with torch.device("meta"):
            want = {k: tuple(v.shape) for k, v in build_model(paper, pretrained_image_encoder=False).state_dict().items()}
        assert {k: tuple(v.shape) for k, v in state.items()} == want
