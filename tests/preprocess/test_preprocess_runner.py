"""The runner and `pixarmesh preprocess`: bad files are counted, the rest finish, reruns resume."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh
from preprocess_meshes import sample_mesh_path

from pixarmesh import cli
from pixarmesh.preprocess import run_preprocess
from pixarmesh.preprocess.mesh_io import load_mesh
from pixarmesh.preprocess.sdf_shapes import sdf_mesh

GOOD = ["cube", "a/b/torus", "scene", "shape"]
BAD = {"broken": "unreadable", "a/nan": "NaN or infinite", "points": "no faces", "a/empty": "empty"}


def _write(path, data):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data) if isinstance(data, bytes) else path.write_text(data)


@pytest.fixture()
def input_folder(tmp_path):
    root = tmp_path / "in"
    root.mkdir()
    shutil.copy(sample_mesh_path("cube.obj"), root / "cube.obj")
    v, f = sdf_mesh("torus", 24)
    _write(root / "a/b/torus.ply", trimesh.Trimesh(v, f, process=False).export(file_type="ply"))
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box((1, 1, 1)), node_name="a")
    scene.add_geometry(trimesh.creation.box((1, 2, 1)), node_name="b", transform=trimesh.transformations.translation_matrix([3, 0, 0]))
    _write(root / "scene.glb", scene.export(file_type="glb"))
    v, f = sdf_mesh("sphere", 20)
    _write(root / "shape.off", trimesh.Trimesh(v, f, process=False).export(file_type="off"))
    _write(root / "broken.ply", "this is not a mesh\n")
    _write(root / "a/nan.obj", "v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n")
    _write(root / "points.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    _write(root / "a/empty.obj", "")
    _write(root / "notes.txt", "not a mesh suffix: ignored\n")
    return root


@pytest.mark.slow
def test_bad_files_are_counted_the_rest_finish_and_a_rerun_skips(input_folder, tmp_path):
    out = tmp_path / "out"
    rc = cli.main(["preprocess", str(input_folder), "--out", str(out), "--workers", "2", "--no-progress"])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["total"], summary["ok"], summary["failed"], summary["skipped"]) == (8, 4, 4, 0)
    reasons = {os.path.relpath(f["source"], input_folder): f["reason"] for f in summary["failures"]}
    assert set(reasons) == {f"{k}.{'ply' if k == 'broken' else 'obj'}" for k in BAD}
    for name, why in BAD.items():
        reason = next(r for k, r in reasons.items() if k.startswith(name + "."))
        assert why in reason and str(input_folder / name) in reason
    for name in GOOD:
        record = json.loads((out / f"{name}.json").read_text())
        v, f = load_mesh(out / f"{name}.ply")
        assert record["status"] == "ok" and record["faces"] == len(f) and record["vertices"] == len(v)
        assert set(record) >= {"source", "q", "target_faces", "faces", "vertices", "hausdorff", "centre", "scale", "tokens"}
        assert all(isinstance(record["tokens"][t], int) for t in ("edgerunner", "bpt"))
    for name in BAD:
        assert not (out / f"{name}.json").exists() and not (out / f"{name}.ply").exists()
    assert summary["faces"]["count"] == 4 and summary["faces"]["mean"] == pytest.approx(
        np.mean([json.loads((out / f"{n}.json").read_text())["faces"] for n in GOOD])
    )
    assert summary["tokens"]["edgerunner"]["count"] == 4
    # the GLB scene: two boxes (node transforms applied) -> 24 faces; the record maps back to local
    scene = json.loads((out / "scene.json").read_text())
    assert scene["faces"] == 24
    v, _ = load_mesh(out / "scene.ply")
    local = v / scene["scale"] + np.array(scene["centre"])
    assert np.allclose(local.min(0), [-0.5, -1.0, -0.5]) and np.allclose(local.max(0), [3.5, 1.0, 0.5])
    assert not list(out.rglob("*.tmp"))  # nothing half-written

    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.suffix in (".json", ".ply") and p.name != "summary.json"}
    again = run_preprocess(input_folder, out, workers=1, progress=False)
    assert (again["skipped"], again["processed"], again["ok"], again["failed"]) == (4, 4, 4, 4)
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps  # finished meshes were not recomputed
    assert again["faces"] == summary["faces"]


def test_max_tokens_rejects_and_a_rerun_keeps_the_rejection(tmp_path):
    shutil.copy(sample_mesh_path("cube.obj"), tmp_path / "cube.obj")
    v, f = sdf_mesh("sphere", 20)
    _write(tmp_path / "sphere.ply", trimesh.Trimesh(v, f, process=False).export(file_type="ply"))
    listing = tmp_path / "meshes.txt"
    listing.write_text("# two meshes and a missing one\ncube.obj\n\n" + str(tmp_path / "sphere.ply") + "\nmissing.obj\n")
    out = tmp_path / "out"
    summary = run_preprocess(listing, out, max_tokens=100, progress=False, tokenizers=("edgerunner",))
    assert (summary["total"], summary["ok"], summary["rejected"], summary["failed"]) == (3, 1, 1, 1)
    assert summary["failures"] == [{"source": str(tmp_path / "missing.obj"), "reason": f"{tmp_path / 'missing.obj'}: no such file"}]
    assert (out / "cube.json").exists() and (out / "cube.ply").exists()
    rejected = json.loads((out / "sphere.rejected.json").read_text())
    assert rejected["status"] == "rejected" and rejected["tokens"]["edgerunner"] > 100
    assert rejected["reason"] == f"edgerunner: {rejected['tokens']['edgerunner']} tokens > 100"
    assert not (out / "sphere.ply").exists() and not (out / "sphere.json").exists()
    assert summary["rejections"] == [{"source": str(tmp_path / "sphere.ply"), "reason": rejected["reason"]}]
    again = run_preprocess(listing, out, max_tokens=100, progress=False, tokenizers=("edgerunner",))
    assert (again["skipped"], again["processed"], again["rejected"], again["failed"]) == (2, 1, 1, 1)


def test_an_output_folder_inside_the_input_is_not_read_back(tmp_path):
    shutil.copy(sample_mesh_path("cube.obj"), tmp_path / "cube.obj")
    first = run_preprocess(tmp_path, tmp_path / "processed", progress=False, tokenizers=())
    second = run_preprocess(tmp_path, tmp_path / "processed", progress=False, tokenizers=())
    assert first["total"] == second["total"] == 1 and second["skipped"] == 1


def test_a_missing_input_is_a_usage_error(tmp_path, capsys):
    assert cli.main(["preprocess", str(tmp_path / "nope"), "--out", str(tmp_path / "out")]) == 2
    assert "neither a folder nor a list file" in capsys.readouterr().err
    assert cli.main(["preprocess", str(tmp_path), "--out", str(tmp_path / "o"), "--tokenizers", "nope"]) == 2


class _Bar:
    def __init__(self):
        self.n = 0

    def update(self, k):
        self.n += k


@pytest.mark.slow
def test_a_dying_worker_costs_only_its_in_flight_meshes():
    from preprocess_meshes import crash_or_succeed

    from pixarmesh.preprocess.runner import Job, _run_pool

    names = ["a", "b", "crash"] + [f"after{i}" for i in range(8)]
    jobs = [Job(n, f"{n}.ply", f"{n}.json", f"{n}.rejected.json") for n in names]
    bar = _Bar()
    outcomes = _run_pool(jobs, {}, 2, bar, work=crash_or_succeed)
    by_source = {o["source"]: o for o in outcomes}
    assert sorted(by_source) == sorted(names) and bar.n == len(names)
    assert by_source["crash"]["status"] == "failed" and "worker process died" in by_source["crash"]["reason"]
    failed = [o["source"] for o in outcomes if o["status"] == "failed"]
    assert failed == ["crash"]  # the meshes in flight beside it are retried alone, whenever the pool breaks
    assert all(by_source[n]["status"] == "ok" for n in names if n != "crash")


def test_outputs_named_after_the_stem_or_the_parent_folder(tmp_path):
    """3D-FUTURE ships `<model_id>/raw_model.obj`: `--name-from parent` writes `<model_id>.ply` the dataset finds."""
    from pixarmesh.data.dataset import load_processed
    from pixarmesh.data.front3d import DataError
    from pixarmesh.preprocess.runner import _output_name

    ids = ["0a5ac4f0-chair", "7f3e-table"]
    for mid in ids:
        (tmp_path / "fut" / mid).mkdir(parents=True)
        shutil.copy(sample_mesh_path("cube.obj"), tmp_path / "fut" / mid / "raw_model.obj")
    light = ["--tokenizers", "", "--qs", "128", "--targets", "800", "--hausdorff-samples", "500", "--no-progress"]
    for name_from in ("stem", "parent"):
        out = tmp_path / name_from
        assert cli.main(["preprocess", str(tmp_path / "fut"), "--out", str(out), "--name-from", name_from, *light]) == 0
        assert json.loads((out / "summary.json").read_text())["ok"] == 2
    assert sorted(p.relative_to(tmp_path / "stem").as_posix() for p in (tmp_path / "stem").rglob("*.ply")) == \
        [f"{mid}/raw_model.ply" for mid in ids]
    assert sorted(p.name for p in (tmp_path / "parent").glob("*.ply")) == [f"{mid}.ply" for mid in ids]
    assert load_processed(tmp_path / "parent", ids[0]).scale > 0
    with pytest.raises(DataError, match=rf"stem/{ids[0]}\.json: processed mesh record not found .*--name-from parent"):
        load_processed(tmp_path / "stem", ids[0])
    # 3D-FUTURE's folders also hold normalized_model.obj, which would claim the same name: --include keeps it out
    for mid in ids:
        shutil.copy(sample_mesh_path("cube.obj"), tmp_path / "fut" / mid / "normalized_model.obj")
    mixed = tmp_path / "mixed"
    assert cli.main(["preprocess", str(tmp_path / "fut"), "--out", str(mixed), "--name-from", "parent", *light]) == 0
    clash = json.loads((mixed / "summary.json").read_text())
    assert clash["ok"] == 2 and len(clash["failures"]) == 2  # normalized_model.obj sorts first and wins: wrong
    only = tmp_path / "only_raw"
    assert cli.main(["preprocess", str(tmp_path / "fut"), "--out", str(only), "--name-from", "parent",
                     "--include", "raw_model.obj", *light]) == 0
    summary = json.loads((only / "summary.json").read_text())
    assert summary["ok"] == 2 and summary["failures"] == [] and summary["include"] == "raw_model.obj"
    assert {Path(json.loads((only / f"{mid}.json").read_text())["source"]).name for mid in ids} == {"raw_model.obj"}
    assert {Path(json.loads((mixed / f"{mid}.json").read_text())["source"]).name for mid in ids} == {"normalized_model.obj"}
    root = tmp_path / "fut"
    assert _output_name(root, root / "a" / "b" / "raw_model.obj", "parent").as_posix() == "a/b"
    assert _output_name(root, root / "cube.obj", "parent").as_posix() == "fut"  # directly under the root: its folder
    with pytest.raises(ValueError, match="name_from must be one of stem, parent"):
        _output_name(root, root / "cube.obj", "folder")


def test_an_unreadable_subfolder_is_counted_and_an_unreadable_input_is_an_error(tmp_path, monkeypatch):
    from pixarmesh.preprocess.runner import discover_inputs

    root = tmp_path / "in"
    (root / "locked").mkdir(parents=True)
    shutil.copy(sample_mesh_path("cube.obj"), root / "cube.obj")
    shutil.copy(sample_mesh_path("cube.obj"), root / "locked" / "hidden.obj")
    real_scandir = os.scandir
    blocked = {str(root / "locked")}

    def scandir(path="."):  # as a folder without read permission behaves (the tests may run as root)
        if str(path) in blocked:
            raise PermissionError(13, "Permission denied", str(path))
        return real_scandir(path)

    monkeypatch.setattr(os, "scandir", scandir)
    unreadable = []
    _, paths = discover_inputs(root, unreadable=unreadable)
    assert [p.name for p in paths] == ["cube.obj"]
    assert unreadable == [{"source": str(root / "locked"),
                           "reason": f"{root / 'locked'}: folder cannot be read (Permission denied)"}]
    blocked.add(str(root))
    with pytest.raises(PermissionError, match="input folder cannot be read") as e:
        discover_inputs(root)
    assert e.value.filename == str(root)


def test_nothing_to_preprocess_and_an_unwritable_output_fail_before_any_work(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert cli.main(["preprocess", str(tmp_path / "empty"), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    assert "no mesh files" in capsys.readouterr().err and not (tmp_path / "o").exists()
    (tmp_path / "in").mkdir()
    shutil.copy(sample_mesh_path("cube.obj"), tmp_path / "in" / "cube.obj")
    (tmp_path / "file").write_text("a file, not a folder")
    assert cli.main(["preprocess", str(tmp_path / "in"), "--out", str(tmp_path / "file" / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{tmp_path / 'file' / 'out'}: cannot create this output folder" in err


@pytest.mark.skipif(not Path("/proc/self").is_dir() or shutil.which("pgrep") is None, reason="needs /proc and pgrep")
def test_workers_exit_when_the_run_is_killed(tmp_path):
    """kill -9 of `preprocess` must not leave its pool's workers alive and idle."""
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "run.py"
    script.write_text(
        "import os, sys, time\n"
        f"sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
        "from preprocess_meshes import sleep_then_succeed\n"
        "from pixarmesh.preprocess.runner import Job, _run_pool\n"
        "class Bar:\n    def update(self, k): pass\n"
        "if __name__ == '__main__':\n"
        "    _run_pool([Job(f'j{i}', 'a', 'b', 'c') for i in range(4)], {}, 2, Bar(), work=sleep_then_succeed)\n")
    parent = subprocess.Popen([sys.executable, str(script)], cwd=tmp_path)
    workers: list[int] = []
    deadline = time.monotonic() + 60
    while len(workers) < 2 and time.monotonic() < deadline:
        time.sleep(0.2)
        out = subprocess.run(["pgrep", "-P", str(parent.pid)], capture_output=True, text=True).stdout.split()
        workers = [int(p) for p in out if Path(f"/proc/{p}/cmdline").read_bytes().find(b"multiprocessing") >= 0]
    assert len(workers) >= 2, "the pool's workers did not start"
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 30  # the workers' jobs would run for minutes more
    while any(Path(f"/proc/{p}").exists() and b"multiprocessing" in Path(f"/proc/{p}/cmdline").read_bytes()
              for p in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    alive = [p for p in workers if Path(f"/proc/{p}").exists()
             and b"multiprocessing" in Path(f"/proc/{p}/cmdline").read_bytes()]
    for p in alive:
        os.kill(p, signal.SIGKILL)
    assert not alive, f"workers {alive} outlived the killed run"
