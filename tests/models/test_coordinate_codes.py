"""Coordinate codes: their values, the tokenizers' coordinate groups, and the model rows they start."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from pixarmesh.models.coordinate_codes import coordinate_codes
from pixarmesh.models.pixarmesh import build_model
from pixarmesh.tokenizers.bpt import BPTTokenizer
from pixarmesh.tokenizers.edgerunner import EdgeRunnerTokenizer
from tests.models.model_helpers import SoupTokenizer, tiny_config


def test_codes_hand_values_and_norm():
    # dim 4, one axis -> 2 frequencies: pi/2 and pi * 4 / 2 = 2 pi (bins = 4)
    code = coordinate_codes(torch.tensor([[0.5]]), dim=4, bins=4)
    raw = torch.tensor([math.sin(math.pi / 4), math.sin(math.pi), math.cos(math.pi / 4), math.cos(math.pi)])
    expected = raw / raw.norm() * 0.02 * 2.0  # rows scaled to 0.02 * sqrt(dim)
    assert torch.allclose(code[0], expected.float(), atol=1e-7)


def test_nearer_bins_have_more_similar_codes():
    values = torch.linspace(-1, 1, 64)[:, None]
    code = coordinate_codes(values, dim=64, bins=64)
    sim = torch.nn.functional.cosine_similarity(code[32:33], code, dim=1)  # (64,)
    assert sim[32] == pytest.approx(1.0)
    assert (sim[33] < 1.0) and (sim[33] > sim[35] > sim[40])
    assert (sim[31] > sim[29] > sim[24])
    assert sim.argmax() == 32


def test_three_axis_codes_use_separate_channels():
    a = coordinate_codes(torch.tensor([[0.1, 0.2, 0.3], [0.9, 0.2, 0.3]]), dim=30, bins=8)
    # 30 channels / 3 axes = 10 per axis = 5 sin/cos pairs: axis 0 is channels 0..9 before scaling
    ratio = a[0, 10:] / a[1, 10:]
    assert torch.allclose(ratio, ratio[0].expand_as(ratio))  # axes 1 and 2 agree up to the row scale
    assert not torch.allclose(a[0, :10] / a[1, :10], ratio[0].expand(10))


def test_codes_reject_a_width_without_room():
    with pytest.raises(ValueError, match="no room"):
        coordinate_codes(torch.zeros(2, 3), dim=4, bins=8)


def test_edgerunner_groups_are_the_coordinate_tokens_and_their_bin_centres():
    tok = EdgeRunnerTokenizer(resolution=16)
    [(ids, values)] = tok.coordinate_groups()
    assert values.shape == (16, 1)
    for i, v in zip(ids, values[:, 0], strict=True):
        assert tok.encode_pose(np.full((8, 3), v))[0] == i
    assert tok.decode_pose(np.repeat(ids[5], 24))[0, 0] == values[5, 0]


def test_bpt_groups_put_block_centre_plus_offset_on_the_decoded_point():
    tok = BPTTokenizer(resolution=32, blocks_per_axis=4)
    (blocks, centres), (offsets, inside) = tok.coordinate_groups()
    assert np.array_equal(blocks, np.arange(tok.n_block_ids))  # patch-start ids keep their own rows
    rng = np.random.default_rng(0)
    corners = rng.uniform(-1, 1, size=(8, 3))
    pose = tok.encode_pose(corners)
    decoded = tok.decode_pose(pose)
    half_block = tok.offsets_per_axis / tok.resolution  # an offset value of 1 reaches the block's edge
    rebuilt = centres[pose[0::2]] + inside[pose[1::2] - offsets[0]] * half_block
    assert np.allclose(rebuilt, decoded)


@pytest.mark.parametrize("tok", [SoupTokenizer(), EdgeRunnerTokenizer(resolution=16), BPTTokenizer(resolution=16, blocks_per_axis=2)],
                         ids=["soup", "edgerunner", "bpt"])
def test_model_starts_coordinate_rows_from_codes_and_leaves_the_rest(tok):
    torch.manual_seed(0)
    plain = build_model(tiny_config(), tok)
    torch.manual_seed(0)
    coded = build_model(tiny_config(coordinate_init=True), tok)
    ids = np.concatenate([g[0] for g in tok.coordinate_groups()])
    others = np.setdiff1d(np.arange(tok.vocab_size), ids)
    d = coded.decoder
    for name in ("wte", "lm_head"):
        w, w0 = getattr(d, name).weight, getattr(plain.decoder, name).weight
        assert torch.equal(w[others], w0[others])
        assert not torch.allclose(w[ids], w0[ids])
    last = tok.coordinate_groups()[-1]
    bins = max(len(np.unique(last[1][:, a])) for a in range(last[1].shape[1]))
    assert torch.allclose(d.wte.weight[last[0]], coordinate_codes(torch.from_numpy(last[1]), d.cfg.n_embd, bins))
    assert torch.equal(d.wte.weight[ids], d.lm_head.weight[ids])
