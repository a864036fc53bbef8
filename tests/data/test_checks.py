"""`check-data`: the toy world passes every check; each convention break it looks for is caught."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from pixarmesh.data.checks import BOUNDS_TOLERANCE, FRAME_TOLERANCE, check_dataset, check_records
from pixarmesh.data.front3d import DataError, PackedReader
from pixarmesh.data.schema import DEPTH_STEP

REPO = Path(__file__).resolve().parents[2]


def _records(root, split="train"):
    reader = PackedReader(root)
    return [reader.record(split, i, with_meshes=True) for i in range(reader.num_rows(split))]


def test_the_toy_world_passes_every_check(toy_world):
    report = check_dataset(toy_world, "train", rows=3)
    assert report["ok"], report
    assert report["rows"] == 3 and len(set(report["row_indices"])) == 3
    assert report["checks"]["frames"]["median_m"] <= DEPTH_STEP
    assert report["checks"]["eval_subsets"]["ok"]


def test_each_convention_break_is_caught(toy_world):
    good = _records(toy_world)
    shifted = copy.deepcopy(good)  # another frame convention moves every object: here by 0.3 m
    for rec in shifted:
        for o in rec.objects:
            o.transform[:3, 3] += [0.3, 0.0, 0.0]
    f = check_records(shifted)["checks"]["frames"]
    assert not f["ok"] and f["median_m"] > FRAME_TOLERANCE

    broken = copy.deepcopy(good)
    first = broken[0].objects[0]
    first.transform[:3, 0] *= -1  # a mirrored instance
    broken[0].objects[1].bounds = broken[0].objects[1].bounds + [[-0.05, 0, 0], [0.05, 0, 0]]  # loose bounds
    rejected = [DataError("x/packed [train] row 3: inst_id 2 given to more than one object"),
                DataError("x/packed [train] row 7: inst_id 5 given to more than one object")]
    report = check_records([*broken, *rejected])
    c = report["checks"]
    assert c["mirrored"] == {"ok": False, "objects": 1}
    assert not c["bounds"]["ok"] and c["bounds"]["objects_off"] == 1
    assert abs(c["bounds"]["max_error"] - 0.05) < BOUNDS_TOLERANCE
    assert c["rejected_rows"] == {"ok": False, "rows": 2, "reasons": {"inst_id N given to more than one object": 2}}
    assert report["rows"] == len(good) + 2


def test_cli_prints_the_checks_writes_json_and_exits_by_result(toy_world, tmp_path):
    out = tmp_path / "report.json"
    r = subprocess.run([sys.executable, "-m", "pixarmesh", "check-data", "--data", str(toy_world), "--rows", "2",
                        "--json", str(out)], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "[ok] frames" in r.stdout and "[FAIL]" not in r.stdout
    assert json.loads(out.read_text())["ok"] is True
    missing = subprocess.run([sys.executable, "-m", "pixarmesh", "check-data", "--data", str(tmp_path / "nope")],
                             capture_output=True, text=True, cwd=REPO)
    assert missing.returncode == 2 and "not found" in missing.stderr
    assert np.isfinite(json.loads(out.read_text())["checks"]["frames"]["median_m"])
