"""The imported BPT decoder equals x-transformers 1.26.6 (the version the official code pins) in fp32:
teacher-forced, through the KV cache (prefill + steps), batched, and under batched grammar-constrained
greedy generation (official-weights.md §4; the official input of OFF:src/models/bpt.py `_forward_impl`:
token_embed + abs_pos_emb + the id-range vectors, the start vector prepended without a position)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from bpt_official_format import SIZES, n_codes, official_checkpoint, padded_rows

from pixarmesh.models.convert import import_weights
from pixarmesh.models.generate import SamplingConfig, generate_tokens
from pixarmesh.models.pretrained import from_pretrained

pytest.importorskip("x_transformers")
REPO_TINY = Path(__file__).resolve().parents[2] / "configs/toy/bpt_tiny.yaml"
NB, NO = SIZES["block"] ** 3, SIZES["offset"] ** 3


def reference_logits(dec, t, latents, codes):
    """Official logits (B, 1 + T, rows) for `codes` (B, T) after the start vector, from latents (B, L, D)."""
    f = torch.nn.functional
    x = t["token_embed.weight"][codes] + t["abs_pos_emb.weight"][: codes.shape[1]]
    for name, lo, hi in (("block_embed", 0, NB), ("offset_embed", NB, NB + NO), ("sp_block_embed", NB + NO, 2 * NB + NO)):
        x = x + t[name] * ((codes >= lo) & (codes < hi))[..., None]
    x = torch.cat([t["sos_token"].expand(codes.shape[0], 1, -1), x], dim=1)
    ctx = torch.cat([f.linear(latents[:, :1], t["projector.cond_head_proj.weight"], t["projector.cond_head_proj.bias"]),
                     f.linear(latents[:, 1:], t["projector.cond_proj.weight"], t["projector.cond_proj.bias"])], dim=1)
    with torch.no_grad():
        h = dec(x, context=ctx)
    return f.linear(h, t["to_logits.weight"], t["to_logits.bias"])


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    root = tmp_path_factory.mktemp("bpt")
    dec, tensors = official_checkpoint(root / "src")
    import_weights("bpt", root / "src", root / "run", config=REPO_TINY)
    model = from_pretrained(root / "run", pretrained_image_encoder=False).eval()
    return dec, tensors, model


def inputs(batch=3, length=12, seed=5):
    g = torch.Generator().manual_seed(seed)
    latents = torch.randn(batch, SIZES["latents"], SIZES["enc_width"], generator=g)
    codes = torch.randint(0, n_codes() + 1, (batch, length), generator=g)  # codes, <eos> and <sep>
    return latents, codes


def with_bos(model, codes):
    return torch.cat([torch.full((codes.shape[0], 1), model.tokenizer.bos_id), codes], dim=1)


def test_imported_config_is_the_official_decoder(imported):
    dec, _, model = imported
    m = model.cfg
    assert (m.attn_qk_norm_scale, m.cross_mem_kv, m.attn_bias, m.lm_head_bias, m.cond_head_proj) == (10, 4, False, True, True)
    assert (m.n_layer, m.n_embd, m.n_head, m.head_dim) == (2, 64, 4, 64)  # x-transformers' dim_head 64 at width 64
    assert model.decoder.wte.num_embeddings == padded_rows() and model.decoder.lm_head.bias is not None
    assert model.decoder.wpe.num_embeddings == SIZES["positions"] + 1
    assert model.decoder.blocks[0].cross.mem_k.shape == (4, 4, 64)
    assert dec.layers[1][1].qk_norm and dec.layers[1][1].num_mem_kv == 4 and dec.layers[0][1].num_mem_kv == 0


def test_teacher_forced_logits_equal_x_transformers(imported):
    dec, tensors, model = imported
    latents, codes = inputs()
    want = reference_logits(dec, tensors, latents, codes)
    with torch.no_grad():
        got = model.decoder(with_bos(model, codes), latents)[0]
    assert got.shape == want.shape == (3, 13, padded_rows())
    delta = (got - want).abs().max().item()
    print(f"\nteacher-forced |delta| = {delta:.2e}")
    assert delta < 1e-5


def test_kv_cache_prefill_and_steps_equal_x_transformers(imported):
    dec, tensors, model = imported
    latents, codes = inputs(batch=2, length=10, seed=7)
    want = reference_logits(dec, tensors, latents, codes)  # (B, 11, V)
    tokens = with_bos(model, codes)
    with torch.no_grad():
        first, cache = model.decoder.prefill(tokens[:, :4], latents, capacity_tokens=16, chunk=2)
        got = [first] + [model.decoder.step(tokens[:, t], cache) for t in range(4, 11)]
    got = torch.stack(got, dim=1)  # logits after tokens 3..10
    delta = (got - want[:, 3:]).abs().max().item()
    print(f"\nprefill + step |delta| = {delta:.2e}")
    assert delta < 1e-5


def test_batched_rows_equal_their_own_x_transformers_runs(imported):
    dec, tensors, model = imported
    latents, codes = inputs(batch=4, length=9, seed=11)
    tokens = with_bos(model, codes)
    with torch.no_grad():
        first, cache = model.decoder.prefill(tokens[:, :1], latents, capacity_tokens=10)
        steps = [first] + [model.decoder.step(tokens[:, t], cache) for t in range(1, 10)]
    got = torch.stack(steps, dim=1)
    for row in range(4):  # each row alone through x-transformers: batching mixes nothing between rows
        want = reference_logits(dec, tensors, latents[row:row + 1], codes[row:row + 1])
        assert (got[row:row + 1] - want).abs().max().item() < 1e-5


def test_batched_grammar_generation_follows_x_transformers(imported):
    """Greedy batched generation (KV cache, rows dropped as they finish) picks at every step the
    reference's best token among those the grammar allows."""
    dec, tensors, model = imported
    latents, _ = inputs(batch=3, seed=13)
    grammar = model.tokenizer.grammar()
    rows = generate_tokens(model.decoder, latents, model.tokenizer.bos_id, grammar,
                           SamplingConfig(max_new_tokens=30, sync_every=4))
    allowed, next_state = grammar.torch_tables("cpu")
    for row, r in enumerate(rows):
        t = torch.as_tensor(r["tokens"])
        assert t[0] == model.tokenizer.bos_id and len(t) > 17  # past the 16 pose tokens and <sep>
        want = reference_logits(dec, tensors, latents[row:row + 1], t[None, 1:])[0, :-1, : allowed.shape[1]]
        state = grammar.start
        state = int(next_state[state, t[0]])
        for i, tok in enumerate(t[1:].tolist()):
            masked = want[i].masked_fill(~allowed[state], float("-inf"))
            assert tok == int(masked.argmax()), f"row {row} step {i}"
            state = int(next_state[state, tok])
