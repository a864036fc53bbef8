"""Constrained batched generation: cache equivalence, batch equivalence, seeding, sampling filters,
every sample parses (both real tokenizers), caps reported, stage-1 mode stops at SEP."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from model_helpers import SoupTokenizer, synthetic_batch, tiny_config

from pixarmesh.models.generate import SamplingConfig, filter_logits, generate_objects, generate_tokens
from pixarmesh.models.pixarmesh import build_model
from pixarmesh.tokenizers import build_tokenizer
from pixarmesh.tokenizers.sequence import parse_object_sequence

TOKENIZERS = {
    "edgerunner": lambda: build_tokenizer("edgerunner", resolution=16),
    "bpt": lambda: build_tokenizer("bpt", resolution=16, blocks_per_axis=4),
}


def model_and_cond(tok, conditioning="prefix", objects=(3, 2), scale=10.0, dtype=torch.float64):
    torch.manual_seed(0)
    model = build_model(tiny_config(conditioning=conditioning), tok).to(dtype).eval()
    with torch.no_grad():  # larger weights: rows behave differently (different lengths)
        for p in model.decoder.parameters():
            p.mul_(scale)
    batch = synthetic_batch(tok, objects_per_image=objects, dtype=dtype)
    return model, batch, model.encode(batch)


def test_filter_logits_top_k_and_top_p_hand_example():
    logits = torch.tensor([[1.0, 3.0, 2.0, 0.0]])
    kept = torch.isfinite(filter_logits(logits, top_k=2))
    assert kept.tolist() == [[False, True, True, False]]
    probs = torch.tensor([[0.2, 0.5, 0.3]])
    kept = torch.isfinite(filter_logits(probs.log(), top_p=0.6))  # 0.5 < 0.6: keep the 0.3 one too
    assert kept.tolist() == [[False, True, True]]
    kept = torch.isfinite(filter_logits(probs.log(), top_p=0.4))  # the top token alone
    assert kept.tolist() == [[False, True, False]]


@pytest.mark.parametrize("name", ["edgerunner", "bpt"])
@pytest.mark.parametrize("conditioning", ["prefix", "cross_attention"])
def test_cached_equals_uncached_greedy(name, conditioning):
    tok = TOKENIZERS[name]()
    model, _, cond = model_and_cond(tok, conditioning)
    g = tok.grammar()
    s = SamplingConfig(max_new_tokens=80)
    cached = generate_tokens(model.decoder, cond, tok.bos_id, g, s)
    uncached = generate_tokens(model.decoder, cond, tok.bos_id, g, SamplingConfig(max_new_tokens=80, use_cache=False))
    for a, b in zip(cached, uncached, strict=True):
        np.testing.assert_array_equal(a["tokens"], b["tokens"])
        assert a["finished"] == b["finished"]


def test_cache_memory_follows_the_generated_tokens_not_the_cap(monkeypatch):
    tok = TOKENIZERS["edgerunner"]()
    model, _, cond = model_and_cond(tok, "prefix")
    g = tok.grammar()
    cap = model.decoder.cfg.max_seq_len  # the largest cap allowed: the old cache was prefix + cap + 1 per row
    caches, prefill = [], model.decoder.prefill

    def small_chunks(*args, **kwargs):  # grow from a small start, so the test sees the growth
        logits, cache = prefill(*args, **{**kwargs, "chunk": 8})
        caches.append(cache)
        return logits, cache

    monkeypatch.setattr(model.decoder, "prefill", small_chunks)
    cached = generate_tokens(model.decoder, cond, tok.bos_id, g, SamplingConfig(max_new_tokens=cap))
    uncached = generate_tokens(model.decoder, cond, tok.bos_id, g, SamplingConfig(max_new_tokens=cap, use_cache=False))
    for a, b in zip(cached, uncached, strict=True):
        np.testing.assert_array_equal(a["tokens"], b["tokens"])
        assert a["finished"] == b["finished"]
    longest = model.decoder.prefix_len + max(len(r["tokens"]) for r in cached)
    assert all(r["finished"] for r in cached) and longest < cap // 2  # rows end well before the cap
    assert caches[0].capacity <= 1.5 * longest + 8  # O(generated tokens) ...
    assert caches[0].capacity < caches[0].max_capacity  # ... not prefix + cap


@pytest.mark.parametrize("conditioning", ["prefix", "cross_attention"])
def test_checking_for_finished_rows_every_n_steps_changes_nothing(conditioning):
    tok = TOKENIZERS["edgerunner"]()
    model, _, cond = model_and_cond(tok, conditioning)
    g = tok.grammar()
    runs = {(n, c): generate_tokens(model.decoder, cond, tok.bos_id, g,
                                    SamplingConfig(max_new_tokens=120, sync_every=n, use_cache=c))
            for n in (1, 7, 32) for c in (True, False)}
    ref = runs[(1, False)]
    assert len({len(r["tokens"]) for r in ref}) > 1  # rows finish at different steps, between checks
    for run in runs.values():
        for a, b in zip(run, ref, strict=True):
            np.testing.assert_array_equal(a["tokens"], b["tokens"])
            assert a["finished"] == b["finished"]
    stage1 = [generate_tokens(model.decoder, cond, tok.bos_id, g, SamplingConfig(max_new_tokens=120, sync_every=n),
                              stop_state=g.mesh_start) for n in (1, 32)]
    for a, b in zip(*stage1, strict=True):  # rows stop at <sep>, mid-interval
        np.testing.assert_array_equal(a["tokens"], b["tokens"])
        assert a["tokens"][-1] == tok.sep_id and a["finished"] and b["finished"]
    with pytest.raises(ValueError, match="sync_every"):
        generate_tokens(model.decoder, cond, tok.bos_id, g, SamplingConfig(sync_every=0))


def test_host_syncs_are_one_per_sync_every_steps(monkeypatch):
    tok = TOKENIZERS["edgerunner"]()
    model, _, cond = model_and_cond(tok, "prefix")
    g = tok.grammar()
    syncs = {"n": 0}

    def counting(name):
        original = getattr(torch.Tensor, name)

        def wrapped(self, *args, **kwargs):
            syncs["n"] += 1
            return original(self, *args, **kwargs)
        return wrapped

    for name in ("__bool__", "__int__", "__float__", "item", "tolist", "nonzero"):  # each waits for the device
        monkeypatch.setattr(torch.Tensor, name, counting(name))
    counts = {}
    for n in (1, 8):
        syncs["n"] = 0
        rows = generate_tokens(model.decoder, cond, tok.bos_id, g, SamplingConfig(max_new_tokens=200, sync_every=n))
        counts[n] = syncs["n"]
    steps = max(len(r["tokens"]) for r in rows) - 1
    assert steps > 40  # long enough for the count to tell
    assert counts[8] <= steps / 8 + 3  # was one (or two) per generated token
    assert counts[1] >= steps  # the counter sees them


@pytest.mark.parametrize("conditioning", ["prefix", "cross_attention"])
def test_batched_rows_of_different_lengths_equal_each_alone(conditioning):
    tok = TOKENIZERS["edgerunner"]()
    model, _, cond = model_and_cond(tok, conditioning)
    g = tok.grammar()
    s = SamplingConfig(max_new_tokens=120)
    batched = generate_tokens(model.decoder, cond, tok.bos_id, g, s)
    assert len({len(r["tokens"]) for r in batched}) > 1  # the rows really finish at different steps
    for i, row in enumerate(batched):
        alone = generate_tokens(model.decoder, cond[i : i + 1], tok.bos_id, g, s)[0]
        np.testing.assert_array_equal(row["tokens"], alone["tokens"])


def test_seeded_sampling_is_reproducible():
    tok = SoupTokenizer()
    model, _, cond = model_and_cond(tok, scale=1.0)
    g = tok.grammar()
    runs = [generate_tokens(model.decoder, cond, tok.bos_id, g,
                            SamplingConfig(temperature=1.0, top_k=5, top_p=0.9, max_new_tokens=40, seed=s))
            for s in (7, 7, 8)]
    same = all(np.array_equal(a["tokens"], b["tokens"]) for a, b in zip(runs[0], runs[1], strict=True))
    other = all(np.array_equal(a["tokens"], b["tokens"]) for a, b in zip(runs[0], runs[2], strict=True))
    assert same and not other


@pytest.mark.slow
@pytest.mark.parametrize("name", ["edgerunner", "bpt"])
def test_thousand_constrained_samples_all_parse(name):
    tok = TOKENIZERS[name]()
    torch.manual_seed(0)
    model = build_model(tiny_config(conditioning="cross_attention"), tok).eval()
    cond = torch.randn(1000, 8, 16)
    g = tok.grammar()
    rows = generate_tokens(model.decoder, cond, tok.bos_id, g,
                           SamplingConfig(temperature=1.0, max_new_tokens=96, seed=3))
    finished = 0
    for r in rows:
        assert g.accepts_prefix(r["tokens"])  # every step obeyed the grammar, cut off or not
        if not r["finished"]:
            assert len(r["tokens"]) == 97
            continue
        finished += 1
        assert g.accepts(r["tokens"])
        parsed = parse_object_sequence(tok, r["tokens"])
        assert parsed.complete and parsed.error is None and parsed.corners.shape == (8, 3)
        v, f = tok.decode(parsed.mesh_tokens)
        assert f.size == 0 or (f.min() >= 0 and f.max() < len(v))
    assert finished >= 100  # many random rows end within the cap, and those are the ones checked in full


def test_generate_objects_decodes_and_reports_the_cap():
    tok = TOKENIZERS["edgerunner"]()
    model, batch, _ = model_and_cond(tok, "prefix", dtype=torch.float32, scale=1.0)
    objs = generate_objects(model, batch, tok, SamplingConfig(temperature=1.0, max_new_tokens=400, seed=0))
    assert len(objs) == 5
    for o in objs:
        assert o.tokens[0] == tok.bos_id
        if o.error is None:
            assert o.corners.shape == (8, 3) and o.vertices is not None and o.faces is not None
            v, f = tok.decode(parse_object_sequence(tok, o.tokens).mesh_tokens)
            np.testing.assert_array_equal(f, o.faces)
    again = model.generate(batch, tok, SamplingConfig(temperature=1.0, max_new_tokens=400, seed=0))
    assert all(np.array_equal(a.tokens, b.tokens) for a, b in zip(objs, again, strict=True))  # seeded
    with pytest.raises(ValueError, match="max_new_tokens"):
        model.generate(batch, tok, SamplingConfig(max_new_tokens=model.cfg.max_seq_len + 1))
    capped = generate_objects(model, batch, tok, SamplingConfig(max_new_tokens=10))
    for o in capped:  # 10 tokens cannot even finish the 24-token pose
        assert o.error.startswith("hit the max-token cap (10 tokens)") and o.corners is None
        assert len(o.tokens) == 11


def test_stage1_mode_stops_at_sep():
    tok = TOKENIZERS["bpt"]()
    model, batch, _ = model_and_cond(tok, "cross_attention", dtype=torch.float32, scale=1.0)
    objs = generate_objects(model, batch, tok, SamplingConfig(temperature=1.0, max_new_tokens=200), stage1=True)
    for o in objs:
        assert len(o.tokens) == tok.pose_length + 2 and o.tokens[-1] == tok.sep_id
        assert o.error is None and o.corners.shape == (8, 3) and o.vertices is None
        assert math.isfinite(float(o.corners.sum()))


@pytest.mark.gpu
@pytest.mark.parametrize("conditioning", ["prefix", "cross_attention"])
def test_cuda_generation_matches_cpu_and_stays_in_the_grammar(conditioning):
    tok = TOKENIZERS["edgerunner"]()
    model, batch, cond = model_and_cond(tok, conditioning)
    g = tok.grammar()
    s = SamplingConfig(max_new_tokens=100)
    cpu = generate_tokens(model.decoder, cond, tok.bos_id, g, s)
    model.cuda()
    cuda = generate_tokens(model.decoder, cond.cuda(), tok.bos_id, g, s)
    for a, b in zip(cpu, cuda, strict=True):  # float64 on both devices: the same greedy choices
        np.testing.assert_array_equal(a["tokens"], b["tokens"])
    batch = {k: v.cuda() if torch.is_tensor(v) else v for k, v in batch.items()}
    objs = generate_objects(model.float(), batch, tok, SamplingConfig(temperature=1.0, max_new_tokens=300))
    for o in objs:
        assert g.accepts_prefix(o.tokens)
        assert o.error is None or o.error.startswith("hit the max-token cap")


def test_a_grammar_dead_end_ends_the_row_unfinished():
    from pixarmesh.tokenizers.grammar import GrammarBuilder

    tok = SoupTokenizer()  # vocabulary of 12; the grammar below: <bos> then 5, then nothing is allowed
    model, _, cond = model_and_cond(tok, scale=1.0)
    b = GrammarBuilder(tok.vocab_size)
    start, a, stuck, done = b.state("start"), b.state("a"), b.state("stuck"), b.state("done")
    b.allow(start, [tok.bos_id], a)
    b.allow(a, [5], stuck)
    b.accept(done)
    g = b.build(start)
    rows = generate_tokens(model.decoder, cond, tok.bos_id, g, SamplingConfig(temperature=1.0, max_new_tokens=20))
    assert all(r["tokens"].tolist() == [tok.bos_id, 5] and not r["finished"] for r in rows)


def test_forced_prefix_continues_like_free_greedy_and_is_checked():
    tok = TOKENIZERS["edgerunner"]()
    model, _, cond = model_and_cond(tok, "prefix")
    g = tok.grammar()
    s = SamplingConfig(max_new_tokens=120)
    free = generate_tokens(model.decoder, cond, tok.bos_id, g, s)
    prefix = torch.as_tensor(np.stack([r["tokens"][:30] for r in free]))  # <bos>, pose, <sep>, 4 mesh
    forced = generate_tokens(model.decoder, cond, tok.bos_id, g, s, prefix=prefix)
    for a, b in zip(free, forced, strict=True):
        np.testing.assert_array_equal(a["tokens"], b["tokens"])
    prefix[1, 0] = tok.eos_id  # not a <bos>: the grammar rejects it
    with pytest.raises(ValueError, match=r"not allowed by the grammar in rows \[1\]"):
        generate_tokens(model.decoder, cond, tok.bos_id, g, s, prefix=prefix)


def test_cached_equals_uncached_under_the_released_bpt_switches():
    """qk-norm x 10, cross-attention memory K/V, no attention bias, head_dim 16: the cache (memory K/V
    cached once, normalised keys, rows dropped as they finish at different steps) changes nothing."""
    tok = TOKENIZERS["bpt"]()
    torch.manual_seed(0)
    cfg = tiny_config(conditioning="cross_attention", attn_qk_norm_scale=10.0, cross_mem_kv=4, attn_bias=False,
                      head_dim=16, lm_head_bias=True, cond_head_proj=True)
    model = build_model(cfg, tok).to(torch.float64).eval()
    with torch.no_grad():
        for p in model.decoder.parameters():
            p.mul_(3.0)
        model.decoder.lm_head.bias[tok.eos_id] = 2.0  # rows end after different numbers of faces
    cond = model.encode(synthetic_batch(tok, objects_per_image=(3, 3), dtype=torch.float64))
    g = tok.grammar()
    cached = generate_tokens(model.decoder, cond, tok.bos_id, g, SamplingConfig(max_new_tokens=120, sync_every=3))
    uncached = generate_tokens(model.decoder, cond, tok.bos_id, g, SamplingConfig(max_new_tokens=120, use_cache=False))
    lengths = {len(r["tokens"]) for r in cached if r["finished"]}
    for a, b in zip(cached, uncached, strict=True):
        np.testing.assert_array_equal(a["tokens"], b["tokens"])
        assert a["finished"] == b["finished"]
    assert len(lengths) >= 3  # rows leave the batch at different steps: keep(rows) is exercised


def test_qk_norm_cache_stays_in_the_attention_dtype(monkeypatch):
    """CUDA autocast computes the l2 norm in fp32, so F.normalize of bf16 keys returns fp32 there; the
    cache must still hold bf16 keys beside bf16 values (half the memory; SDPA casts them to bf16 anyway).
    Simulated on the CPU by a normalize that returns fp32 as CUDA autocast's does."""
    import pixarmesh.models.decoder as dec_mod
    from pixarmesh.models.decoder import Decoder
    from pixarmesh.schema import ModelConfig

    normalize = torch.nn.functional.normalize
    monkeypatch.setattr(dec_mod.F, "normalize", lambda x, dim=-1: normalize(x.float(), dim=dim))
    cfg = ModelConfig(n_layer=1, n_embd=32, n_head=2, max_seq_len=16, latent_dim=8, num_latents=3,
                      conditioning="cross_attention", attn_qk_norm_scale=10.0, cross_mem_kv=2, attn_bias=False)
    d = Decoder(cfg, 20).eval()
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        _, cache = d.prefill(torch.tensor([[1, 2, 3]]), torch.randn(1, 3, 8), capacity_tokens=8)
    assert cache.k[0].dtype == cache.v[0].dtype == torch.bfloat16
    assert cache.cross[0][0].dtype == cache.cross[0][1].dtype == torch.bfloat16


@pytest.mark.parametrize("use_cache", [True, False])
def test_generation_builds_no_autograd_graph(monkeypatch, use_cache):
    tok = TOKENIZERS["edgerunner"]()
    model, _, cond = model_and_cond(tok, "prefix")
    cond = cond.detach().requires_grad_(True)  # a graph would reach it through every step
    seen = []
    step, forward = model.decoder.step, model.decoder.forward

    def record(fn):
        def wrapped(*args, **kwargs):
            seen.append(torch.is_grad_enabled())
            return fn(*args, **kwargs)
        return wrapped

    monkeypatch.setattr(model.decoder, "step", record(step))
    monkeypatch.setattr(model.decoder, "forward", record(forward))
    generate_tokens(model.decoder, cond, tok.bos_id, tok.grammar(), SamplingConfig(max_new_tokens=8, use_cache=use_cache))
    assert seen and not any(seen)
