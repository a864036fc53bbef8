"""The released BPT's decoding as `model.decode_constraint: official` (official-weights.md §3.3 B11):
an unconstrained 17-token layout and an unconstrained mesh that stops on <eos>, read as the release
reads it; sampling filters the raw logits with top-k then top-p before the temperature, as
x-transformers' filters do."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pixarmesh.geometry.boxes import box_corners
from pixarmesh.models.generate import SamplingConfig, _choose, filter_logits
from pixarmesh.models.official_decoding import layout_tokens, official_grammar, parse_official
from pixarmesh.tokenizers import build_tokenizer

TOK = build_tokenizer("bpt", resolution=64, blocks_per_axis=4, reference_compat=True)
ROWS = 4288  # 4228 ids padded to a multiple of 64


def run(grammar, tokens):
    """(accepted, state) after feeding `tokens`; None where a token is not allowed."""
    allowed, nxt = grammar.torch_tables("cpu")
    state = grammar.start
    for t in tokens:
        if not allowed[state, t]:
            return None
        state = int(nxt[state, t])
    return bool(grammar.accepting[state]), state


def test_layout_and_mesh_are_unconstrained_until_eos():
    g = official_grammar(TOK, ROWS)
    assert layout_tokens(TOK) == 17
    anything = [TOK.bos_id] + [ROWS - 1, TOK.sep_id, TOK.eos_id] + [5] * 14  # any 17 layout ids, <eos> included
    accepted, state = run(g, anything)
    assert not accepted and state == g.mesh_start
    mesh = [TOK.patch_base, TOK.offset_base, ROWS - 1, TOK.sep_id, TOK.bos_id, 3]  # padding ids too
    assert run(g, anything + mesh) == (False, g.mesh_start)
    assert run(g, anything + mesh + [TOK.eos_id])[0] is True
    assert run(g, anything + [TOK.eos_id, TOK.pad_id])[0] is True


def test_parse_reads_pose_keeps_the_17th_and_stops_at_eos():
    corners = box_corners(np.array([0.1, -0.2, 0.05]), np.array([0.4, 0.3, 0.5]), 0.3)
    pose = TOK.encode_pose(corners)
    mesh = np.array([TOK.patch_base + 1, TOK.offset_base + 7, TOK.offset_base + 9, TOK.offset_base + 20])
    seq = np.concatenate([[TOK.bos_id], pose, [TOK.bos_id], mesh, [TOK.eos_id], [TOK.pad_id]])
    got, tokens, error = parse_official(TOK, seq)
    assert error is None and np.array_equal(tokens, mesh)
    assert np.allclose(got, TOK.decode_pose(pose))
    assert parse_official(TOK, seq[:-3])[2] == "no <eos>: the mesh was cut off"
    bad = seq.copy()
    bad[1] = TOK.eos_id  # a pose slot holding <eos>: the release's unconstrained layout can produce it
    assert "not 16 pose tokens" in parse_official(TOK, bad)[2]


def test_filters_on_raw_logits_equal_x_transformers():
    xt = pytest.importorskip("x_transformers.autoregressive_wrapper")
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(4, ROWS, generator=g) * 3
    want = torch.softmax(xt.top_p(xt.top_k(logits, k=50), thres=0.95) / 0.5, dim=-1)  # OFF joint_filter, then T
    got = torch.softmax(filter_logits(logits, 50, 0.95) / 0.5, dim=-1)
    assert torch.equal(got > 0, want > 0) and (got - want).abs().max().item() < 1e-6
    temperature_first = torch.softmax(filter_logits(logits / 0.5, 50, 0.95), dim=-1)
    assert not torch.equal(temperature_first > 0, want > 0)  # the order matters for top-p
    s = SamplingConfig(temperature=0.5, top_k=50, top_p=0.95, filter_first=True)
    draws = _choose(logits, s, torch.Generator().manual_seed(3))
    assert torch.equal(draws, torch.multinomial(want, 1, generator=torch.Generator().manual_seed(3))[:, 0])
