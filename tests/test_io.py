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


def _tree(root):
    """{relative path: bytes or 'dir'} of everything under root."""
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else "dir") for p in sorted(root.rglob("*"))}


def test_output_dir_refuses_a_folder_it_did_not_write(tmp_path):
    from pixarmesh.errors import OutputExistsError
    from pixarmesh.io import atomic_output_dir

    out = tmp_path / "mine"
    (out / "photos").mkdir(parents=True)
    (out / "thesis.tex").write_text("years of work")
    (out / "photos" / "a.jpg").write_bytes(b"\xff\xd8")
    before = _tree(tmp_path)
    with pytest.raises(OutputExistsError, match=r"mine is not empty \(photos, thesis.tex\).*--overwrite"):
        with atomic_output_dir(out, "make-toy-data") as d:
            (d / "meta").mkdir()
    assert _tree(tmp_path) == before
    with atomic_output_dir(out, "make-toy-data", overwrite=True) as d:  # only its own entries are added
        (d / "meta").mkdir()
        (d / "meta" / "x.jsonl").write_text("{}")
    after = _tree(out)
    assert after["thesis.tex"] == b"years of work" and after["photos/a.jpg"] == b"\xff\xd8"
    assert after["meta/x.jsonl"] == b"{}"


def test_output_dir_rerun_replaces_only_its_own_entries(tmp_path):
    from pixarmesh.io import OUTPUTS_MANIFEST, atomic_output_dir

    out = tmp_path / "toy"
    with atomic_output_dir(out, "make-toy-data") as d:
        (d / "packed").mkdir()
        (d / "packed" / "old").write_text("1")
        (d / "stale.json").write_text("old")
    (out / "processed").mkdir()  # another command's output
    (out / "processed" / "m.ply").write_text("mesh")
    with atomic_output_dir(out, "make-toy-data") as d:  # a rerun needs no --overwrite
        (d / "packed").mkdir()
        (d / "packed" / "new").write_text("2")
    assert sorted(p.name for p in out.iterdir()) == [OUTPUTS_MANIFEST, "packed", "processed"]
    assert [p.name for p in (out / "packed").iterdir()] == ["new"]  # replaced whole, stale.json gone
    assert (out / "processed" / "m.ply").read_text() == "mesh"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["toy"]  # no temporary left


def test_output_dir_that_is_a_file_is_refused(tmp_path):
    from pixarmesh.errors import OutputExistsError
    from pixarmesh.io import atomic_output_dir

    f = tmp_path / "photo.png"
    f.write_bytes(b"png")
    with pytest.raises(OutputExistsError, match="is a file"):
        with atomic_output_dir(f, "reconstruct"):
            pass
    assert f.read_bytes() == b"png"


def test_written_files_and_folders_honour_the_umask(tmp_path):
    import os
    import stat

    from pixarmesh.io import atomic_output_dir

    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "f.txt", "x")
        with atomic_dir(tmp_path / "d") as d:
            (d / "a").write_text("1")
        with atomic_output_dir(tmp_path / "o", "eval") as d:
            (d / "a").write_text("1")
        os.umask(0o077)
        atomic_write_text(tmp_path / "private.txt", "x")
    finally:
        os.umask(old)
    mode = lambda p: stat.S_IMODE(p.stat().st_mode)  # noqa: E731
    assert mode(tmp_path / "f.txt") == 0o644
    assert mode(tmp_path / "d") == 0o755 and mode(tmp_path / "o") == 0o755
    assert mode(tmp_path / "private.txt") == 0o600
