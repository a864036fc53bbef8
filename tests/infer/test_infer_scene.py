"""Placing generated meshes (box fit), failure reasons, and generation with a forced (teacher-forced) prefix."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from pixarmesh.config import load_config
from pixarmesh.geometry.boxes import aabb_corners, box_corners, rotation_y, transform_points
from pixarmesh.infer.scene import place_mesh, placed_from_generated
from pixarmesh.models.generate import GeneratedObject, SamplingConfig, generate_tokens
from pixarmesh.models.pixarmesh import build_model
from pixarmesh.tokenizers import tokenizer_from_config

REPO = Path(__file__).resolve().parents[2]


def test_place_mesh_maps_the_mesh_box_onto_the_corners_hand_example():
    # a mesh spanning [-1, 1] x [-0.5, 0.5] x [-0.25, 0.25]; target box: size (1, 2, 3), yaw 30 deg, at (1, 2, 3)
    v = aabb_corners([-1, -0.5, -0.25], [1, 0.5, 0.25])
    target = box_corners([1, 2, 3], [1, 2, 3], np.deg2rad(30))
    t = place_mesh(v, target)
    np.testing.assert_allclose(transform_points(t, v), target, atol=1e-12)
    np.testing.assert_allclose(t[:3, :3], rotation_y(np.deg2rad(30)) @ np.diag([0.5, 2.0, 6.0]), atol=1e-12)


def _gen(**kw):
    base = dict(tokens=np.arange(5), corners=aabb_corners([-0.5] * 3, [0.5] * 3),
                vertices=np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]),
                faces=np.array([[0, 1, 2], [0, 1, 3]]), error=None)
    return GeneratedObject(**{**base, **kw})


def test_placed_from_generated_ok_and_every_failure_keeps_its_reason():
    ok = placed_from_generated(_gen(), 3, 7, 2)
    assert ok.ok and (ok.index, ok.inst_id, ok.class_id, ok.tokens) == (3, 7, 2, 5)
    np.testing.assert_allclose(transform_points(ok.transform, ok.vertices).min(axis=0), [-0.5] * 3, atol=1e-12)
    capped = placed_from_generated(_gen(error="hit the max-token cap (5 tokens)"), 0, None, 1)
    assert capped.error.startswith("hit the max-token cap") and capped.vertices is None
    assert placed_from_generated(_gen(corners=None), 0, None, 1).error == "unparseable pose"
    assert placed_from_generated(_gen(faces=np.zeros((0, 3), int)), 0, None, 1).error == "empty mesh"


@pytest.fixture(scope="module")
def random_model():
    cfg = load_config(REPO / "configs/models/tiny.yaml", ["model.image_features=false"])
    tok = tokenizer_from_config(cfg.tokenizer)
    torch.manual_seed(0)
    model = build_model(cfg, tok).eval()
    with torch.no_grad():
        for p in model.decoder.parameters():
            p.mul_(8.0)  # sharper logits: rows differ
    cond = torch.randn(3, cfg.model.num_latents, cfg.model.latent_dim)
    return model, tok, cond


@pytest.mark.parametrize("use_cache", [True, False])
def test_forced_prefix_continues_exactly_like_free_generation(random_model, use_cache):
    """Forcing the first P tokens a free greedy run produced must reproduce that run's whole sequence."""
    model, tok, cond = random_model
    g = tok.grammar()
    s = SamplingConfig(max_new_tokens=40, use_cache=use_cache)
    free = generate_tokens(model.decoder, cond, tok.bos_id, g, s)
    p = tok.pose_length + 2  # <bos> pose <sep>
    prefix = torch.from_numpy(np.stack([r["tokens"][:p] for r in free]))
    forced = generate_tokens(model.decoder, cond, tok.bos_id, g, s, prefix=prefix)
    for a, b in zip(free, forced, strict=True):
        assert np.array_equal(a["tokens"], b["tokens"]) and a["finished"] == b["finished"]


def test_forced_prefix_is_kept_and_grammar_follows_it(random_model):
    model, tok, cond = random_model
    corners = [box_corners([0.1 * i, 0, 0], [0.5, 0.4, 0.3], 0.2 * i) for i in range(3)]
    from pixarmesh.tokenizers.sequence import build_object_sequence, parse_object_sequence

    prefix = torch.from_numpy(np.stack([build_object_sequence(tok, c)[0] for c in corners]))
    out = generate_tokens(model.decoder, cond, tok.bos_id, tok.grammar(), SamplingConfig(max_new_tokens=40),
                          prefix=prefix)
    for r, c, pre in zip(out, corners, prefix.numpy(), strict=True):
        assert np.array_equal(r["tokens"][: len(pre)], pre)
        parsed = parse_object_sequence(tok, r["tokens"])
        np.testing.assert_allclose(parsed.corners, tok.decode_pose(tok.encode_pose(c)))
        assert r["finished"] == (parsed.error is None)  # the grammar, stepped through the prefix, constrained the rest
    with pytest.raises(ValueError, match="prefix"):
        generate_tokens(model.decoder, cond, tok.bos_id, tok.grammar(), SamplingConfig(max_new_tokens=3), prefix=prefix)


@pytest.mark.parametrize("precision,want", [("bf16", torch.bfloat16), ("fp32", None), ("auto", None)])
def test_inference_generates_in_the_runs_precision(monkeypatch, precision, want):
    from pixarmesh.data import collate
    from pixarmesh.infer.scene import ModelPredictor, ObjectTruth
    from pixarmesh.models import generate

    seen = []

    def spy(model, batch, tokenizer, sampling, num_faces=None, prefix=None):
        seen.append(torch.get_autocast_dtype("cpu") if torch.is_autocast_enabled("cpu") else None)
        return [_gen(error="stub")]

    monkeypatch.setattr(collate, "collate_objects", lambda samples, pad_id: {})
    monkeypatch.setattr(generate, "generate_objects", spy)
    tok = tokenizer_from_config(load_config(REPO / "configs/models/tiny.yaml").tokenizer)
    p = ModelPredictor(None, tok, SamplingConfig(), torch.device("cpu"), "ckpt", precision=precision)
    out = p.predict([{"class_id": 1}], [0], [ObjectTruth(None)])
    assert seen == [want] and out[0].error == "stub"
    assert p.settings["precision"] == ("bf16" if want else "fp32")  # recorded: a resumed run must match
