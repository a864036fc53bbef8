"""The reference baseline: the medoid rule, class mean sizes at the observed centroids (hand-checked), the
unseen-class fallback, the shared prediction format, and a bad image counted instead of fatal."""

from __future__ import annotations

import json
import shutil
from collections import defaultdict

import numpy as np
import pytest

from pixarmesh.data.augment import SceneTransform
from pixarmesh.data.dataset import load_processed
from pixarmesh.data.front3d import PackedReader
from pixarmesh.data.sampling import erode3x3
from pixarmesh.geometry.boxes import transform_points
from pixarmesh.infer.baseline import ALL_CLASSES, fit_baseline, medoid_index
from pixarmesh.infer.commands import baseline
from pixarmesh.infer.prediction import read_prediction


def test_medoid_hand_example():
    # single-point clouds at x = 0, 1, 0.4: CD(a, b) = 2 (a - b)^2; mean to the others: 1.16, 1.36, 0.52
    clouds = [np.array([[x, 0.0, 0.0]]) for x in (0.0, 1.0, 0.4)]
    k, cd = medoid_index(clouds)
    assert k == 2 and cd == pytest.approx(0.52)
    assert medoid_index(clouds[:1]) == (0, 0.0)


def _edge_extents(corners: np.ndarray) -> np.ndarray:
    """(3,) box extents from the corner order: x = |c0 - c1|, y = |c0 - c3|, z = |c0 - c4|."""
    return np.array([np.linalg.norm(corners[0] - corners[i]) for i in (1, 3, 4)])


@pytest.fixture(scope="module")
def baseline_run(processed_toy_world, tmp_path_factory):
    out = tmp_path_factory.mktemp("baseline") / "pred"
    summary = baseline(str(processed_toy_world), str(out))
    return processed_toy_world, out, summary


def test_class_sizes_are_the_training_means_and_medoids_are_training_meshes(baseline_run):
    root, out, _ = baseline_run
    reader = PackedReader(root)
    sizes = defaultdict(list)
    for row in range(reader.num_rows("train")):
        rec = reader.record("train", row)
        for ob in rec.objects:
            cid = rec.object_class(ob.inst_id)
            if cid:
                local = load_processed(root / "processed", ob.model_id).local_corners()
                sizes[cid].append(_edge_extents(transform_points(rec.wrd2cam_rect @ ob.transform, local)))
    stats = json.loads((out / "baseline_stats.json").read_text())
    assert stats["split"] == "train"
    assert sorted(int(k) for k in stats["classes"]) == sorted([ALL_CLASSES, *sizes])
    for cid, s in sizes.items():
        c = stats["classes"][str(cid)]
        assert c["count"] == len(s)
        np.testing.assert_allclose(c["size"], np.mean(s, axis=0), atol=1e-9)
    every = [x for s in sizes.values() for x in s]
    np.testing.assert_allclose(stats["classes"][str(ALL_CLASSES)]["size"], np.mean(every, axis=0), atol=1e-9)


def test_boxes_have_class_mean_sizes_and_sit_at_the_observed_centroids(baseline_run):
    root, out, summary = baseline_run
    assert summary["method"] == "baseline" and summary["coverage"] == 1.0
    reader = PackedReader(root)
    rec = reader.record("test", 0)
    pred = read_prediction(out / rec.uid)  # the same reader as the model's output
    assert pred.method == "baseline" and len(pred.objects) == len(rec.objects)
    stats = json.loads((out / "baseline_stats.json").read_text())["classes"]
    st = SceneTransform(np.array(pred.normalization["centre"]), pred.normalization["scale"], pred.normalization["yaw"])
    for o in pred.objects:
        ob = rec.objects[o.index]
        assert o.status == "ok" and o.inst_id == ob.inst_id and o.class_id == rec.object_class(ob.inst_id)
        metric = st.inverse_points(np.array(o.corners))  # (8, 3) gravity frame, metres
        want = stats.get(str(o.class_id), stats[str(ALL_CLASSES)])
        np.testing.assert_allclose(_edge_extents(metric), want["size"], atol=1e-9)
        np.testing.assert_allclose(metric[1] - metric[0], [-want["size"][0], 0, 0], atol=1e-9)  # yaw 0
        # hand check of the centroid: back-project the eroded mask's pixels with K and the camera -> gravity map
        rows, cols = np.nonzero(erode3x3(rec.object_mask(ob.inst_id)) & np.isfinite(rec.depth))
        d = rec.depth[rows, cols].astype(np.float64)
        p_cv = np.stack([(cols - rec.K[0, 2]) / rec.K[0, 0], (rows - rec.K[1, 2]) / rec.K[1, 1], np.ones_like(d)], 1) * d[:, None]
        q = p_cv * np.array([-1.0, -1.0, 1.0])  # flipped camera
        t = rec.wrd2cam_rect[:3, 3]
        grav = (q - (t - rec.rect_inv @ t)) @ rec.rect_inv  # T_g^-1: rect_inv^T (q - t + rect_inv t)
        np.testing.assert_allclose(metric.mean(axis=0), grav.mean(axis=0), atol=1e-9)
        assert o.mesh == f"objects/{o.index:03d}_{o.class_name}.ply" and o.tokens == 0


def test_unseen_class_falls_back_to_all_classes(processed_toy_world):
    reader = PackedReader(processed_toy_world)
    stats = fit_baseline(reader, processed_toy_world / "processed", "train", points=200)
    cs, seen = stats.for_class(99)
    assert not seen and cs is stats.classes[ALL_CLASSES]
    some = next(c for c in stats.classes if c != ALL_CLASSES)
    assert stats.for_class(some) == (stats.classes[some], True)
    assert all(c.medoid in stats.meshes for c in stats.classes.values())


def test_bad_image_is_counted_and_skipped(processed_toy_world, tmp_path):
    root = tmp_path / "world"
    shutil.copytree(processed_toy_world, root)
    reader = PackedReader(root)
    uid = reader.object_table("test")["uid"][0]
    (root / "pred" / "depth" / f"{uid}.png").unlink()
    summary = baseline(str(root), str(tmp_path / "pred"), depth="pred")
    assert summary["images"]["failed"] == 1 and summary["images"]["done"] == 0
    (reason,) = summary["images"]["failed_reasons"]
    assert f"{uid}.png: predicted depth not found" in reason
    assert not (tmp_path / "pred" / uid / "prediction.json").exists()


def test_objects_without_samples_are_recorded_failed_not_dropped(baseline_run, tmp_path):
    from pixarmesh.infer.baseline import BaselinePredictor
    from pixarmesh.infer.loading import inference_config
    from pixarmesh.infer.runner import run_inference

    root, out, _ = baseline_run
    reader = PackedReader(root)
    stats = fit_baseline(reader, root / "processed", "train", points=200)
    cfg = inference_config(None, root, "gt", "gt", ["data.min_object_points=1000000"])
    summary = run_inference(BaselinePredictor(stats, "b"), cfg, "test", tmp_path)
    uid = reader.object_table("test")["uid"][0]
    pred, full = read_prediction(tmp_path / uid), read_prediction(out / uid)
    assert [o.status for o in pred.objects] == ["failed"] * len(full.objects)
    assert all(o.error.startswith("too few valid points") for o in pred.objects)
    assert [o.inst_id for o in pred.objects] == [o.inst_id for o in full.objects]
    assert summary["objects"]["failed_reasons"] == {"too few valid points": len(full.objects)}
    # no sample to take the normalization from: the same fit on the observed depth points
    np.testing.assert_allclose(pred.normalization["centre"], full.normalization["centre"], atol=1e-5)
    assert pred.normalization["scale"] == pytest.approx(full.normalization["scale"], rel=1e-5)


def test_no_classes_gives_every_object_the_all_classes_box_and_mesh(baseline_run, tmp_path):
    import trimesh

    root, out, _ = baseline_run
    summary = baseline(str(root), str(tmp_path / "agnostic"), use_classes=False)
    assert summary["method"] == "baseline_no_classes"
    stats = json.loads((out / "baseline_stats.json").read_text())["classes"][str(ALL_CLASSES)]
    reader = PackedReader(root)
    medoid = load_processed(root / "processed", stats["medoid"])
    classes = set()
    for uid in reader.object_table("test")["uid"]:
        pred = read_prediction(tmp_path / "agnostic" / uid)
        assert pred.method == "baseline_no_classes"
        st = SceneTransform(np.array(pred.normalization["centre"]), pred.normalization["scale"], pred.normalization["yaw"])
        for o in pred.objects:
            classes.add(o.class_id)  # the objects keep their labels in the record; the boxes and meshes ignore them
            np.testing.assert_allclose(_edge_extents(st.inverse_points(np.array(o.corners))), stats["size"], atol=1e-9)
            mesh = trimesh.load(tmp_path / "agnostic" / uid / o.mesh, process=False)
            np.testing.assert_allclose(mesh.vertices, medoid.vertices, atol=1e-6)
    assert len(classes) > 1


def test_a_rerun_with_other_settings_into_the_same_folder_is_refused(baseline_run, tmp_path):
    root, out, _ = baseline_run
    target = tmp_path / "pred"
    shutil.copytree(out, target)
    stamps = {p: p.stat().st_mtime_ns for p in target.rglob("*") if p.is_file()}
    with pytest.raises(ValueError, match=r"method 'baseline' \(this run: 'baseline_no_classes'\)"):
        baseline(str(root), str(target), use_classes=False)
    with pytest.raises(ValueError, match=r"'depth': 'gt'.*\(this run: \{'depth': 'pred'"):
        baseline(str(root), str(target), depth="pred")
    with pytest.raises(ValueError, match=r"'max_candidates': 32.*this run: .*'max_candidates': 1"):
        baseline(str(root), str(target), max_candidates=1)
    # the refused runs wrote nothing (not even the statistics), and the same settings still resume
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    again = baseline(str(root), str(target))
    assert again["images"]["done"] == 0 and again["images"]["skipped"] == again["images"]["selected"]


def test_objects_not_in_view_are_left_out_not_failed(baseline_run, tmp_path):
    """A listed object without a pixel (eval ignores it) is counted as not visible, not failed for too few points."""
    import datasets

    from pixarmesh.data.dataset import ObjectDataset
    from pixarmesh.infer.loading import inference_config

    root, out, _ = baseline_run
    world = tmp_path / "world"
    shutil.copytree(root, world, ignore=shutil.ignore_patterns("packed"))
    reader = PackedReader(root)

    def hidden_copy(row, index):  # row 0 lists a copy of its first object as instance 999, which no pixel has
        if index == 0:
            row["objects"] = {k: v + [v[0]] for k, v in row["objects"].items()}
            row["objects"]["inst_ids"][-1] = 999
        return row

    splits = {s: reader.split(s) for s in reader.splits}
    splits["test"] = splits["test"].map(hidden_copy, with_indices=True)
    datasets.DatasetDict(splits).save_to_disk(str(world / "packed"))
    uid = reader.object_table("test")["uid"][0]
    assert 999 in PackedReader(world).object_table("test")["inst_ids"][0]
    ds = ObjectDataset(inference_config(None, world, "gt", "gt"), "test", targets=False)
    hidden = len(PackedReader(world).object_table("test")["inst_ids"][0]) - 1  # the copy's position
    assert ds.skipped["not visible"] == 1 and ds.not_visible == {0: [hidden]}
    summary = baseline(str(world), str(tmp_path / "pred"))
    full = read_prediction(out / uid)
    pred = read_prediction(tmp_path / "pred" / uid)
    assert [o.inst_id for o in pred.objects] == [o.inst_id for o in full.objects]  # no entry for 999
    assert summary["objects"]["not_visible"] == 1
    assert summary["objects"]["failed_reasons"] == json.loads((out / "summary.json").read_text())["objects"]["failed_reasons"]
    assert baseline(str(world), str(tmp_path / "pred"))["objects"]["not_visible"] == 1  # resumed: still counted once
    # a file from before the rule listed the hidden object as failed: resumed, it counts as failed only
    doc = json.loads((tmp_path / "pred" / uid / "prediction.json").read_text())
    doc["objects"].append({**doc["objects"][0], "index": hidden, "inst_id": 999, "status": "failed",
                           "error": "too few valid points (< data.min_object_points = 64)", "corners": None,
                           "transform": None, "mesh": None, "faces": 0, "vertices": 0, "tokens": 0})
    (tmp_path / "pred" / uid / "prediction.json").write_text(json.dumps(doc))
    old = baseline(str(world), str(tmp_path / "pred"))
    assert old["objects"]["not_visible"] == 0 and old["objects"]["failed"] == summary["objects"]["failed"] + 1
