"""End to end on the processed toy world: a tiny model overfit on the test image's objects is run by
`pixarmesh infer` and reproduces the GT canonical meshes and boxes; GLB nodes, metric frame, resume,
a GT layout, predicted masks, and a forced failure that is counted in coverage."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from pixarmesh.cli import main
from pixarmesh.config import load_config
from pixarmesh.data.augment import SceneTransform
from pixarmesh.data.dataset import ObjectDataset
from pixarmesh.data.front3d import read_ply
from pixarmesh.geometry.boxes import aabb_corners, box_corners, box_params, transform_points
from pixarmesh.geometry.camera import gravity_from_camera
from pixarmesh.geometry.mesh import face_key_set
from pixarmesh.geometry.quantize import bin_size, dequantize, quantize
from pixarmesh.infer.commands import infer
from pixarmesh.infer.export import read_glb_nodes
from pixarmesh.infer.prediction import read_prediction

REPO = Path(__file__).resolve().parents[2]
os.environ["PIXARMESH_NO_PROGRESS"] = "1"
CAP = 700  # > the longest toy test sequence (559 tokens)


@pytest.fixture(scope="module")
def overfit(processed_toy_world, tmp_path_factory):
    """(data root, run dir, config, GT samples by inst_id): a tiny model trained on the test split itself."""
    from pixarmesh.train.trainer import train

    run = tmp_path_factory.mktemp("infer") / "run"
    cfg = load_config(REPO / "configs/toy/tiny.yaml", [
        f"data.root={processed_toy_world}", "data.augment=false", "data.num_workers=0", "data.train_split=test",
        f"train.run_dir={run}", "train.max_steps=80", "train.global_batch_size=3", "train.micro_batch_size=3",
        "train.warmup_steps=5", "train.lr=1e-2", "train.min_lr=1e-3", "train.val_every=0", "train.save_every=1000",
        "train.log_every=10", "model.face_count_dropout=0.0"])
    result = train(cfg)
    assert result.history[-1]["loss"] < 0.05
    gt = ObjectDataset(cfg, "test", train=False)
    assert len(gt) == 3 and not gt.skipped
    return processed_toy_world, run, cfg, gt


@pytest.mark.slow
def test_overfit_model_reproduces_gt_meshes_and_boxes(overfit, tmp_path):
    root, run, cfg, gt = overfit
    out = tmp_path / "pred"
    summary = infer(str(run), str(root), str(out), gt_face_counts=True, max_new_tokens=CAP)
    assert summary["images"]["done"] == 1 and summary["coverage"] == 1.0
    uid = gt[0]["uid"]
    pred = read_prediction(out / uid)
    assert (pred.method, pred.inputs) == ("pixarmesh", {"depth": "gt", "masks": "gt", "layout": "pred"})
    by_inst = {o.inst_id: o for o in pred.objects}
    step = bin_size(cfg.tokenizer.resolution)
    st = SceneTransform(np.array(pred.normalization["centre"]), pred.normalization["scale"], pred.normalization["yaw"])
    rec = gt.reader.record("test", 0)
    nodes = read_glb_nodes(out / uid / "scene_normalized.glb")
    metric = read_glb_nodes(out / uid / "scene.glb")
    camera = read_glb_nodes(out / uid / "scene_camera.glb")
    to_camera = np.linalg.inv(gravity_from_camera(rec.wrd2cam_rect, rec.rect_inv))
    for i in range(len(gt)):
        s = gt[i]
        o = by_inst[s["inst_id"]]
        assert o.status == "ok" and o.error is None and o.class_id == s["class_id"]
        # the canonical mesh: the same face set as the GT's (tokenized) processed mesh
        v, f = read_ply(out / uid / o.mesh)
        want = gt.tok.decode(gt.mesh_tokens(s["model_id"]))
        assert face_key_set(v, f) == face_key_set(*want)
        assert (o.faces, o.vertices, o.tokens) == (len(f), len(v), len(s["tokens"]))
        # the box: within half a quantization step of the GT corners, and the transform puts the mesh in it
        corners = np.array(o.corners)
        assert np.abs(corners - s["corners"]).max() <= step / 2 + 1e-6
        placed = transform_points(np.array(o.transform), v)
        box = transform_points(np.array(o.transform), aabb_corners(v.min(0), v.max(0)))  # the mesh's AABB, placed
        np.testing.assert_allclose(box.mean(0), corners.mean(0), atol=1e-9)
        assert np.abs(box - corners).max() <= step
        # one GLB node per object, named index_class; normalized and metric frames agree with the transform
        name = f"{o.index:03d}_{o.class_name}"
        np.testing.assert_allclose(nodes[name][0], placed, atol=1e-5)
        np.testing.assert_allclose(metric[name][0], st.inverse_points(placed), atol=1e-4)
        ob = rec.objects[o.index]
        gt_metric = transform_points(rec.wrd2cam_rect @ ob.transform, gt._mesh(ob.model_id).local_corners())
        assert np.abs(st.inverse_points(corners) - gt_metric).max() <= (step / 2) / st.scale + 1e-5
        # metric camera coordinates: the GT box in the OpenCV frame, in front of the camera, projecting onto the mask
        gt_camera = transform_points(to_camera, gt_metric)
        cam_box = transform_points(to_camera, st.inverse_points(box))
        assert np.abs(cam_box - gt_camera).max() <= step / st.scale + 1e-5
        v_cam = camera[name][0]
        np.testing.assert_allclose(v_cam, transform_points(to_camera, metric[name][0]), atol=1e-4)
        assert (v_cam[:, 2] > 0).all()
        centre = rec.K @ v_cam.mean(0)
        r, c = int(centre[1] / centre[2]), int(centre[0] / centre[2])
        ys, xs = np.nonzero(rec.object_mask(ob.inst_id))
        assert ys.min() <= r <= ys.max() and xs.min() <= c <= xs.max()
    assert sorted(nodes) == sorted(f"{o.index:03d}_{o.class_name}" for o in pred.objects)
    import cv2

    h, w = rec.image.shape[:2]
    assert cv2.imread(str(out / uid / "preview.png")).shape == (h, 2 * w + 4, 3)

    # rerunning skips the finished image and leaves its files alone
    stamp = (out / uid / "prediction.json").stat().st_mtime_ns
    again = infer(str(run), str(root), str(out), gt_face_counts=True, max_new_tokens=CAP)
    assert (again["images"]["done"], again["images"]["skipped"]) == (0, 1)
    assert (out / uid / "prediction.json").stat().st_mtime_ns == stamp and again["coverage"] == 1.0

    # files from before the precision was recorded ran in fp32: they resume; a bf16 file does not (on the CPU)
    import shutil

    for recorded, resumes in ((None, True), ("bf16", False)):
        copy = tmp_path / f"recorded_{recorded}"
        shutil.copytree(out, copy)
        doc = json.loads((copy / uid / "prediction.json").read_text())
        assert doc["settings"].pop("precision") == "fp32"
        if recorded:
            doc["settings"]["precision"] = recorded
        (copy / uid / "prediction.json").write_text(json.dumps(doc))
        if resumes:
            assert infer(str(run), str(root), str(copy), gt_face_counts=True, max_new_tokens=CAP)["images"]["skipped"] == 1
        else:
            with pytest.raises(ValueError, match=r"other settings: settings .*'precision': 'bf16'"):
                infer(str(run), str(root), str(copy), gt_face_counts=True, max_new_tokens=CAP)

    # ... but not into predictions made with other weights or other sampling: those are refused, untouched

    import torch

    from pixarmesh.train.checkpoint import read_weights, save_weights, weights_sha256

    other = tmp_path / "retrained"
    shutil.copytree(run, other)
    state = read_weights(other)
    name = next(iter(state))
    save_weights({**state, name: state[name] + 1e-3 * torch.ones_like(state[name])},
                 other / "checkpoints" / "last" / "model.safetensors")
    (other / "checkpoints" / "last" / "meta.json").unlink()  # hand-made weights: no checksums to match
    assert pred.settings["weights_sha256"] == weights_sha256(run) != weights_sha256(other)
    with pytest.raises(ValueError, match=r"prediction.json was made with other settings: settings .*weights_sha256"):
        infer(str(other), str(root), str(out), gt_face_counts=True, max_new_tokens=CAP)
    with pytest.raises(ValueError, match=r"'temperature': 0\.0.*this run: .*'temperature': 1\.0"):
        infer(str(run), str(root), str(out), gt_face_counts=True, max_new_tokens=CAP, temperature=1.0)
    assert (out / uid / "prediction.json").stat().st_mtime_ns == stamp


@pytest.mark.slow
def test_gt_layout_forces_the_quantized_gt_boxes(overfit, tmp_path):
    root, run, cfg, gt = overfit
    summary = infer(str(run), str(root), str(tmp_path), layout="gt", gt_face_counts=True, max_new_tokens=CAP)
    pred = read_prediction(tmp_path / gt[0]["uid"])
    assert pred.inputs["layout"] == "gt" and summary["coverage"] == 1.0
    n = cfg.tokenizer.resolution
    for i in range(len(gt)):
        s = gt[i]
        o = next(o for o in pred.objects if o.inst_id == s["inst_id"])
        np.testing.assert_allclose(o.corners, dequantize(quantize(s["corners"], n), n), atol=1e-6)


@pytest.mark.slow
def test_predicted_masks_carry_the_matched_gt_instance(overfit, tmp_path):
    root, run, cfg, gt = overfit
    infer(str(run), str(root), str(tmp_path), masks="pred", gt_face_counts=True, max_new_tokens=CAP)
    pred = read_prediction(tmp_path / gt[0]["uid"])
    from pixarmesh.data.dataset import match_pred_masks

    rec = gt.reader.record("test", 0)
    pm = gt.reader.pred_masks(rec.uid)
    match = match_pred_masks(pm.masks, {o.inst_id: rec.object_mask(o.inst_id) for o in rec.objects})
    want = {k: inst for inst, k in match.items()}
    assert pred.inputs["masks"] == "pred" and len(pred.objects) == len(pm.objects)
    assert {o.index: o.inst_id for o in pred.objects} == {int(a["index"]): want.get(int(a["index"])) for a in pm.objects}


@pytest.mark.slow
def test_forced_failure_is_recorded_and_counted_in_coverage(overfit, tmp_path, capsys):
    root, run, cfg, gt = overfit
    out = tmp_path / "capped"
    rc = main(["infer", "--checkpoint", str(run / "checkpoints" / "last"), "--data", str(root), "--split", "test",
               "--subset", "meta/test_scene.jsonl", "--out", str(out), "--max-new-tokens", "5"])
    assert rc == 0
    pred = read_prediction(out / gt[0]["uid"])
    assert len(pred.objects) == 3
    for o in pred.objects:
        assert o.status == "failed" and o.error.startswith("hit the max-token cap (5 tokens)")
        assert o.mesh is None and o.transform is None and o.tokens == 6
    summary = json.loads((out / "summary.json").read_text())
    assert summary["objects"] == {"total": 3, "ok": 0, "failed": 3, "failed_reasons": {"hit the max-token cap": 3},
                                  "not_visible": 0}
    assert summary["coverage"] == 0.0 and summary["faces_per_scene"] == 0.0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["coverage"] == 0.0
    assert read_glb_nodes(out / gt[0]["uid"] / "scene.glb") == {}


@pytest.mark.slow
def test_grown_boxes_hold_the_observed_points_and_are_recorded(overfit, tmp_path):
    root, run, cfg, gt = overfit
    plain = infer(str(run), str(root), str(tmp_path / "plain"), gt_face_counts=True, max_new_tokens=CAP)
    grown = infer(str(run), str(root), str(tmp_path / "grown"), gt_face_counts=True, max_new_tokens=CAP, grow_boxes=0.0)
    assert plain["grow_boxes"] is None and grown["grow_boxes"] == 0.0
    uid = gt[0]["uid"]
    a, b = read_prediction(tmp_path / "plain" / uid), read_prediction(tmp_path / "grown" / uid)
    assert a.grow_boxes is None and b.grow_boxes == 0.0
    samples = ObjectDataset(cfg, "test", train=False, targets=False)  # the inference samples `infer` used
    points = {samples[i]["inst_id"]: samples[i]["object_points"] for i in range(len(samples))}
    for ob_a in a.objects:
        ob_b = next(o for o in b.objects if o.index == ob_a.index)
        assert ob_a.status == ob_b.status == "ok"
        v, _ = read_ply(tmp_path / "grown" / uid / ob_b.mesh)
        lo, hi = v.min(axis=0), v.max(axis=0)
        local = transform_points(np.linalg.inv(np.asarray(ob_b.transform)), points[ob_b.inst_id])  # mesh frame
        assert (local >= lo - 1e-6 * (hi - lo)).all() and (local <= hi + 1e-6 * (hi - lo)).all()
        # growing never shrinks: the box fitted to the decoded corners lies inside the grown one
        fitted = box_corners(*box_params(np.asarray(ob_a.corners)))
        inner = transform_points(np.linalg.inv(np.asarray(ob_b.transform)), fitted)
        assert (inner >= lo - 1e-6).all() and (inner <= hi + 1e-6).all()
    with pytest.raises(ValueError, match="GT layout"):
        infer(str(run), str(root), str(tmp_path / "bad"), layout="gt", grow_boxes=0.02, max_new_tokens=CAP)


@pytest.mark.slow
def test_sequence_diagnostics_script_sees_a_memorized_split(overfit, tmp_path, capsys):
    """The overfit model generates its GT back (test above), so the script finds every mesh token right."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("sequence_diagnostics", REPO / "scripts" / "sequence_diagnostics.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    root, run, cfg, gt = overfit
    out = tmp_path / "diag.json"
    assert script.main(["--checkpoint", str(run), "--data", str(root), "--split", "test", "--batch", "2",
                        "--face-counts", "gt", "--prefixes", "0", "6", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["objects"] == len(gt) == 3 and result["face_counts"] == "gt"
    assert result["weights"].endswith("model.safetensors")
    assert result["mesh_accuracy"] == 1.0 and result["after_prefix"]["0"]["exact"] == 1.0
    lengths = [len(gt[i]["tokens"]) for i in range(len(gt))]
    mesh_start = 2 + 24  # <bos>, the EdgeRunner pose, <sep>
    assert result["after_prefix"]["0"]["mean"] == pytest.approx(np.mean(lengths) - mesh_start)
    printed = capsys.readouterr().out
    assert "reproduced to the end 100.0 % of 3" in printed
    # left to itself it starts every object's own mesh; the catalogue is the split's models (train is test here)
    models = {s["model_id"] for s in gt}
    assert result["identity"]["right model"] == 3 and result["identity"]["catalogue_models"] == len(models)
    assert "right model 3, other model of its class 0" in printed
    per_object = result["identity"]["per_object"]  # one row per scored object, in the split's order
    assert [(o["uid"], o["inst_id"], o["model_id"]) for o in per_object] == [
        (s["uid"], int(s["inst_id"]), s["model_id"]) for s in gt]
    assert all(o["identity"] == "right model" for o in per_object)
