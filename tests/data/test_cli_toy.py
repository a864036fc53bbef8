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


def _tree(root):
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else "dir") for p in sorted(root.rglob("*"))}


def test_a_folder_it_did_not_write_is_refused_and_kept(tmp_path, capsys):
    out = tmp_path / "home"
    (out / "photos").mkdir(parents=True)
    (out / "thesis.tex").write_text("\\documentclass{article}")
    (out / "photos" / "a.jpg").write_bytes(b"\xff\xd8\xff")
    before = _tree(out)
    args = ["make-toy-data", "--out", str(out), "--scenes", "1", "--height", "16", "--width", "16"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not empty" in err and "--overwrite" in err
    assert _tree(out) == before
    assert main([*args, "--overwrite"]) == 0  # only the toy world's own entries are written
    after = _tree(out)
    assert {k: after[k] for k in before} == before
    assert "packed" in after and "summary.json" in after


def test_regenerating_a_world_keeps_its_processed_folder(tmp_path):
    out = tmp_path / "toy"
    args = ["make-toy-data", "--out", str(out), "--scenes", "1", "--height", "16", "--width", "16"]
    assert main(args) == 0
    (out / "processed").mkdir()
    (out / "processed" / "toy-bed-000.ply").write_text("preprocess output")
    assert main([*args, "--seed", "5"]) == 0
    assert (out / "processed" / "toy-bed-000.ply").read_text() == "preprocess output"
    assert json.loads((out / "summary.json").read_text())["seed"] == 5
