"""The official-compatibility switches by hand-worked examples: face buckets, vocabulary padding under
the grammar, centre padding and its uv, the released decoding constraint (against the counter rule of
official-weights.md §3.1 E14, re-implemented here), its greedy layout under sampling and the released
mesh clean-up."""

from __future__ import annotations

import numpy as np
import torch
from model_helpers import synthetic_batch, tiny_config

from pixarmesh.geometry.camera import pad_offset, uv_for_grid_sample
from pixarmesh.models.decoder import Decoder
from pixarmesh.models.generate import SamplingConfig, generate_objects, generate_tokens
from pixarmesh.models.official_decoding import (
    layout_tokens,
    official_cleanup,
    official_grammar,
    parse_official,
)
from pixarmesh.models.pixarmesh import build_model
from pixarmesh.schema import ModelConfig
from pixarmesh.tokenizers import build_tokenizer


def test_face_buckets_follow_the_upstream_table():
    cfg = ModelConfig(n_layer=1, n_embd=8, n_head=2, max_seq_len=4, latent_dim=2, num_latents=1,
                      face_buckets=[1000, 2000, 4000, 8000], face_rows=10, face_count_dropout=0.0)
    dec = Decoder(cfg, 7).eval()
    n = torch.tensor([0, 1, 1000, 1001, 2000, 2001, 4000, 4001, 8000, 8001, 10**6])
    assert dec.face_index(n, len(n), "cpu").tolist() == [0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5]
    assert dec.face_emb.num_embeddings == 10


def test_padding_rows_are_never_generated_under_the_grammar():
    tok = build_tokenizer("edgerunner", resolution=8)  # 15 ids, padded to 16
    cfg = ModelConfig(n_layer=1, n_embd=8, n_head=2, max_seq_len=64, latent_dim=4, num_latents=2,
                      vocab_pad_multiple=16, face_count_dropout=0.0)
    torch.manual_seed(0)
    dec = Decoder(cfg, tok.vocab_size).eval()
    assert dec.lm_head.weight.shape[0] == 16 and dec.vocab_size == 15
    with torch.no_grad():  # every hidden state becomes all-ones, and only the padding row scores it
        dec.ln_f.weight.zero_()
        dec.ln_f.bias.fill_(1.0)
        dec.lm_head.weight.zero_()
        dec.lm_head.weight[15] = 10.0
    rows = generate_tokens(dec, torch.randn(2, 2, 4), tok.bos_id, tok.grammar(), SamplingConfig(max_new_tokens=60))
    assert all((r["tokens"] < 15).all() for r in rows)
    free = generate_tokens(dec, torch.randn(2, 2, 4), tok.bos_id, None, SamplingConfig(max_new_tokens=5))
    assert any((r["tokens"] == 15).any() for r in free)  # unconstrained decoding would pick it


def test_centre_padding_offsets_and_uv():
    assert pad_offset(484, 648, "center") == (10, 12)  # 504 x 672, official-weights.md §3.5 I2
    assert pad_offset(484, 648, "bottom_right") == (0, 0)
    uv = uv_for_grid_sample(np.array([[0, 0], [483, 647]]), 484, 648, frame="center")
    np.testing.assert_allclose(uv[0], [(12.5 / 672) * 2 - 1, (10.5 / 504) * 2 - 1], rtol=1e-6)
    np.testing.assert_allclose(uv[1], [(659.5 / 672) * 2 - 1, (493.5 / 504) * 2 - 1], rtol=1e-6)
    raw = uv_for_grid_sample(np.array([[0, 0]]), 484, 648, frame="unpadded")
    np.testing.assert_allclose(raw[0], [0.5 / 648 * 2 - 1, 0.5 / 484 * 2 - 1], rtol=1e-6)


def test_centre_padding_equals_mean_colour_rows_before_the_image():
    from pixarmesh.models.image_encoder import IMAGENET_MEAN, ImageEncoder

    torch.manual_seed(0)
    img = torch.rand(1, 3, 30, 40)  # pads to 56 x 56: 13 rows on top, 8 columns on the left
    centre = ImageEncoder("random", 32, pad="center")(img)
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    shifted = mean.expand(1, 3, 43, 48).clone()  # the mean colour normalizes to the zeros the encoder pads with
    shifted[:, :, 13:, 8:] = img
    torch.testing.assert_close(centre, ImageEncoder("random", 32)(shifted), atol=1e-5, rtol=1e-5)


def released_allowed(generated: list[int], rows: int) -> set[int]:
    """The released prefix_allowed_tokens_fn (E14) as a counter over the mesh tokens generated so far."""
    if not generated:
        return {5}
    counter = 0
    for t in generated:
        if t == 5:
            counter = 9
        elif t in (3, 4):
            counter = 3
        elif t >= 6:
            counter -= 1
    return set(range(6, rows)) if counter > 0 else {3, 4, 5, 2}


def test_official_grammar_is_the_released_constraint():
    tok = build_tokenizer("edgerunner", resolution=512)
    rows = 576
    g = official_grammar(tok, rows)
    rng = np.random.default_rng(0)
    for _ in range(20):
        state = g.step(g.start, tok.bos_id)
        for _ in range(25):  # the layout: anything at all, the 25th kept as it is
            assert g.allowed[state].all()
            state = g.step(state, int(rng.integers(rows)))
        assert state == g.mesh_start
        mesh: list[int] = []
        for _ in range(60):
            want = released_allowed(mesh, rows)
            assert set(np.flatnonzero(g.allowed[state])) == want
            t = int(rng.choice(sorted(want - {2}))) if len(mesh) < 59 else 2
            if t not in want:
                break
            mesh.append(t)
            state = g.step(state, t)
            if t == 2:
                break


def test_parse_official_keeps_the_25th_token_and_flags_padding_coordinates():
    tok = build_tokenizer("edgerunner", resolution=512)
    corners = np.linspace(-0.9, 0.9, 24).reshape(8, 3)
    pose = tok.encode_pose(corners)
    mesh = [5] + [6 + 10 * i for i in range(9)] + [2]
    got, toks, err = parse_official(tok, np.array([1, *pose, 7, *mesh]))  # 25th token 7, not <sep>
    assert err is None and np.allclose(got, tok.decode_pose(pose)) and toks.tolist() == mesh[:-1]
    _, _, err = parse_official(tok, np.array([1, *pose, 518, 5, *[560] * 9, 2]))
    assert "560" in err


def test_official_cleanup_merges_dedups_and_winds_outward():
    # a tetrahedron written as a soup (12 vertices), two faces flipped, one face repeated reversed
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    faces = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])  # outward winding
    soup = faces.copy()
    soup[1] = soup[1][::-1]
    soup[2] = soup[2][::-1]
    soup = np.vstack([soup, faces[3][::-1]])
    verts = v[soup.reshape(-1)]
    out_v, out_f = official_cleanup(verts, np.arange(len(verts)).reshape(-1, 3))
    assert len(out_v) == 4 and len(out_f) == 4
    tri = out_v[out_f]
    volume = np.einsum("ij,ij->", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6
    assert np.isclose(volume, 1 / 6)  # every face outward: the signed volume is the tetrahedron's
    edges = {(int(a), int(b)) for f in out_f for a, b in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))}
    assert len(edges) == 12 and all((b, a) in edges for a, b in edges)  # each edge once each way


def test_official_decoding_keeps_the_layout_greedy_when_sampling():
    """OFF:scripts/infer.py decodes the layout with do_sample=False and samples only the mesh: under
    `decode_constraint: official` a sampled run's layout tokens are the greedy run's."""
    for name, conditioning in (("edgerunner", "prefix"), ("bpt", "cross_attention")):
        tok = build_tokenizer(name, resolution=16, **({"blocks_per_axis": 4} if name == "bpt" else {}))
        torch.manual_seed(0)
        model = build_model(tiny_config(conditioning=conditioning, decode_constraint="official"), tok).eval()
        batch = synthetic_batch(tok, objects_per_image=(2, 1))
        n = layout_tokens(tok)
        greedy = generate_objects(model, batch, tok, SamplingConfig(max_new_tokens=n + 4), stage1=True)
        hot = SamplingConfig(temperature=50.0, max_new_tokens=n + 4, seed=1)
        sampled = generate_objects(model, batch, tok, hot, stage1=True)
        for g, s in zip(greedy, sampled, strict=True):
            assert s.decoding == "official"
            np.testing.assert_array_equal(s.tokens[: n + 1], g.tokens[: n + 1])
        free = generate_tokens(model.decoder, model.encode(batch), tok.bos_id, None, hot)  # no layout rule
        assert any(not np.array_equal(f["tokens"][: n + 1], g.tokens[: n + 1]) for f, g in zip(free, greedy, strict=True))


def test_official_sampling_order_is_each_releases(monkeypatch):
    """Top-p after the temperature for EdgeRunner (HF generate's warper order), before it for BPT
    (x-transformers' filter_logits_fn, then the temperature; official-weights.md §3.3 B11)."""
    import pixarmesh.models.generate as gen

    seen = []
    choose = gen._choose
    monkeypatch.setattr(gen, "_choose", lambda logits, s, g: seen.append(s.filter_first) or choose(logits, s, g))
    for name, conditioning, want in (("edgerunner", "prefix", False), ("bpt", "cross_attention", True)):
        tok = build_tokenizer(name, resolution=16, **({"blocks_per_axis": 4} if name == "bpt" else {}))
        torch.manual_seed(0)
        model = build_model(tiny_config(conditioning=conditioning, decode_constraint="official"), tok).eval()
        seen.clear()
        n = layout_tokens(tok)
        generate_objects(model, synthetic_batch(tok, objects_per_image=(1,)),
                         tok, SamplingConfig(temperature=0.5, top_p=0.9, max_new_tokens=n + 6))
        assert seen[n:] and set(seen[n:]) == {want}  # the mesh tokens, after the greedy layout
