"""Readers of the released evaluation-data folder on hand-made files, good and bad, and the toy writer."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from pixarmesh.data.eval_data import EvalData, EvalDataReader, MissingFileError
from pixarmesh.data.front3d import DataError, PackedReader
from pixarmesh.data.toy.eval_data import write_toy_eval_data
from pixarmesh.geometry.boxes import aabb_corners, transform_points


def _npz(path, **arrays):
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)


def _masks(root, uid, masks, ann):
    folder = root / "grounded_sam" / uid
    _npz(folder / "masks.npz", masks=masks)
    (folder / "mask_annotations.json").write_text(json.dumps(ann))


def test_scene_points_and_boxes_exact_values_and_errors(tmp_path):
    ed = EvalData(tmp_path)
    pts = np.arange(12, dtype=np.float32).reshape(4, 3)
    _npz(tmp_path / "ar-eval-gt-undecimated/pcds/a.npz", pcds=pts)
    np.testing.assert_array_equal(ed.scene_points("a"), pts)
    boxes = np.arange(48, dtype=np.float32).reshape(2, 8, 3)
    _npz(tmp_path / "ar-eval-gt-undecimated/bboxes/a.npz", bboxes=boxes)
    np.testing.assert_array_equal(ed.scene_boxes("a"), boxes)

    _npz(tmp_path / "ar-eval-gt-undecimated/pcds/k.npz", points=pts)  # wrong key
    with pytest.raises(DataError, match=r"pcds/k\.npz: no key 'pcds' \(has points\)"):
        ed.scene_points("k")
    _npz(tmp_path / "ar-eval-gt-undecimated/pcds/s.npz", pcds=pts[:, :2])  # wrong shape
    with pytest.raises(DataError, match=r"s\.npz: 'pcds' has shape \(4, 2\), expected \(N, 3\)"):
        ed.scene_points("s")
    _npz(tmp_path / "ar-eval-gt-undecimated/bboxes/s.npz", bboxes=boxes.reshape(2, 24))
    with pytest.raises(DataError, match=r"bboxes/s\.npz: 'bboxes' has shape \(2, 24\), expected \(M, 8, 3\)"):
        ed.scene_boxes("s")
    bad = pts.copy()
    bad[1, 1] = np.nan
    _npz(tmp_path / "ar-eval-gt-undecimated/pcds/n.npz", pcds=bad)
    with pytest.raises(DataError, match="n.npz: 'pcds' contains NaN"):
        ed.scene_points("n")
    (tmp_path / "ar-eval-gt-undecimated/pcds/t.npz").write_bytes(b"not a zip")
    with pytest.raises(DataError, match=r"t\.npz: cannot read GT scene points"):
        ed.scene_points("t")
    with pytest.raises(MissingFileError, match=r"bboxes/zz\.npz: GT boxes not found"):
        ed.scene_boxes("zz")


def test_aligned_depth_units_invalid_pixels_and_size(tmp_path):
    ed = EvalData(tmp_path)
    d = np.array([[1.5, 0.0], [1e-7, 3.25]], np.float32)
    (tmp_path / "depth_pro_aligned_npy").mkdir()
    np.save(tmp_path / "depth_pro_aligned_npy/a.npy", d)
    out = ed.aligned_depth("a", (2, 2))
    assert out[0, 0] == 1.5 and out[1, 1] == 3.25 and np.isnan(out[0, 1]) and np.isnan(out[1, 0])
    with pytest.raises(DataError, match=r"a\.npy: the aligned depth is 2x2 \(H x W\) but the image is 3x2"):
        ed.aligned_depth("a", (3, 2))
    np.save(tmp_path / "depth_pro_aligned_npy/b.npy", np.zeros((2, 2, 1)))
    with pytest.raises(DataError, match=r"b\.npy: aligned depth must be an \(H, W\) array"):
        ed.aligned_depth("b")
    with pytest.raises(MissingFileError, match="c.npy: aligned depth not found"):
        ed.aligned_depth("c")


def test_grounded_sam_masks_skip_lamps_keep_indices(tmp_path):
    ed = EvalData(tmp_path)
    m = np.zeros((3, 4, 5), bool)
    m[0, :2] = m[1, 2:] = m[2, :, :1] = True
    _masks(tmp_path, "a", m, [{"class_name": "chair"}, {"class_name": "lamp"}, {"class_name": "sofa", "score": 0.7}])
    pm = ed.masks("a", (4, 5))
    assert [(o["index"], o["class_id"], o["score"]) for o in pm.objects] == [(0, 3, 1.0), (2, 4, 0.7)]
    np.testing.assert_array_equal(pm.masks[2], m[2])
    _masks(tmp_path, "sam", m[:, None], [{"class_name": "bed"}] * 3)  # (K, 1, H, W) as SAM returns them
    assert ed.masks("sam").masks.shape == (3, 4, 5)

    _masks(tmp_path, "count", m, [{"class_name": "chair"}] * 2)
    with pytest.raises(DataError, match=r"count/mask_annotations\.json: 2 annotations for 3 masks"):
        ed.masks("count")
    _masks(tmp_path, "name", m, [{"class_name": "chair"}, {"label": "bed"}, {"class_name": "sofa"}])
    with pytest.raises(DataError, match="annotation 1 has no class_name"):
        ed.masks("name")
    _masks(tmp_path, "cls", m, [{"class_name": "chair"}, {"class_name": "piano"}, {"class_name": "sofa"}])
    with pytest.raises(DataError, match="unknown class label 'piano'"):
        ed.masks("cls")
    _masks(tmp_path, "size", m, [{"class_name": "chair"}] * 3)
    with pytest.raises(DataError, match=r"size/masks\.npz: each mask is 4x5 \(H x W\) but the image is 4x6"):
        ed.masks("size", (4, 6))
    _npz(tmp_path / "grounded_sam/key/masks.npz", mask=m)
    (tmp_path / "grounded_sam/key/mask_annotations.json").write_text("[]")
    with pytest.raises(DataError, match=r"key/masks\.npz: cannot read masks"):
        ed.masks("key")
    _npz(tmp_path / "grounded_sam/noann/masks.npz", masks=m)
    with pytest.raises(MissingFileError, match="noann/mask_annotations.json: Grounded-SAM mask annotations not found"):
        ed.masks("noann")
    (tmp_path / "grounded_sam/dict").mkdir()
    _masks(tmp_path, "dict", m, {"objects": []})
    with pytest.raises(DataError, match="expected a list of objects"):
        ed.masks("dict")


def test_gt_mesh_and_subsets(tmp_path):
    ed = EvalData(tmp_path)
    box = trimesh.creation.box((1.0, 2.0, 3.0))
    (tmp_path / "3D-FUTURE-model-ply").mkdir()
    box.export(tmp_path / "3D-FUTURE-model-ply/m1.ply")
    v, f = ed.gt_mesh("m1")
    np.testing.assert_allclose(v.max(0) - v.min(0), [1, 2, 3])
    assert len(f) == 12
    with pytest.raises(MissingFileError, match="m2.ply: GT object mesh not found"):
        ed.gt_mesh("m2")
    (tmp_path / "test_scene.jsonl").write_text('{"image_id": "a", "width": 5, "height": 4}\n\n'
                                              '{"image_id": 7, "width": 5, "height": 4}\n')
    assert [s["image_id"] for s in ed.subset("test_scene")] == ["a", "7"]
    (tmp_path / "test_obj_sub_100.jsonl").write_text('{"image_id": "a", "width": 5}\n')
    with pytest.raises(DataError, match=r"test_obj_sub_100\.jsonl:1: bad subset line"):
        ed.subset("test_obj_sub_100")
    with pytest.raises(DataError, match="evaluation-data folder not found"):
        EvalData(tmp_path / "nope")


def test_toy_eval_data_folder_matches_the_world(toy_world, tmp_path):
    out = tmp_path / "eval_data"
    write_toy_eval_data(toy_world, out, points=500)
    reader = EvalDataReader(toy_world, out)
    ed = reader.eval_data
    uid = reader.object_table("test")["uid"][0]
    rec = reader.record("test", 0, with_meshes=True)
    assert [s["image_id"] for s in ed.subset("test_scene")] == [uid]
    # boxes: the objects' AABBs placed by wrd2cam_rect @ transform, then x and y negated
    o = rec.objects[0]
    want = transform_points(rec.wrd2cam_rect @ o.transform, aabb_corners(*o.bounds)) * [-1, -1, 1]
    np.testing.assert_allclose(ed.scene_boxes(uid)[0], want, atol=1e-5)
    pts = ed.scene_points(uid)
    lo = np.min([b.min(0) for b in ed.scene_boxes(uid)], axis=0)
    hi = np.max([b.max(0) for b in ed.scene_boxes(uid)], axis=0)
    assert pts.shape == (500, 3) and (pts >= lo - 1e-4).all() and (pts <= hi + 1e-4).all()
    # undecimated: the same surface with 4x the faces
    v, f = ed.gt_mesh(o.model_id)
    assert len(f) == 4 * len(o.faces)
    np.testing.assert_allclose([v.min(0), v.max(0)], [o.vertices.min(0), o.vertices.max(0)], atol=1e-6)
    # aligned depth: the predicted depth's scale / shift error taken out (toy error ~U(0.9, 1.1), +-0.15 m)
    valid = np.isfinite(rec.depth)
    err_pred = np.nanmedian(np.abs(PackedReader(toy_world).pred_depth(uid)[valid] - rec.depth[valid]))
    err_aligned = np.nanmedian(np.abs(reader.pred_depth(uid, rec.image.shape[:2])[valid] - rec.depth[valid]))
    assert err_aligned < 0.5 * err_pred
    # masks: the toy's predicted masks plus a lamp, which the reader skips
    ann = json.loads((out / "grounded_sam" / uid / "mask_annotations.json").read_text())
    pm = reader.pred_masks(uid, rec.image.shape[:2])
    assert ann[-1]["class_name"] == "lamp" and len(pm.masks) == len(ann)
    assert [o["index"] for o in pm.objects] == [k for k, a in enumerate(ann) if a["class_name"] != "lamp"]
