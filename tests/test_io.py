"""Atomic writes: the target is replaced whole or not at all."""

from __future__ import annotations

import pytest

from pixarmesh.io import atomic_dir, atomic_open, atomic_write_text


def test_atomic_write_replaces_target(tmp_path):
    p = tmp_path / "deep" / "f.txt"
    atomic_write_text(p, "one")
    atomic_write_text(p, "two")
    assert p.read_text() == "two"
    assert [x.name for x in p.parent.iterdir()] == ["f.txt"]


def test_failed_write_leaves_old_content_and_no_temp(tmp_path):
    p = tmp_path / "f.txt"
    atomic_write_text(p, "old")
    with pytest.raises(RuntimeError):
        with atomic_open(p, "w") as f:
            f.write("half")
            raise RuntimeError("crash mid-write")
    assert p.read_text() == "old"
    assert [x.name for x in tmp_path.iterdir()] == ["f.txt"]


def test_atomic_dir(tmp_path):
    target = tmp_path / "out"
    with atomic_dir(target) as d:
        (d / "a").write_text("1")
    assert (target / "a").read_text() == "1"
    with pytest.raises(ValueError):
        with atomic_dir(target) as d:
            (d / "b").write_text("2")
            raise ValueError
    assert sorted(x.name for x in target.iterdir()) == ["a"]
    assert sorted(x.name for x in tmp_path.iterdir()) == ["out"]
