"""`infer` / `baseline` with `--eval-data`: the predicted depth and masks come from the evaluation-data folder."""

from __future__ import annotations

import json

import numpy as np

from pixarmesh.data.front3d import PackedReader
from pixarmesh.data.toy.eval_data import write_toy_eval_data
from pixarmesh.eval.tables import run_label
from pixarmesh.infer.commands import baseline
from pixarmesh.infer.prediction import read_prediction


def test_baseline_reads_aligned_depth_and_grounded_sam_masks(processed_toy_world, tmp_path):
    world = processed_toy_world
    ed = tmp_path / "released"
    write_toy_eval_data(world, ed, points=200)
    reader = PackedReader(world)
    uid = reader.object_table("test")["uid"][0]
    rec = reader.record("test", 0)
    # the aligned depth made exactly the GT depth: "pred" depth from the folder must then give the GT-depth run
    np.save(ed / "depth_pro_aligned_npy" / f"{uid}.npy", np.nan_to_num(rec.depth, nan=0.0).astype(np.float32))
    baseline(str(world), str(tmp_path / "gt"))
    gt_run = read_prediction(tmp_path / "gt" / uid)
    baseline(str(world), str(tmp_path / "pd"), depth="pred", eval_data=str(ed))
    pd_run = read_prediction(tmp_path / "pd" / uid)
    assert pd_run.inputs == {"depth": "pred", "masks": "gt", "layout": "pred", "source": "eval-data",
                             "eval_data": str(ed)}
    assert [o.inst_id for o in pd_run.objects] == [o.inst_id for o in gt_run.objects]
    for a, b in zip(pd_run.objects, gt_run.objects, strict=True):
        np.testing.assert_allclose(a.corners, b.corners, atol=1e-5)
    # the toy's own predicted depth (scale and shift error) places them elsewhere
    baseline(str(world), str(tmp_path / "toy"), depth="pred")
    toy_run = read_prediction(tmp_path / "toy" / uid)
    assert max(np.abs(np.subtract(a.corners, b.corners)).max() for a, b in zip(toy_run.objects, gt_run.objects,
                                                                                strict=True)) > 1e-3

    # masks from grounded_sam/: one object per mask but the lamp, named by the mask index, classed by class_name
    summary = baseline(str(world), str(tmp_path / "pm"), depth="pred", masks="pred", eval_data=str(ed))
    ann = json.loads((ed / "grounded_sam" / uid / "mask_annotations.json").read_text())
    pm_run = read_prediction(tmp_path / "pm" / uid)
    names = {k: a["class_name"] for k, a in enumerate(ann)}
    assert sorted(o.index for o in pm_run.objects) == [k for k, n in names.items() if n != "lamp"]
    assert all(o.class_name == names[o.index] for o in pm_run.objects)
    assert summary["inputs"]["source"] == "eval-data"
    assert run_label({"method": "baseline", "inputs": pm_run.inputs}) == \
        "Baseline, oracle (GT classes) (aligned Depth Pro depth, Grounded-SAM masks)"
    # a rerun into the same folder resumes (the recorded inputs round-trip)
    assert baseline(str(world), str(tmp_path / "pm"), depth="pred", masks="pred", eval_data=str(ed))["images"]["skipped"] == 1
