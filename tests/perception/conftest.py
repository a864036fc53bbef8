"""Tiny random Depth Pro, GroundingDINO and SAM checkpoints, saved to a tmp folder (nothing downloaded)."""

from __future__ import annotations

import json

import pytest

from pixarmesh.data.schema import CLASS_NAMES

# BERT's ids of the tokens GroundingDINO treats as special ([CLS], [SEP], ".", "?")
CLS_ID, SEP_ID, DOT_ID, QMARK_ID = 101, 102, 1012, 1029


def tiny_vocab() -> list[str]:
    """A WordPiece vocabulary with BERT's special ids, the ten class names and some sub-words."""
    vocab = ["[PAD]"] + [f"[unused{i}]" for i in range(1, 100)] + ["[UNK]", "[CLS]", "[SEP]", "[MASK]"]
    vocab += [f"[unused{i}]" for i in range(100, 100 + DOT_ID - len(vocab))]
    vocab += [".", "[unused999]"] + [f"[unused{i}]" for i in range(1000, 1000 + QMARK_ID - DOT_ID - 2)] + ["?"]
    vocab += [CLASS_NAMES[c] for c in (1, 2, 3, 4, 5, 6, 7, 8)] + ["night", "##stand", "book", "##shelf", "photo"]
    assert vocab.index("[CLS]") == CLS_ID and vocab.index(".") == DOT_ID and vocab.index("?") == QMARK_ID
    return vocab


def save_tiny_depth_pro(folder, fov: bool = True, size: int = 32):
    from transformers import DepthProConfig, DepthProForDepthEstimation

    sub = dict(model_type="dinov2", hidden_size=16, num_hidden_layers=2, num_attention_heads=2,
               intermediate_size=32, patch_size=4, image_size=16)
    cfg = DepthProConfig(patch_size=16, fusion_hidden_size=16, intermediate_hook_ids=[1, 0],
                         intermediate_feature_dims=[8, 8], scaled_images_ratios=[0.5, 1.0],
                         scaled_images_overlap_ratios=[0.0, 0.5], scaled_images_feature_dims=[16, 8],
                         merge_padding_value=1, use_fov_model=fov, num_fov_head_layers=1,
                         image_model_config=dict(sub), patch_model_config=dict(sub), fov_model_config=dict(sub))
    DepthProForDepthEstimation(cfg).save_pretrained(folder)
    (folder / "preprocessor_config.json").write_text(json.dumps({
        "image_processor_type": "DepthProImageProcessor", "size": {"height": size, "width": size},
        "image_mean": [0.5, 0.5, 0.5], "image_std": [0.5, 0.5, 0.5], "rescale_factor": 1 / 255}))
    return folder


def save_tiny_grounding_dino(folder):
    from transformers import (
        BertConfig,
        BertTokenizerFast,
        GroundingDinoConfig,
        GroundingDinoForObjectDetection,
        GroundingDinoProcessor,
        SwinConfig,
    )
    from transformers.models.grounding_dino.image_processing_pil_grounding_dino import (
        GroundingDinoImageProcessorPil,
    )

    vocab = tiny_vocab()
    tok = BertTokenizerFast(vocab={t: i for i, t in enumerate(vocab)}, do_lower_case=True)
    cfg = GroundingDinoConfig(
        backbone_config=SwinConfig(window_size=4, image_size=64, embed_dim=8, depths=[1, 1, 1, 1],
                                   num_heads=[1, 1, 1, 1], out_indices=[2, 3, 4]),
        text_config=BertConfig(vocab_size=len(vocab), hidden_size=16, num_hidden_layers=1, num_attention_heads=2,
                               intermediate_size=32, max_position_embeddings=64),
        num_queries=20, encoder_layers=1, decoder_layers=2, encoder_ffn_dim=32, decoder_ffn_dim=32,
        encoder_attention_heads=2, decoder_attention_heads=2, d_model=32, num_feature_levels=4,
        encoder_n_points=2, decoder_n_points=2, max_text_len=64)
    GroundingDinoForObjectDetection(cfg).save_pretrained(folder)
    ip = GroundingDinoImageProcessorPil(size={"shortest_edge": 64, "longest_edge": 96})
    GroundingDinoProcessor(image_processor=ip, tokenizer=tok).save_pretrained(folder)
    return folder


def save_tiny_sam(folder):
    from transformers import SamConfig, SamModel, SamProcessor
    from transformers.models.sam.image_processing_pil_sam import SamImageProcessorPil

    cfg = SamConfig(
        vision_config=dict(hidden_size=16, output_channels=16, num_hidden_layers=2, num_attention_heads=2,
                           image_size=64, patch_size=8, window_size=4, global_attn_indexes=[1], num_pos_feats=8,
                           mlp_dim=32),
        prompt_encoder_config=dict(hidden_size=16, image_size=64, patch_size=8, mask_input_channels=4),
        mask_decoder_config=dict(hidden_size=16, mlp_dim=32, num_hidden_layers=2, num_attention_heads=2,
                                 iou_head_hidden_dim=16))
    SamModel(cfg).save_pretrained(folder)
    ip = SamImageProcessorPil(size={"longest_edge": 64}, pad_size={"height": 64, "width": 64},
                              mask_size={"longest_edge": 16}, mask_pad_size={"height": 16, "width": 16})
    SamProcessor(image_processor=ip).save_pretrained(folder)
    return folder


@pytest.fixture(scope="session")
def tiny_model_dirs(tmp_path_factory):
    """{"depth", "depth_nofov", "detector", "segmenter"}: folders of tiny random checkpoints."""
    import torch

    torch.manual_seed(0)
    root = tmp_path_factory.mktemp("tiny_models")
    return {"depth": save_tiny_depth_pro(root / "depth-pro"),
            "depth_nofov": save_tiny_depth_pro(root / "depth-pro-nofov", fov=False),
            "detector": save_tiny_grounding_dino(root / "grounding-dino"),
            "segmenter": save_tiny_sam(root / "sam")}


@pytest.fixture(scope="session")
def tiny_models(tiny_model_dirs):
    """The three tiny models loaded through `load_perception_models` on the CPU."""
    from pixarmesh.perception.models import load_perception_models

    d = tiny_model_dirs
    return load_perception_models(d["depth"], d["detector"], d["segmenter"], device="cpu")
