"""`pixarmesh reproduce table1` on the toy-derived evaluation data, on the CPU with a reduced protocol."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from pixarmesh.config import load_config
from pixarmesh.data.toy.eval_data import write_toy_eval_data
from pixarmesh.reproduce import PAPER, reproduce_table1
from pixarmesh.schema import EvalConfig

REPO = Path(__file__).resolve().parents[1]
os.environ["PIXARMESH_NO_PROGRESS"] = "1"
SMALL = EvalConfig(points_per_mesh=400, fit_points=200, restarts=2, object_steps=10, scene_steps=10, min_mask_area=0)


@pytest.fixture(scope="module")
def tiny_run(processed_toy_world, tmp_path_factory):
    from pixarmesh.train.trainer import train

    run = tmp_path_factory.mktemp("reproduce") / "run"
    cfg = load_config(REPO / "configs/toy/tiny.yaml", [
        f"data.root={processed_toy_world}", "data.num_workers=0", f"train.run_dir={run}", "train.max_steps=2",
        "train.global_batch_size=2", "train.micro_batch_size=2", "train.val_every=0", "train.save_every=1000",
        "train.warmup_steps=1"])
    train(cfg)
    return run


def test_reproduce_table1_fills_every_row_names_gt_inputs_protocol_and_resumes(processed_toy_world, tiny_run, tmp_path):
    ed = tmp_path / "released"
    write_toy_eval_data(processed_toy_world, ed, points=300)
    out = tmp_path / "table1"
    res = reproduce_table1(str(tiny_run), str(processed_toy_world), str(ed), out, SMALL, max_new_tokens=30)
    rows = [line for line in (out / "table1.md").read_text().splitlines() if line.startswith("| PixARMesh")
            or line.startswith("| Difference")]
    assert len(rows) == 3 and all("—" not in r for r in rows), rows  # every cell filled
    m = json.loads((out / "metrics.json").read_text())
    assert m["gt_source"] == str(ed) and m["paper"] == PAPER["edgerunner"] and m["reduced_protocol"] is True
    assert m["protocol"]["points_per_mesh"] == 400
    assert m["inputs"]["object"] == {"depth": "pred", "masks": "gt", "layout": "gt", "source": "eval-data",
                                     "eval_data": str(ed)}
    assert m["inputs"]["scene"]["masks"] == "pred" and m["inputs"]["scene_gt_depth"]["depth"] == "gt"
    assert m["difference"]["object_f"] == pytest.approx(m["ours"]["object_f"] - 82.27)
    assert m["ours"]["object_f"] == pytest.approx(m["runs"]["object"]["object"]["f_score"])
    assert m["runs"]["object"]["protocol"]["gt_source"] == str(ed)
    text = (out / "table1.md").read_text()
    assert "REDUCED protocol" in text and f"GT: the evaluation data {ed}" in text
    assert "object: PixARMesh (aligned Depth Pro depth, GT masks, GT layout)" in text
    assert r"\begin{tabular}" in (out / "table1.tex").read_text()
    stamp = (out / "eval_scene" / "metrics.json").stat().st_mtime_ns
    again = reproduce_table1(str(tiny_run), str(processed_toy_world), str(ed), out, SMALL, max_new_tokens=30)
    assert again["ours"] == res["ours"]
    assert (out / "eval_scene" / "metrics.json").stat().st_mtime_ns == stamp  # the evaluation was reused
    assert json.loads((out / "infer_scene" / "summary.json").read_text())["images"]["skipped"] == 1
