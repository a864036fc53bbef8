"""`pixarmesh eval` on hand-built predictions: perfect ones score perfectly, failures are counted."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from pixarmesh.data.augment import SceneTransform
from pixarmesh.data.front3d import PackedReader
from pixarmesh.data.schema import CLASS_NAMES, is_object_class
from pixarmesh.eval.evaluate import evaluate_predictions
from pixarmesh.eval.tables import protocol_line, run_label
from pixarmesh.geometry.boxes import aabb_corners, transform_points
from pixarmesh.geometry.mesh import normalize_to_unit_cube
from pixarmesh.schema import EvalConfig

REPO = Path(__file__).resolve().parents[2]
SMALL = EvalConfig(points_per_mesh=600, fit_points=300, restarts=4, object_steps=30, scene_steps=40, min_mask_area=0)


def write_perfect_predictions(root: Path, out: Path, fail: set[int] = frozenset(), skip_uids=()) -> list:
    """Predictions that are the GT itself (canonical mesh + exact placement); `fail` inst_ids failed."""
    reader = PackedReader(root)
    st = SceneTransform(np.array([0.1, -0.2, 1.5]), 0.4, 0.3)  # any normalization: eval inverts it
    written = []
    for row, uid in enumerate(reader.object_table("test")["uid"]):
        if uid in skip_uids:
            continue
        rec = reader.record("test", row, with_meshes=True)
        objects = []
        for k, o in enumerate(o for o in rec.objects if is_object_class(rec.object_class(o.inst_id))):
            cls = rec.object_class(o.inst_id)
            name = f"objects/{k:03d}_{CLASS_NAMES[cls]}.ply"
            entry = {"index": k, "inst_id": o.inst_id, "class_id": cls, "class_name": CLASS_NAMES[cls],
                     "faces": len(o.faces), "vertices": len(o.vertices), "tokens": 0}
            if o.inst_id in fail:
                objects.append({**entry, "status": "failed", "error": "hit the token cap", "corners": None,
                                "transform": None, "mesh": None})
                continue
            canon, centre, scale = normalize_to_unit_cube(o.vertices)
            to_local = np.eye(4)
            to_local[:3, :3] /= scale
            to_local[:3, 3] = centre
            t = st.matrix() @ rec.wrd2cam_rect @ o.transform @ to_local  # canonical -> normalized
            lo, hi = canon.min(0), canon.max(0)
            (out / uid / "objects").mkdir(parents=True, exist_ok=True)
            trimesh.Trimesh(canon, o.faces, process=False).export(out / uid / name)
            objects.append({**entry, "status": "ok", "error": None, "mesh": name, "transform": t.tolist(),
                            "corners": transform_points(t, aabb_corners(lo, hi)).tolist()})
        pred = {"uid": uid, "split": "test", "inputs": {"depth": "gt", "masks": "gt", "layout": "pred"},
                "method": "pixarmesh", "checkpoint": "hand-made", "seconds": 1.5,
                "normalization": {"centre": st.centre.tolist(), "scale": st.scale, "yaw": st.yaw},
                "objects": objects}
        (out / uid).mkdir(parents=True, exist_ok=True)
        (out / uid / "prediction.json").write_text(json.dumps(pred))
        written.append((uid, objects))
    return written


def test_perfect_predictions_score_perfectly(toy_world, tmp_path):
    written = write_perfect_predictions(toy_world, tmp_path / "pred")
    n = sum(len(o) for _, o in written)
    res = evaluate_predictions(tmp_path / "pred", toy_world, SMALL)
    assert res["coverage"] == 1.0 and res["objects_expected"] == n and res["failures"] == {}
    assert res["layout"]["box_iou"] == pytest.approx(1.0, abs=1e-6)
    assert res["object"]["failed"] == 0 and res["object"]["count"] == n
    assert res["object"]["cd"] < 5e-3 and res["object"]["f_score"] > 70  # only sampling noise is left
    # a room spans metres: at 600 points the scene floor is ~6e-3 (2000 points: 2.4e-3, F 84)
    assert res["scene"]["cd"] < 1e-2 and res["scene"]["f_score_loose"] == 100.0
    assert res["faces_per_scene"] == sum(o["faces"] for o in written[0][1])
    assert res["seconds_per_scene"] == 1.5


def test_failures_are_counted_and_scored_unless_skip_rule(toy_world, tmp_path):
    written = write_perfect_predictions(toy_world, tmp_path / "good")
    victim = written[0][1][0]["inst_id"]
    write_perfect_predictions(toy_world, tmp_path / "bad", fail={victim})
    good = evaluate_predictions(tmp_path / "good", toy_world, SMALL)
    bad = evaluate_predictions(tmp_path / "bad", toy_world, SMALL)
    n = good["objects_expected"]
    assert bad["coverage"] == pytest.approx((n - 1) / n)
    assert bad["failures"] == {"hit the token cap": 1}
    assert bad["object"]["failed"] == 1 and bad["object"]["count"] == n
    assert bad["object"]["f_score"] < good["object"]["f_score"]
    assert bad["layout"]["box_iou"] < good["layout"]["box_iou"]
    skip = evaluate_predictions(tmp_path / "bad", toy_world, EvalConfig(**{**SMALL.__dict__, "skip_failed": True}))
    assert skip["object"]["count"] == n - 1 and skip["protocol"]["skip_failed"] is True
    kept = [r["f_score"] for r in good["per_object"] if r["inst_id"] != victim]
    assert skip["object"]["f_score"] == pytest.approx(np.mean(kept))


def test_missing_image_counts_every_object(toy_world, tmp_path):
    uid = write_perfect_predictions(toy_world, tmp_path / "part")[0][0]
    doc = json.loads((tmp_path / "part" / uid / "prediction.json").read_text())
    (tmp_path / "part" / uid).rename(tmp_path / "part" / "another-image")  # a prediction, but not of this image
    (tmp_path / "part" / "another-image" / "prediction.json").write_text(json.dumps({**doc, "uid": "another-image"}))
    res = evaluate_predictions(tmp_path / "part", toy_world, SMALL)
    assert res["coverage"] == 0.0 and res["failures"]["image not predicted"] == res["objects_expected"] > 0
    assert res["object"]["f_score"] == 0.0 and res["scene"]["f_score"] == 0.0


def test_an_empty_prediction_folder_is_an_error_not_a_table_of_zeros(toy_world, tmp_path):
    from pixarmesh.infer.prediction import PredictionError

    (tmp_path / "empty").mkdir()
    with pytest.raises(PredictionError, match=r"empty: no prediction.json in any subfolder, so nothing to score"):
        evaluate_predictions(tmp_path / "empty", toy_world, SMALL)


def test_an_unreadable_prediction_file_is_counted_in_the_protocol_line(toy_world, tmp_path):
    from pixarmesh.eval.tables import markdown_tables

    written = write_perfect_predictions(toy_world, tmp_path / "pred")
    (tmp_path / "pred" / written[0][0] / "prediction.json").write_text("{not json")
    res = evaluate_predictions(tmp_path / "pred", toy_world, SMALL)
    assert list(res["unreadable_images"]) == [written[0][0]]
    line = markdown_tables([res]).splitlines()[-1]
    assert line.startswith("Protocol:") and "1 prediction file(s) unreadable, their objects scored as failed" in line


def test_cli_writes_metrics_and_tables(toy_world, tmp_path):
    write_perfect_predictions(toy_world, tmp_path / "pred")
    r = subprocess.run([sys.executable, "-m", "pixarmesh", "eval", "--pred", str(tmp_path / "pred"),
                        "--baseline", str(tmp_path / "pred"), "--data", str(toy_world), "--out", str(tmp_path / "ev"),
                        "eval.points_per_mesh=600", "eval.fit_points=300", "eval.restarts=4",
                        "eval.object_steps=20", "eval.scene_steps=20"],
                       capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    for key in ("object", "scene", "layout", "coverage", "faces_per_scene", "seconds_per_scene", "baseline"):
        assert key in m
    assert m["protocol"]["points_per_mesh"] == 600
    assert m["grow_boxes"] is None  # the files say nothing: boxes as decoded
    assert "\\begin{tabular}" in (tmp_path / "ev" / "table.tex").read_text()
    assert "Protocol: 600 points per mesh" in r.stdout
    bad = subprocess.run([sys.executable, "-m", "pixarmesh", "eval", "--pred", str(tmp_path / "pred"), "--data",
                          str(toy_world), "--out", str(tmp_path / "ev2"), "eval.restartz=3"],
                         capture_output=True, text=True, cwd=REPO)
    assert bad.returncode == 2 and "did you mean restarts?" in bad.stderr


def test_run_label_names_the_inputs_and_grown_boxes():
    run = {"method": "pixarmesh", "inputs": {"depth": "pred", "masks": "gt", "layout": "gt"}}
    assert run_label(run) == "PixARMesh (pred depth, GT masks, GT layout)"
    grown = {"method": "pixarmesh", "inputs": {"depth": "gt", "masks": "gt", "layout": "pred"}, "grow_boxes": 0.02}
    assert run_label(grown) == "PixARMesh (GT depth, GT masks, boxes grown to points)"
    assert run_label({**grown, "method": "baseline", "grow_boxes": None}) == "Baseline, oracle (GT classes) (GT depth, GT masks)"
    assert (run_label({**grown, "method": "baseline_no_classes", "grow_boxes": None})
            == "Baseline (no classes) (GT depth, GT masks)")


def test_metrics_baseline_is_the_class_baseline_when_a_no_classes_run_is_given_first(toy_world, tmp_path):
    from pixarmesh.eval.report import run_eval

    for folder, method in (("pred", "pixarmesh"), ("agnostic", "baseline_no_classes"), ("classes", "baseline")):
        write_perfect_predictions(toy_world, tmp_path / folder)
        for f in (tmp_path / folder).glob("*/prediction.json"):
            f.write_text(json.dumps({**json.loads(f.read_text()), "method": method}))
    m = run_eval([tmp_path / "pred"], toy_world, tmp_path / "ev", SMALL,
                 baseline_dirs=[tmp_path / "agnostic", tmp_path / "classes"], progress=False)
    assert m["baseline"]["method"] == "baseline"
    assert m["baseline_no_classes"]["method"] == "baseline_no_classes"
    assert m["baseline_no_classes"].keys() == m["baseline"].keys()
    assert [r["method"] for r in m["runs"]] == ["pixarmesh", "baseline_no_classes", "baseline"]


def test_a_non_finite_mesh_fails_its_object_not_the_run(toy_world, tmp_path):
    written = write_perfect_predictions(toy_world, tmp_path / "pred")
    uid, objects = written[0]
    path = tmp_path / "pred" / uid / objects[0]["mesh"]
    mesh = trimesh.load(path, process=False)
    v = mesh.vertices.copy()
    v[0] = np.nan
    trimesh.Trimesh(v, mesh.faces, process=False).export(path)
    res = evaluate_predictions(tmp_path / "pred", toy_world, SMALL)
    assert res["failures"] == {"mesh has non-finite vertex coordinates": 1}
    assert res["object"]["failed"] == 1 and res["object"]["count"] == res["objects_expected"]


def test_a_non_finite_score_raises_instead_of_leaving_the_row_out():
    from pixarmesh.eval.evaluate import _mean

    assert _mean([{"cd": 1.0}, {"cd": 3.0}, {"cd": None}], "cd") == 2.0  # None: not applicable
    with pytest.raises(ValueError, match="non-finite 'cd' in 1 row.*'img-7'"):
        _mean([{"uid": "img-1", "cd": 1.0}, {"uid": "img-7", "cd": float("nan")}], "cd")


def test_objects_under_the_mask_area_rule_are_skipped_and_counted(toy_world, tmp_path):
    write_perfect_predictions(toy_world, tmp_path / "pred")
    reader = PackedReader(toy_world)
    areas = []
    for row in range(reader.num_rows("test")):
        rec = reader.record("test", row)
        areas += [int(rec.object_mask(o.inst_id).sum()) for o in rec.objects if is_object_class(rec.object_class(o.inst_id))]
    threshold = int(np.median(areas))
    res = evaluate_predictions(tmp_path / "pred", toy_world, EvalConfig(**{**SMALL.__dict__, "min_mask_area": threshold}))
    assert res["object"]["count"] == sum(a >= threshold for a in areas) < len(areas)
    assert res["object"]["small_masks_skipped"] == sum(a < threshold for a in areas)
    assert res["coverage"] == 1.0 and res["objects_expected"] == len(areas)  # coverage still counts every object
    assert f"masks under {threshold} px not scored" in protocol_line(res["protocol"])
    assert "every visible object scored" in protocol_line(evaluate_predictions(tmp_path / "pred", toy_world, SMALL)["protocol"])


def test_a_missing_subset_file_warns_and_is_recorded(toy_world, tmp_path):
    import shutil

    root = tmp_path / "world"
    shutil.copytree(toy_world, root, symlinks=True)
    (root / "meta" / "test_obj.jsonl").unlink()
    write_perfect_predictions(root, tmp_path / "pred")
    with pytest.warns(UserWarning, match="test_obj.jsonl: evaluation subset file not found"):
        res = evaluate_predictions(tmp_path / "pred", root, SMALL)
    assert res["protocol"]["object_subset"] is None and res["protocol"]["scene_subset"] == "meta/test_scene.jsonl"
    assert "(the whole split / meta/test_scene.jsonl)" in protocol_line(res["protocol"])


def test_an_image_whose_gt_the_reader_rejects_is_listed_not_fatal(toy_world, tmp_path, monkeypatch):
    from pixarmesh.data.front3d import DataError

    written = write_perfect_predictions(toy_world, tmp_path / "pred")
    good = evaluate_predictions(tmp_path / "pred", toy_world, SMALL)
    bad_uid, bad_objects = written[0]
    record = PackedReader.record

    def rejecting(self, split, index, with_meshes=False):
        rec = record(self, split, index, with_meshes)
        if rec.uid == bad_uid:
            raise DataError(f"x [test] row {index}: inst_id 3 given to more than one object")
        return rec

    monkeypatch.setattr(PackedReader, "record", rejecting)
    res = evaluate_predictions(tmp_path / "pred", toy_world, SMALL)
    assert list(res["unreadable_gt_images"]) == [bad_uid] and "more than one object" in res["unreadable_gt_images"][bad_uid]
    assert res["objects_expected"] == good["objects_expected"] - len(bad_objects)
    assert res["protocol"]["gt_unreadable_images"] == 1
    assert "1 with GT the reader rejects, NOT scored" in protocol_line(res["protocol"])
    assert "NOT scored" not in protocol_line(good["protocol"])
