"""Sequence diagnostics: the teacher-forced greedy hits say exactly what forced generation does."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pixarmesh.eval.sequence_diagnostics import (
    IDENTITIES,
    agreeing_run,
    greedy_hits,
    mesh_identity,
    summarize,
)
from pixarmesh.models.generate import SamplingConfig, generate_tokens
from pixarmesh.models.pixarmesh import build_model
from tests.models.model_helpers import SoupTokenizer, synthetic_batch, tiny_config

MESH_START = 26  # <bos>, 24 pose tokens, <sep>


def _trained(steps: int):
    """A tiny model after `steps` Adam steps on its own 3-object batch (20 steps: partly learned)."""
    tok = SoupTokenizer()
    torch.manual_seed(0)
    model = build_model(tiny_config(face_count_dropout=0.0), tok)
    batch = synthetic_batch(tok, objects_per_image=(2, 1))
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    for _ in range(steps):
        loss = model(batch)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    return model.eval(), tok, batch


def _generated_run(model, tok, batch, forced: int, num_faces="gt") -> list[int]:
    """Tokens greedy generation reproduces after `forced` GT tokens, before its first difference."""
    with torch.no_grad():
        cond = model.encode(batch)
    rows = generate_tokens(model.decoder, cond, tok.bos_id, tok.grammar(), SamplingConfig(max_new_tokens=200),
                           num_faces=batch["num_faces"] if num_faces == "gt" else None, prefix=batch["tokens"][:, :forced])
    out = []
    for gt, row in zip(batch["tokens"].numpy(), rows, strict=True):
        gt = gt[gt != tok.pad_id]
        gen = row["tokens"]
        n = min(len(gt), len(gen))
        out.append(next((i for i in range(forced, n) if gt[i] != gen[i]), n) - forced)
    return out


@pytest.mark.parametrize("steps", [0, 20, 30])
def test_agreeing_runs_equal_what_forced_greedy_generation_reproduces(steps):
    model, tok, batch = _trained(steps)
    hits, valid = (x.numpy() for x in greedy_hits(model, batch, tok.grammar(), tok.pad_id, batch["num_faces"]))
    runs = []
    for forced in (1, 10, MESH_START, MESH_START + 4, MESH_START + 9):
        run, _ = agreeing_run(hits, valid, forced)
        assert run.tolist() == _generated_run(model, tok, batch, forced), forced
        runs += run.tolist()
    if steps:
        assert len(set(runs)) > 2  # a partly learned model: runs of different lengths, not all 0 or all complete
    # unknown face counts (what `infer` uses): the same equivalence
    hits, valid = (x.numpy() for x in greedy_hits(model, batch, tok.grammar(), tok.pad_id, None))
    for forced in (MESH_START, MESH_START + 4):
        assert agreeing_run(hits, valid, forced)[0].tolist() == _generated_run(model, tok, batch, forced, None)


def test_a_memorized_batch_is_reproduced_exactly_and_an_untrained_one_is_not():
    model, tok, batch = _trained(150)
    hits, valid = (x.numpy() for x in greedy_hits(model, batch, tok.grammar(), tok.pad_id, batch["num_faces"]))
    s = summarize(hits, valid, MESH_START, prefixes=(0, 6))
    assert s["pose_accuracy"] == 1.0 and s["mesh_accuracy"] == 1.0 and s["after_prefix"][0]["exact"] == 1.0
    lengths = (batch["tokens"] != tok.pad_id).sum(1).numpy()
    assert s["after_prefix"][0]["mean"] == pytest.approx(float(np.mean(lengths - MESH_START)))
    assert _generated_run(model, tok, batch, MESH_START) == (lengths - MESH_START).tolist()
    model, tok, batch = _trained(0)
    hits, valid = (x.numpy() for x in greedy_hits(model, batch, tok.grammar(), tok.pad_id, batch["num_faces"]))
    s = summarize(hits, valid, MESH_START)
    assert s["mesh_accuracy"] < 0.5 and s["after_prefix"][0]["exact"] == 0.0
    assert hits[:, MESH_START - 2].all()  # <sep>, the only token the grammar allows after the pose, is always hit


def test_agreeing_run_and_summary_hand_example():
    # row 0: targets hit, hit, miss, hit; row 1: hit, hit, hit, then padding
    hits = np.array([[1, 1, 0, 1], [1, 1, 1, 0]], bool)
    valid = np.array([[1, 1, 1, 1], [1, 1, 1, 0]], bool)
    run, exact = agreeing_run(hits, valid, 1)
    assert run.tolist() == [2, 3] and exact.tolist() == [False, True]
    run, exact = agreeing_run(hits, valid, 4)
    assert run.tolist() == [1, 0] and exact.tolist() == [True, True]
    run, exact = agreeing_run(hits, valid, 9)  # all forced, past the end
    assert run.tolist() == [0, 0] and exact.tolist() == [True, True]
    with pytest.raises(ValueError, match="forced"):
        agreeing_run(hits, valid, 0)
    # mesh_start 2: target 0 is the "pose" part; mesh targets are 1.. (row 0: 1, 0, 1; row 1: 1, 1)
    s = summarize(hits, valid, 2, prefixes=(0, 2), windows=((0, 1), (1, None)))
    assert s["pose_accuracy"] == 1.0 and s["mesh_accuracy"] == pytest.approx(4 / 5)
    assert s["mesh_accuracy_by_position"] == {"0-1": 1.0, "1-": pytest.approx(2 / 3)}
    assert s["after_prefix"][0] == {"objects": 2, "mean": 1.5, "median": 1.5, "exact": 0.5}
    assert s["after_prefix"][2] == {"objects": 1, "mean": 1.0, "median": 1.0, "exact": 1.0}  # row 1 has nothing left


def test_a_sequence_the_grammar_rejects_is_named():
    model, tok, batch = _trained(0)
    batch["tokens"][1, 5] = tok.eos_id  # <eos> inside the pose
    with pytest.raises(ValueError, match=r"rejects: row 1 at token 5 \(id 2\)$"):
        greedy_hits(model, batch, tok.grammar(), tok.pad_id, batch["num_faces"])


def test_mesh_identity_by_hand():
    catalogue = {"a1": np.array([1, 2, 3, 4]), "a2": np.array([1, 2, 5, 6]), "b1": np.array([7, 8, 9, 9]),
                 "b2": np.array([1, 2, 3, 8]), "c1": np.array([4, 4])}
    class_of = {"a1": 0, "a2": 0, "b1": 1, "b2": 1, "c1": 2}
    right, same, other, none = IDENTITIES
    assert mesh_identity(np.array([1, 2, 3, 4, 0]), "a1", catalogue, class_of, 3) == right
    assert mesh_identity(np.array([1, 2, 5]), "a1", catalogue, class_of, 3) == same
    assert mesh_identity(np.array([7, 8, 9]), "a1", catalogue, class_of, 3) == other
    assert mesh_identity(np.array([1, 9, 9]), "a1", catalogue, class_of, 3) == none
    assert mesh_identity(np.array([1, 2]), "a1", catalogue, class_of, 3) == none  # stopped before k tokens
    # a1 and b2 share their first 3 tokens: both match, the object's own model first, then its class
    assert mesh_identity(np.array([1, 2, 3]), "b2", catalogue, class_of, 3) == right
    assert mesh_identity(np.array([1, 2, 3]), "a2", catalogue, class_of, 3) == same
    assert mesh_identity(np.array([1, 2, 3, 8]), "a1", catalogue, class_of, 4) == other  # k = 4 tells them apart
    assert mesh_identity(np.array([4, 4]), "c1", catalogue, class_of, 3) == right  # a mesh shorter than k, whole
    with pytest.raises(ValueError, match="k must be"):
        mesh_identity(np.array([1]), "a1", catalogue, class_of, 0)
    with pytest.raises(ValueError, match="not in the catalogue"):
        mesh_identity(np.array([1]), "zz", catalogue, class_of, 3)
