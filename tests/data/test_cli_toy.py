"""`pixarmesh make-toy-data`: writes the world, rejects bad sizes, never leaves a half-written folder."""

from __future__ import annotations

import json

import pytest

from pixarmesh.cli import main
from pixarmesh.data.front3d import PackedReader


def test_make_toy_data_command(tmp_path, capsys):
    out = tmp_path / "toy"
    assert main(["make-toy-data", "--out", str(out), "--scenes", "3", "--seed", "1", "--height", "20",
                 "--width", "28"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["splits"] == {"train": 1, "val": 1, "test": 1}
    assert json.loads((out / "summary.json").read_text()) == summary
    reader = PackedReader(out)
    rec = reader.record("test", 0)
    assert rec.image.shape == (20, 28, 3)
    assert [x["image_id"] for x in reader.eval_subset("test_scene")] == [rec.uid]
    assert main(["make-toy-data", "--out", str(tmp_path / "bad"), "--scenes", "0"]) == 2
    assert not (tmp_path / "bad").exists()


def test_a_failure_leaves_nothing_behind(tmp_path, monkeypatch):
    from pixarmesh.data.toy import writer

    def boom(*args, **kwargs):
        raise RuntimeError("renderer crashed")

    monkeypatch.setattr(writer, "render", boom)
    with pytest.raises(RuntimeError, match="renderer crashed"):
        writer.generate_toy_world(tmp_path / "toy", 2, 0, 16, 16)
    assert list(tmp_path.iterdir()) == []  # neither the folder nor a temporary sibling
