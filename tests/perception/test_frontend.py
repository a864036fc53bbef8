"""One photo -> per-image inputs, the predicted-format files (read back by `PackedReader`), and
`pixarmesh perceive` over a folder with a bad image (counted and skipped)."""

from __future__ import annotations

import json
import shutil
import warnings

import cv2
import numpy as np
import pytest

from pixarmesh.cli import main
from pixarmesh.data.front3d import PackedReader
from pixarmesh.data.schema import CLASS_NAMES, PRED_DEPTH_MAX, decode_pred_depth, encode_pred_depth
from pixarmesh.geometry.camera import gravity_from_camera
from pixarmesh.perception.frontend import PerceptionSettings, clean_masks, paint_instances, perceive_image
from pixarmesh.perception.gravity import GravityWarning
from pixarmesh.perception.instances import InstanceSettings
from pixarmesh.perception.runner import image_uids, read_image, run_perceive
from pixarmesh.perception.writer import write_packed

SMALL = PerceptionSettings(instances=InstanceSettings(min_pixels=100))


def test_paint_instances_higher_score_on_top():
    masks = np.zeros((2, 2, 3), bool)
    masks[0, 0, :2] = True
    masks[1, 0, 1:] = True
    classes, insts = paint_instances(masks, np.array([3, 5]), np.array([0.4, 0.9]))
    np.testing.assert_array_equal(classes, [[3, 5, 5], [0, 0, 0]])
    np.testing.assert_array_equal(insts, [[1, 2, 2], [0, 0, 0]])
    classes, insts = paint_instances(masks, np.array([3, 5]), np.array([0.9, 0.4]))
    np.testing.assert_array_equal(insts, [[1, 1, 2], [0, 0, 0]])


def test_clean_masks_removes_flying_pixels():
    h, w = 30, 30
    K = np.array([[30.0, 0, 14.5], [0, 30.0, 14.5], [0, 0, 1]])
    depth = np.full((h, w), 2.0)
    depth[15, 15] = 6.0  # a flying pixel inside the object mask
    depth[0, 0] = np.nan  # no depth: stays in the mask
    masks = np.zeros((1, h, w), bool)
    masks[0, :20, :20] = True
    cleaned, removed = clean_masks(masks, depth, K)
    assert removed.tolist() == [1]
    expected = masks.copy()
    expected[0, 15, 15] = False
    np.testing.assert_array_equal(cleaned, expected)
    assert masks[0, 15, 15]  # the input is not modified


@pytest.mark.slow
def test_perceive_image_gives_reader_inputs(tiny_models):
    rng = np.random.default_rng(3)
    img = (rng.random((60, 80, 3)) * 255).astype(np.uint8)
    with pytest.warns(UserWarning):  # the random FoV head is clamped (and maybe no floor)
        p = perceive_image(img, tiny_models, uid="photo", settings=SMALL)
    k = len(p.instances)
    assert p.depth.shape == (60, 80) and p.depth.dtype == np.float32 and (p.depth > 0).all()
    assert p.K.shape == (3, 3) and p.rect_inv.shape == (3, 3) and p.wrd2cam_rect.shape == (4, 4)
    np.testing.assert_allclose(p.rect_inv @ p.rect_inv.T, np.eye(3), atol=1e-9)
    assert p.instances.masks.shape == (k, 60, 80) and p.outliers_removed.shape == (k,)
    rec = p.to_record()
    assert rec.image is img and rec.depth is p.depth and rec.objects == []
    assert rec.depth_raw.dtype == np.uint8 and rec.classes.shape == (60, 80)
    # every instance that is still visible after painting has its class in the panoptic maps
    for j in range(k):
        visible = rec.instances == j + 1
        if visible.any():
            assert (rec.classes[visible] == p.instances.class_ids[j]).all()
    # the rectification is the one geometry.camera uses
    g = gravity_from_camera(rec.wrd2cam_rect, rec.rect_inv)
    np.testing.assert_allclose(g[:3, :3], p.rect_inv.T @ np.diag([-1.0, -1.0, 1.0]), atol=1e-12)
    # given intrinsics are used as they are
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GravityWarning)  # random depth: a floor or not
        q = perceive_image(img, tiny_models, (70.0, 70.0, 40.0, 30.0), uid="photo", settings=SMALL)
    np.testing.assert_allclose(q.K, [[70, 0, 40], [0, 70, 30], [0, 0, 1]])
    assert q.focal_source == "given"
    with pytest.raises(ValueError, match="photo"):
        perceive_image(img[..., 0], tiny_models, uid="photo")


def _toy_images(toy_world, folder):
    reader = PackedReader(toy_world)
    folder.mkdir()
    uids = []
    for i in range(reader.num_rows("test")):
        rec = reader.record("test", i)
        cv2.imwrite(str(folder / f"{rec.uid}.png"), rec.image[..., ::-1])
        uids.append(rec.uid)
    return uids


@pytest.mark.slow
def test_perceive_folder_writes_what_the_reader_reads(tiny_models, toy_world, tmp_path):
    world = tmp_path / "world"
    shutil.copytree(toy_world, world)
    photos = tmp_path / "photos"
    uids = _toy_images(toy_world, photos)
    (photos / "broken.jpg").write_bytes(b"not an image at all")
    (photos / "notes.txt").write_text("ignored")
    summary = run_perceive(photos, world, settings=SMALL, models=tiny_models)
    assert summary["total"] == len(uids) + 1 and summary["ok"] == len(uids) and summary["failed"] == 1
    assert summary["failures"][0]["file"].endswith("broken.jpg")
    assert json.loads((world / "summary.json").read_text())["failed"] == 1
    # a rerun skips what is finished (the bad image is tried again); --overwrite redoes it
    again = run_perceive(photos, world, settings=SMALL, models=tiny_models)
    assert (again["ok"], again["skipped"], again["failed"]) == (len(uids), len(uids), 1)
    assert again["objects"] == summary["objects"]
    (world / "pred" / "camera" / f"{uids[0]}.json").write_text("{broken")  # half-finished: redone
    assert run_perceive(photos, world, settings=SMALL, models=tiny_models)["skipped"] == len(uids) - 1
    assert run_perceive(photos, world, settings=SMALL, models=tiny_models, overwrite=True)["skipped"] == 0
    reader = PackedReader(world)
    subset = reader.eval_subset("perceived")
    assert [s["image_id"] for s in subset] == uids
    for uid in uids:
        cam = json.loads((world / "pred" / "camera" / f"{uid}.json").read_text())
        assert cam["height"] == 72 and cam["width"] == 96 and cam["intrinsics"]["source"] == "depth_pro"
        assert set(cam["gravity"]) >= {"pitch_deg", "roll_deg", "rect_inv", "wrd2cam_rect", "floor_found"}
        rect = np.asarray(cam["gravity"]["rect_inv"])
        np.testing.assert_allclose(rect @ rect.T, np.eye(3), atol=1e-9)
        np.testing.assert_allclose(cam["gravity"]["camera_to_gravity"], rect.T @ np.diag([-1.0, -1.0, 1.0]), atol=1e-12)
        depth = reader.pred_depth(uid)
        png = cv2.imread(str(world / "pred" / "depth" / f"{uid}.png"), cv2.IMREAD_UNCHANGED)
        assert png.dtype == np.uint16 and png.shape == (72, 96)
        assert depth.dtype == np.float32 and depth.shape == (72, 96)
        np.testing.assert_array_equal(depth, decode_pred_depth(png))
        assert np.nanmax(depth) <= PRED_DEPTH_MAX
        pm = reader.pred_masks(uid)
        assert pm.masks.dtype == bool and pm.masks.shape[1:] == (72, 96)
        ann = json.loads((world / "pred" / "masks" / uid / "annotations.json").read_text())
        assert ann["image_id"] == uid and ann["height"] == 72 and ann["width"] == 96
        for o in pm.objects:
            m = pm.masks[o["index"]]
            assert m.sum() > 0 and CLASS_NAMES[o["class_id"]] == o["label"] and 1 <= o["class_id"] <= 10
            rows, cols = np.nonzero(m)
            assert o["box"] == [cols.min(), rows.min(), cols.max(), rows.max()]
            assert 0.3 < o["score"] <= 1.0


@pytest.mark.slow
def test_perceive_cli(tiny_model_dirs, toy_world, tmp_path, capsys):
    photos = tmp_path / "photos"
    uids = _toy_images(toy_world, photos)
    d = tiny_model_dirs
    out = tmp_path / "out"
    rc = main(["perceive", str(photos), "--out", str(out), "--depth-model", str(d["depth"]),
               "--seg-models", str(d["detector"]), str(d["segmenter"]), "--intrinsics", "80,80,47.5,35.5",
               "--device", "cpu", "--min-mask-pixels", "100"])
    assert rc == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert printed["ok"] == len(uids) and printed["failed"] == 0
    cam = json.loads((out / "pred" / "camera" / f"{uids[0]}.json").read_text())
    assert cam["K"] == [[80, 0, 47.5], [0, 80, 35.5], [0, 0, 1]] and cam["intrinsics"]["source"] == "given"
    # a missing model: exit 2 at once, before any image, with the fix named
    rc = main(["perceive", str(photos), "--out", str(tmp_path / "out2"), "--depth-model", str(tmp_path / "none"),
               "--seg-models", str(d["detector"]), str(d["segmenter"])])
    err = capsys.readouterr().err
    assert rc == 2 and "apple/DepthPro-hf" in err and not (tmp_path / "out2").exists()
    assert main(["perceive", str(photos), "--out", str(out), "--intrinsics", "1,2,3"]) == 2


def test_read_image_and_uids(tmp_path):
    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[..., 0] = 200  # red
    cv2.imwrite(str(tmp_path / "a.png"), rgb[..., ::-1])
    np.testing.assert_array_equal(read_image(tmp_path / "a.png"), rgb)
    grey = np.full((4, 5), 7, np.uint8)
    cv2.imwrite(str(tmp_path / "g.png"), grey)
    assert read_image(tmp_path / "g.png").shape == (4, 5, 3)
    (tmp_path / "bad.jpg").write_bytes(b"\x00\x01")
    with pytest.raises(ValueError, match="bad.jpg"):
        read_image(tmp_path / "bad.jpg")
    assert image_uids([tmp_path / "a.png", tmp_path / "a.jpg", tmp_path / "b.png"]) == ["a_png", "a_jpg", "b"]
    # a phone photo stored 40 x 80 with EXIF orientation 6 (rotate 90 degrees clockwise) displays 80 x 40
    from PIL import Image

    stored = np.zeros((40, 80, 3), np.uint8)
    stored[:, :40] = 255  # left half white
    im = Image.fromarray(stored)
    exif = im.getexif()
    exif[0x0112] = 6
    im.save(tmp_path / "phone.jpg", exif=exif.tobytes())
    shown = read_image(tmp_path / "phone.jpg")
    assert shown.shape == (80, 40, 3)
    assert shown[:35].mean() > 200 and shown[45:].mean() < 50  # the white half is now on top
    sixteen = (np.arange(20, dtype=np.uint16).reshape(4, 5) * 3000)
    cv2.imwrite(str(tmp_path / "d16.png"), sixteen)
    np.testing.assert_array_equal(read_image(tmp_path / "d16.png")[..., 0], (sixteen // 257).astype(np.uint8))
    assert encode_pred_depth(np.array([[25.0]]))[0, 0] == 65535  # beyond 20 m clips


@pytest.mark.slow
def test_write_packed_is_a_dataset_root(tiny_models, tmp_path):
    rng = np.random.default_rng(5)
    items = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for i in range(2):
            img = (rng.random((40, 56, 3)) * 255).astype(np.uint8)
            items.append(perceive_image(img, tiny_models, (60.0, 60.0, 27.5, 19.5), uid=f"p{i}", settings=SMALL))
    write_packed(tmp_path / "root", items)
    reader = PackedReader(tmp_path / "root")
    assert reader.splits == ["test"] and [s["image_id"] for s in reader.eval_subset("test_scene")] == ["p0", "p1"]
    for i, p in enumerate(items):
        rec, want = reader.record("test", i), p.to_record()
        assert rec.uid == p.uid and rec.objects == []
        np.testing.assert_array_equal(rec.image, p.image)
        np.testing.assert_allclose(rec.K, p.K)
        np.testing.assert_allclose(rec.rect_inv, p.rect_inv)
        np.testing.assert_allclose(rec.wrd2cam_rect, np.eye(4))
        np.testing.assert_array_equal(rec.classes, want.classes)
        np.testing.assert_array_equal(rec.instances, want.instances)
        np.testing.assert_array_equal(rec.depth_raw, want.depth_raw)
        np.testing.assert_array_equal(reader.pred_masks(p.uid).masks, p.instances.masks)
        np.testing.assert_allclose(reader.pred_depth(p.uid), np.minimum(p.depth, PRED_DEPTH_MAX), atol=20 / 65535)
    with pytest.raises(ValueError, match="no images"):
        write_packed(tmp_path / "empty", [])
