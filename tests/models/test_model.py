"""Full model: image encoder (frozen, padded, not saved), point encoder pieces, switches, gradients,
losses on the collate batch."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F
from model_helpers import SoupTokenizer, synthetic_batch, tiny_config

from pixarmesh.models.image_encoder import ImageEncoder
from pixarmesh.models.pixarmesh import build_model
from pixarmesh.models.point_encoder import FourierEmbedding, sample_image_features


def test_fourier_embedding_exact_values():
    emb = FourierEmbedding(2)  # freqs pi, 2pi
    out = emb(torch.tensor([[0.5, 0.0, 0.25]], dtype=torch.float64))[0]
    assert out.shape == (3 + 12,)
    # layout: xyz, sin(axis-major: x*pi, x*2pi, y*pi, y*2pi, z*pi, z*2pi), cos(same)
    ang = [0.5 * math.pi, math.pi, 0.0, 0.0, 0.25 * math.pi, 0.5 * math.pi]
    expected = [0.5, 0.0, 0.25] + [math.sin(a) for a in ang] + [math.cos(a) for a in ang]
    torch.testing.assert_close(out, torch.tensor(expected, dtype=torch.float64))
    assert FourierEmbedding(8).out_dim == 51


def test_image_features_sampled_at_pixel_centres_and_between():
    feat = torch.arange(2 * 2 * 3, dtype=torch.float64).view(2, 1, 2, 3)  # (I=2, C=1, h=2, w=3)
    # pixel (row r, col c) centre: u = (c + 0.5) / 3 * 2 - 1, v = (r + 0.5) / 2 * 2 - 1
    uv = torch.tensor([[[(2 + 0.5) / 3 * 2 - 1, (1 + 0.5) / 2 * 2 - 1],  # (r=1, c=2)
                        [(0.5 + 0.5) / 3 * 2 - 1, (0 + 0.5) / 2 * 2 - 1]]], dtype=torch.float64)  # between c0, c1
    out = sample_image_features(feat, torch.tensor([1]), uv)  # (1, 2, 1), from image 1
    assert out[0, 0, 0].item() == pytest.approx(feat[1, 0, 1, 2].item())
    assert out[0, 1, 0].item() == pytest.approx((feat[1, 0, 0, 0] + feat[1, 0, 0, 1]).item() / 2)


def test_image_encoder_pads_to_28_normalizes_and_is_deterministic():
    enc = ImageEncoder("random", 32)
    images = torch.rand(2, 3, 30, 44)
    feat = enc(images)
    assert feat.shape == (2, 32, 4, 4)  # 30 x 44 -> 56 x 56 -> 4 x 4 patches of 14
    # the same as running DINOv2 on the normalized image padded with zeros at the bottom/right
    x = (images - torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)) / torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    x = F.pad(x, (0, 12, 0, 26))
    tokens = enc.model(pixel_values=x).last_hidden_state[:, 5:]  # drop CLS + 4 registers
    torch.testing.assert_close(feat, tokens.transpose(1, 2).reshape(2, 32, 4, 4))
    torch.testing.assert_close(ImageEncoder("random", 32)(images), feat)  # seeded: same weights anywhere
    assert enc(torch.rand(1, 3, 56, 57)).shape == (1, 32, 4, 6)


def test_random_image_encoder_leaves_the_callers_rng_alone():
    torch.manual_seed(5)
    expected = torch.rand(3)
    torch.manual_seed(5)
    ImageEncoder("random", 32)
    torch.testing.assert_close(torch.rand(3), expected)


def test_image_encoder_bad_specs():
    with pytest.raises(ValueError, match="channels"):
        ImageEncoder("random:hidden_size=16", 32)
    with pytest.raises(ValueError, match="key=value"):
        ImageEncoder("random:oops", 32)
    with pytest.raises(OSError, match="cannot load"):
        ImageEncoder("/nonexistent/dinov2-folder", 384)


def test_image_encoder_is_outside_parameters_and_state_dict_but_follows_dtype():
    tok = SoupTokenizer()
    model = build_model(tiny_config(), tok)
    names = [n for n, _ in model.named_parameters()] + list(model.state_dict())
    assert not any("image_encoder" in n or "embeddings.patch" in n for n in names)
    assert all(not p.requires_grad for p in model.image_encoder.parameters())
    model.double()
    assert next(model.image_encoder.parameters()).dtype == torch.float64
    model.train()
    assert not model.image_encoder.training and model.decoder.training


def test_state_dict_round_trip_gives_the_same_losses():
    tok = SoupTokenizer()
    torch.manual_seed(0)
    a = build_model(tiny_config(), tok).eval()
    torch.manual_seed(1)
    b = build_model(tiny_config(), tok).eval()
    batch = synthetic_batch(tok)
    assert a(batch)["loss"].item() != b(batch)["loss"].item()
    b.load_state_dict(a.state_dict())  # strict: no missing or unexpected keys
    assert a(batch)["loss"].item() == b(batch)["loss"].item()


@pytest.mark.parametrize("conditioning", ["prefix", "cross_attention"])
def test_gradients_reach_every_trainable_part_never_dinov2(conditioning):
    tok = SoupTokenizer()
    model = build_model(tiny_config(conditioning=conditioning, encoder_self_layers=1), tok)
    out = model(synthetic_batch(tok))
    out["loss"].backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    if conditioning == "prefix":  # face counts 2..5 only, and index 0: other rows get no gradient
        missing = [n for n in missing if n != "decoder.face_emb.weight"]
        assert model.decoder.face_emb.weight.grad[2:6].abs().sum() > 0
    assert missing == []
    for part in ("point_encoder.image_proj.weight", "point_encoder.queries", "context.attn.in_proj_weight",
                 "decoder.blocks.0.attn.qkv.weight", "decoder.cond_proj.weight"):
        assert dict(model.named_parameters())[part].grad.abs().sum() > 0
    assert all(p.grad is None for p in model.image_encoder.parameters())


def _params(**kw):
    model = build_model(tiny_config(**kw), SoupTokenizer())
    return {n: p.numel() for n, p in model.named_parameters()}


def test_switches_add_and_remove_exactly_their_parameters():
    full = _params()
    no_img = _params(image_features=False)
    no_ctx = _params(context_aggregation=False)
    neither = _params(image_features=False, context_aggregation=False)
    c, w, d = 32, 32, 16  # image_channels, encoder_width, latent_dim of tiny_config
    img_names = {"point_encoder.image_proj.weight", "point_encoder.image_proj.bias"}
    assert set(full) - set(no_img) == img_names and set(no_img) <= set(full)
    assert sum(full[n] for n in img_names) == c * w + w
    ctx_names = set(full) - set(no_ctx)
    assert set(no_ctx) <= set(full) and all(n.startswith("context.") for n in ctx_names)
    # MHA: in_proj 3d*d + 3d, out_proj d*d + d; two LayerNorms 2d each
    assert sum(full[n] for n in ctx_names) == 4 * d * d + 4 * d + 4 * d
    assert set(neither) == set(full) - img_names - ctx_names
    assert build_model(tiny_config(image_features=False), SoupTokenizer()).image_encoder is None


def test_normals_widen_the_input_for_objects_and_scene_alike():
    tok = SoupTokenizer()
    cfg = tiny_config()
    cfg.data.point_normals = True
    model = build_model(cfg, tok).eval()
    assert model.point_encoder.input_proj.in_features == 54
    batch = synthetic_batch(tok, normals=True)
    loss = model(batch)["loss"]
    assert torch.isfinite(loss)
    flipped = {**batch, "scene_normals": -batch["scene_normals"]}  # the scene's normals reach the context
    assert not torch.equal(model(flipped)["loss"], loss)
    for key in ("object_normals", "scene_normals"):
        with pytest.raises(ValueError, match=key):
            model({k: v for k, v in batch.items() if k != key})


def test_stage1_batch_has_only_pose_loss_and_objects_see_their_own_image():
    tok = SoupTokenizer()
    torch.manual_seed(0)
    model = build_model(tiny_config(), tok).eval()
    batch = synthetic_batch(tok, stage1=True)
    out = model(batch)
    assert int(out["mesh_tokens"]) == 0 and out["mesh_loss"].item() == 0.0
    assert int(out["pose_tokens"]) == 3 * 25  # 24 pose + SEP targets per object
    assert out["loss"].item() == pytest.approx(out["pose_loss"].item())
    # changing image 1 changes only the object drawn from it (objects 0, 1 come from image 0)
    z = model.encode(batch)
    batch["images"][1] = torch.rand(3, 30, 44)
    z2 = model.encode(batch)
    assert not torch.allclose(z[2], z2[2])
    torch.testing.assert_close(z[:2], z2[:2])


def test_image_encoder_loads_a_saved_dinov2_with_registers_and_rejects_a_plain_one(tmp_path):
    from transformers import Dinov2Config, Dinov2Model

    enc = ImageEncoder("random", 32)
    enc.model.save_pretrained(tmp_path / "reg")
    images = torch.rand(1, 3, 56, 56)
    torch.testing.assert_close(ImageEncoder(str(tmp_path / "reg"), 32)(images), enc(images))
    Dinov2Model(Dinov2Config(hidden_size=32, num_hidden_layers=1, num_attention_heads=2, patch_size=14,
                             image_size=56)).save_pretrained(tmp_path / "plain")
    with pytest.raises(ValueError, match="not a DINOv2-with-registers checkpoint"):
        ImageEncoder(str(tmp_path / "plain"), 32)
