"""Checkpoints: atomic layout, pruning, last/best links, corrupt fallback, strict weight loading."""

from __future__ import annotations

import os
import signal

import pytest
import torch

from pixarmesh.train.checkpoint import (
    CheckpointManager,
    WeightLoadError,
    load_state_into,
    read_weights,
    save_weights,
)
from pixarmesh.train.preemption import PreemptionFlag


def weights(v: float) -> dict:
    return {"a.weight": torch.full((2, 3), v), "b.bias": torch.full((3,), v)}


def test_save_keeps_last_k_and_best(tmp_path):
    m = CheckpointManager(tmp_path, keep_last=2)
    for step in (10, 20, 30, 40):
        m.save(step, weights(step), {"step": step}, metrics={"val": -step if step != 20 else -100},
               is_best=step in (10, 20))
    steps = [s for s, _ in m.step_dirs()]
    assert steps == [20, 30, 40]  # last two, plus the best (20) which pruning must keep
    assert os.readlink(m.dir / "last") == "step_00000040"
    assert os.readlink(m.dir / "best") == "step_00000020"
    assert torch.equal(read_weights(tmp_path)["a.weight"], torch.full((2, 3), 40.0))  # run dir resolves to last
    assert not [p for p in m.dir.iterdir() if p.name.startswith(".")]  # no temporary leftovers


def test_corrupt_latest_falls_back_with_warning(tmp_path):
    m = CheckpointManager(tmp_path, keep_last=3)
    m.save(1, weights(1.0), {"step": 1})
    m.save(2, weights(2.0), {"step": 2})
    newest = m.dir / "step_00000002" / "model.safetensors"
    newest.write_bytes(newest.read_bytes()[:50])  # truncated by a crash of the storage layer
    with pytest.warns(UserWarning, match="step_00000002 is unreadable"):
        ck = m.latest_valid()
    assert ck.step == 1 and ck.training_state == {"step": 1}
    assert torch.equal(ck.weights["b.bias"], torch.full((3,), 1.0))


def _flip_a_weight_byte(path):
    """Overwrite one float of the tensor data with NaN bits, keeping the file size (a silent storage fault)."""
    data = bytearray(path.read_bytes())
    data[-4:] = b"\x00\x00\xc0\x7f"
    path.write_bytes(bytes(data))


def test_same_size_corruption_is_caught_by_the_checksum_and_falls_back(tmp_path):
    from pixarmesh.train.checkpoint import WeightLoadError, read_weights

    m = CheckpointManager(tmp_path, keep_last=3)
    m.save(1, weights(1.0), {"step": 1})
    m.save(2, weights(2.0), {"step": 2})
    newest = m.dir / "step_00000002" / "model.safetensors"
    size = newest.stat().st_size
    _flip_a_weight_byte(newest)
    assert newest.stat().st_size == size
    with pytest.warns(UserWarning, match="step_00000002 is unreadable .*does not match the SHA-256"):
        ck = m.latest_valid()
    assert ck.step == 1 and torch.equal(ck.weights["b.bias"], torch.full((3,), 1.0))
    with pytest.raises(WeightLoadError, match="step_00000002/model.safetensors.*does not match the SHA-256"):
        read_weights(m.dir / "step_00000002")  # inference refuses it too
    assert torch.equal(read_weights(m.dir / "step_00000001")["b.bias"], torch.full((3,), 1.0))


def test_empty_run_dir_has_no_checkpoint(tmp_path):
    assert CheckpointManager(tmp_path).latest_valid() is None


def test_tied_weights_are_saved(tmp_path):
    shared = torch.randn(4, 4)
    save_weights({"emb.weight": shared, "head.weight": shared}, tmp_path / "w.safetensors")
    back = read_weights(tmp_path / "w.safetensors")
    assert torch.equal(back["emb.weight"], back["head.weight"])


def test_strict_loading_reports_every_key():
    model = torch.nn.Sequential(torch.nn.Linear(3, 2), torch.nn.Linear(2, 2))
    state = {k: v.clone() for k, v in model.state_dict().items()}
    state.pop("1.bias")
    state["0.weight"] = torch.zeros(5, 3)
    state["extra"] = torch.zeros(1)
    with pytest.raises(WeightLoadError) as e:
        load_state_into(model, state, source="ckpt")
    msg = str(e.value)
    assert "1 missing key(s): 1.bias" in msg and "unexpected key(s): extra" in msg
    assert "0.weight (file (5, 3) vs model (2, 3))" in msg
    before = model[0].weight.clone()
    with pytest.warns(UserWarning, match="loading with"):
        report = load_state_into(model, state, allow_missing=True, allow_unexpected=True, allow_mismatched=True)
    assert torch.equal(model[0].weight, before)  # a mismatched key keeps the model's value
    assert report.missing == ["1.bias"]
    clean = load_state_into(model, model.state_dict())
    assert clean.clean


def test_preemption_flag_catches_signals():
    flag = PreemptionFlag()
    try:
        assert not flag.requested
        os.kill(os.getpid(), signal.SIGUSR1)
        assert flag.requested and flag.signal_name == "SIGUSR1"
    finally:
        flag.restore()
    assert signal.getsignal(signal.SIGUSR1) is signal.SIG_DFL
