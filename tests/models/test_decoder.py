"""Decoder: losses by segment, KV cache equivalence, cache row dropping, position limits."""

from __future__ import annotations

import math

import pytest
import torch

from pixarmesh.models.decoder import Decoder, segment_losses
from pixarmesh.schema import ModelConfig
from pixarmesh.tokenizers.sequence import TokenType as T


def make_decoder(conditioning="prefix", mlp="gelu", vocab=11, dtype=torch.float64, seed=0, **switches):
    torch.manual_seed(seed)
    cfg = ModelConfig(n_layer=2, n_embd=16, n_head=4, max_seq_len=40, latent_dim=6, num_latents=5,
                      conditioning=conditioning, mlp=mlp, max_faces=10, face_count_dropout=0.0, **switches)
    return Decoder(cfg, vocab).to(dtype).eval()


def test_segment_losses_hand_example():
    # 1 row, 4 targets with types POSE, SEP, MESH, PAD over a vocabulary of 2
    logits = torch.tensor([[[0.0, 0.0], [math.log(3), 0.0], [0.0, math.log(3)], [5.0, -5.0]]])
    targets = torch.tensor([[0, 0, 0, 1]])
    types = torch.tensor([[T.POSE, T.SEP, T.MESH, T.PAD]], dtype=torch.int8)
    out = segment_losses(logits, targets, types)
    l_half, l_34, l_14 = -math.log(0.5), -math.log(0.75), -math.log(0.25)
    assert out["pose_loss"].item() == pytest.approx((l_half + l_34) / 2)
    assert out["mesh_loss"].item() == pytest.approx(l_14)
    assert out["loss"].item() == pytest.approx((l_half + l_34 + l_14) / 3)
    assert int(out["pose_tokens"]) == 2 and int(out["mesh_tokens"]) == 1


def test_segment_losses_mesh_head_counts_the_first_mesh_targets_of_each_row():
    # 2 rows over a vocabulary of 2; row 0: POSE SEP MESH MESH EOS, row 1: POSE SEP MESH EOS PAD.
    # logits give p(target) = 1/2, 3/4, 1/4, ... so each target's nll is known by hand
    p = torch.tensor([[0.5, 0.75, 0.25, 0.75, 0.5], [0.25, 0.5, 0.75, 0.25, 0.5]])
    logits = torch.stack([torch.log(p), torch.log(1 - p)], dim=-1)  # (2, 5, 2): target 0 has probability p
    targets = torch.zeros(2, 5, dtype=torch.long)
    types = torch.tensor([[T.POSE, T.SEP, T.MESH, T.MESH, T.EOS],
                          [T.POSE, T.SEP, T.MESH, T.EOS, T.PAD]], dtype=torch.int8)
    nll = -torch.log(p)
    out = segment_losses(logits, targets, types, mesh_head=2)
    # head = the first 2 mesh targets of each row: row 0 positions 2, 3; row 1 positions 2, 3 (its EOS)
    head = [nll[0, 2], nll[0, 3], nll[1, 2], nll[1, 3]]
    assert out["head_loss"].item() == pytest.approx(float(sum(head)) / 4)
    assert int(out["head_tokens"]) == 4
    assert out["mesh_loss"].item() == pytest.approx(float(nll[0, 2:].sum() + nll[1, 2:4].sum()) / 5)
    one = segment_losses(logits, targets, types, mesh_head=1)
    assert one["head_loss"].item() == pytest.approx(float(nll[0, 2] + nll[1, 2]) / 2)
    assert "head_loss" not in segment_losses(logits, targets, types)  # off by default
    pose_only = segment_losses(logits[:, :2], targets[:, :2], types[:, :2], mesh_head=2)  # stage-1 rows
    assert int(pose_only["head_tokens"]) == 0 and pose_only["head_loss"].item() == 0.0


def test_segment_losses_without_mesh_targets_is_zero():
    logits = torch.zeros(1, 2, 3)
    out = segment_losses(logits, torch.tensor([[1, 2]]), torch.tensor([[T.POSE, T.SEP]], dtype=torch.int8))
    assert out["mesh_loss"].item() == 0.0 and int(out["mesh_tokens"]) == 0
    assert out["loss"].item() == pytest.approx(math.log(3))


@pytest.mark.parametrize("conditioning,mlp", [("prefix", "gelu"), ("cross_attention", "geglu")])
def test_prefill_and_steps_match_full_forward(conditioning, mlp):
    dec = make_decoder(conditioning, mlp)
    g = torch.Generator().manual_seed(1)
    tokens = torch.randint(0, 11, (3, 12), generator=g)
    cond = torch.randn(3, 5, 6, generator=g, dtype=torch.float64)
    faces = torch.tensor([0, 3, 99])
    full, _ = dec(tokens, cond, num_faces=faces)  # (3, 12, V)
    last, cache = dec.prefill(tokens[:, :4], cond, capacity_tokens=12, num_faces=faces)
    torch.testing.assert_close(last, full[:, 3])
    for t in range(4, 12):
        torch.testing.assert_close(dec.step(tokens[:, t], cache), full[:, t])
    assert cache.length == dec.prefix_len + 12


@pytest.mark.parametrize("conditioning", ["prefix", "cross_attention"])
def test_cache_grows_on_demand_and_still_matches_full_forward(conditioning):
    dec = make_decoder(conditioning)
    g = torch.Generator().manual_seed(3)
    tokens = torch.randint(0, 11, (2, 30), generator=g)
    cond = torch.randn(2, 5, 6, generator=g, dtype=torch.float64)
    full, _ = dec(tokens, cond)
    p = dec.prefix_len
    last, cache = dec.prefill(tokens[:, :2], cond, capacity_tokens=40, chunk=1)
    assert cache.capacity == p + 2 + 1  # the prefill plus one chunk, not prefix + 40
    torch.testing.assert_close(last, full[:, 1])
    sizes = {cache.capacity}
    for t in range(2, 20):
        torch.testing.assert_close(dec.step(tokens[:, t], cache), full[:, t])
        sizes.add(cache.capacity)
    assert len(sizes) > 3  # it really grew, several times
    assert cache.length <= cache.capacity <= 1.5 * cache.length + 1  # O(tokens) ...
    assert cache.capacity < p + 40  # ... not prefix + max_seq_len
    for t in range(20, 30):  # growing past the first sizes keeps the earlier positions
        torch.testing.assert_close(dec.step(tokens[:, t], cache), full[:, t])
    _, small = dec.prefill(tokens[:, :2], cond, capacity_tokens=4, chunk=1)
    dec.step(tokens[:, 2], small)
    dec.step(tokens[:, 3], small)
    with pytest.raises(ValueError, match="KV cache full"):  # the cap still holds
        dec.step(tokens[:, 4], small)


def test_cache_is_stored_in_the_autocast_dtype():
    dec = make_decoder("cross_attention", dtype=torch.float32)
    tokens = torch.randint(0, 11, (2, 3), generator=torch.Generator().manual_seed(4))
    cond = torch.randn(2, 5, 6)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        _, cache = dec.prefill(tokens, cond, capacity_tokens=8)
        dec.step(tokens[:, 0], cache)
    assert {t.dtype for t in cache.k + cache.v} == {torch.bfloat16}  # half the bytes of the fp32 embeddings
    assert {t.dtype for kv in cache.cross for t in kv} == {torch.bfloat16}
    _, cache32 = dec.prefill(tokens, cond, capacity_tokens=8)
    assert cache32.k[0].dtype == torch.float32  # no autocast: the model's dtype


def test_cache_keep_drops_rows():
    dec = make_decoder("cross_attention")
    g = torch.Generator().manual_seed(2)
    tokens = torch.randint(0, 11, (4, 6), generator=g)
    cond = torch.randn(4, 5, 6, generator=g, dtype=torch.float64)
    full, _ = dec(tokens, cond)
    _, cache = dec.prefill(tokens[:, :3], cond, capacity_tokens=6)
    keep = torch.tensor([3, 1])
    cache.keep(keep)
    assert cache.batch == 2
    for t in range(3, 6):
        torch.testing.assert_close(dec.step(tokens[keep, t], cache), full[keep, t])


def test_prefix_conditioning_uses_the_face_count_and_cross_attention_the_latents():
    dec = make_decoder("prefix")
    tokens = torch.tensor([[1, 2, 3]])
    cond = torch.randn(1, 5, 6, dtype=torch.float64)
    a, _ = dec(tokens, cond, num_faces=torch.tensor([0]))
    b, _ = dec(tokens, cond, num_faces=torch.tensor([7]))
    c, _ = dec(tokens, cond, num_faces=torch.tensor([10_000]))  # clamps to max_faces
    d, _ = dec(tokens, cond, num_faces=torch.tensor([10]))
    assert not torch.allclose(a, b)
    torch.testing.assert_close(c, d)
    assert dec.prefix_len == 6 and dec.face_emb.num_embeddings == 11


def test_face_count_index_unknown_and_dropout():
    dec = make_decoder("prefix")
    dec.cfg.face_count_dropout = 1.0
    n = torch.tensor([5, 12])
    assert dec.face_index(None, 2, "cpu").tolist() == [0, 0]
    assert dec.face_index(n, 2, "cpu").tolist() == [5, 10]  # eval: no dropout
    dec.train()
    assert dec.face_index(n, 2, "cpu").tolist() == [0, 0]  # training with p = 1: all unknown


def test_too_long_sequence_is_a_clear_error():
    dec = make_decoder("prefix")
    with pytest.raises(ValueError, match="max_seq_len"):
        dec(torch.zeros(1, 41, dtype=torch.long), torch.zeros(1, 5, 6, dtype=torch.float64))


def test_unknown_conditioning_is_rejected():
    with pytest.raises(ValueError, match="conditioning"):
        Decoder(ModelConfig(n_layer=1, n_embd=8, n_head=2, max_seq_len=4, latent_dim=2, num_latents=1,
                            conditioning="film"), 5)


def test_gradient_checkpointing_gives_the_same_loss_and_gradients():
    dec = make_decoder(conditioning="cross_attention")
    dec.train()
    g = torch.Generator().manual_seed(0)
    tokens = torch.randint(0, 11, (3, 9), generator=g)
    cond = torch.randn(3, dec.cfg.num_latents, dec.cfg.latent_dim, generator=g, dtype=torch.float64)
    types = torch.full((3, 8), 4, dtype=torch.int8)

    def grads(flag: bool):
        dec.zero_grad()
        dec.gradient_checkpointing = flag
        _, losses = dec(tokens[:, :-1], cond, targets=tokens[:, 1:], types=types)
        losses["loss"].backward()
        return losses["loss"].detach(), {n: p.grad.clone() for n, p in dec.named_parameters() if p.grad is not None}

    loss_a, ga = grads(False)
    loss_b, gb = grads(True)
    assert torch.equal(loss_a, loss_b) and ga.keys() == gb.keys()
    for name in ga:
        torch.testing.assert_close(ga[name], gb[name], rtol=0, atol=1e-12)
