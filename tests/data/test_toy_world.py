"""Toy world: the reader gives back exactly what the generator wrote, determinism per seed, frames."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from pixarmesh.data.front3d import DataError, PackedReader, read_ply
from pixarmesh.data.schema import DEPTH_STEP, PRED_DEPTH_MAX, decode_panoptic, encode_panoptic, panoptic_id
from pixarmesh.data.toy.writer import _scene_row, generate_toy_world, make_catalog, split_of_scenes
from pixarmesh.geometry.boxes import transform_points
from pixarmesh.geometry.camera import depth_to_gravity, object_to_gravity
from pixarmesh.geometry.distance import point_mesh_distance
from tests.conftest import TOY_HEIGHT, TOY_SCENES, TOY_SEED, TOY_WIDTH


def _all_records(reader, with_meshes=False):
    for split in reader.splits:
        for i in range(reader.num_rows(split)):
            yield reader.record(split, i, with_meshes=with_meshes)


def test_reader_round_trip(toy_world, tmp_path):
    """Re-running the generator's row builder for each scene reproduces what the reader decodes."""
    reader = PackedReader(toy_world)
    catalog = make_catalog(TOY_SEED, TOY_SCENES)
    splits = split_of_scenes(TOY_SCENES)
    assert {s: reader.num_rows(s) for s in ("train", "val", "test")} == {s: splits.count(s) for s in ("train", "val", "test")}
    seen = {s: 0 for s in ("train", "val", "test")}
    n_objects = 0
    for s in range(TOY_SCENES):
        row = _scene_row(TOY_SEED, s, catalog, TOY_HEIGHT, TOY_WIDTH, (3, 8), tmp_path)
        rec = reader.record(splits[s], seen[splits[s]], with_meshes=True)
        seen[splits[s]] += 1
        assert rec.uid == row["uid"] and rec.scene_id == row["scene_id"]
        np.testing.assert_array_equal(rec.image, row["image"])
        np.testing.assert_array_equal(rec.depth_raw, row["depth"])
        np.testing.assert_array_equal(encode_panoptic(panoptic_id(rec.classes, rec.instances)), row["panoptic_mask"])
        np.testing.assert_array_equal(rec.K, row["K"])
        np.testing.assert_array_equal(rec.wrd2cam_rect, row["wrd2cam_rect"])
        np.testing.assert_array_equal(rec.rect_inv, row["rect_inv"])
        ob = row["objects"]
        assert [o.inst_id for o in rec.objects] == ob["inst_ids"]
        assert [o.model_id for o in rec.objects] == ob["model_ids"]
        for o, b, t, v, f in zip(rec.objects, ob["bounds"], ob["transforms"], ob["vertices"], ob["faces"], strict=True):
            np.testing.assert_array_equal(o.bounds, b)
            np.testing.assert_array_equal(o.transform, t)
            np.testing.assert_array_equal(o.vertices, np.asarray(v, np.float32))
            np.testing.assert_array_equal(o.faces, f)
            mv, mf = read_ply(toy_world / "meshes" / f"{o.model_id}.ply")  # the GT mesh file is the same mesh
            np.testing.assert_allclose(mv, o.vertices, atol=1e-6)
            np.testing.assert_array_equal(mf, o.faces)
            np.testing.assert_allclose(o.bounds, [mv.min(0), mv.max(0)], atol=1e-6)
            assert rec.object_mask(o.inst_id).any()  # only visible objects are listed
            n_objects += 1
        # predicted inputs were written from the same rng stream
        for rel in (f"pred/depth/{rec.uid}.png", f"pred/masks/{rec.uid}/masks.npz",
                    f"pred/masks/{rec.uid}/annotations.json"):
            assert (tmp_path / rel).read_bytes() == (toy_world / rel).read_bytes()
        pd = reader.pred_depth(rec.uid)
        assert pd.shape == rec.depth.shape and np.isfinite(pd).all() and (pd <= PRED_DEPTH_MAX).all()
    assert n_objects >= TOY_SCENES


def test_predicted_inputs_follow_the_gt_with_errors(toy_world):
    reader = PackedReader(toy_world)
    merged = missed = 0
    for rec in _all_records(reader):
        pd = reader.pred_depth(rec.uid)
        ok = np.isfinite(rec.depth)
        a, b = np.polyfit(rec.depth[ok], pd[ok], 1)  # scale / shift error of the toy "Depth Pro"
        assert 0.85 < a < 1.15 and abs(b) < 0.25
        assert np.abs(pd[ok] - (a * rec.depth[ok] + b)).std() < 0.05
        pm = reader.pred_masks(rec.uid)
        assert pm.masks.shape[1:] == rec.depth.shape and len(pm.objects) == len(pm.masks)
        sources = [set(o["source_inst_ids"]) for o in pm.objects]
        visible = {int(i) for i in np.unique(rec.instances[(rec.classes >= 1) & (rec.classes < 12)])}
        merged += sum(len(s) == 2 for s in sources)
        missed += len(visible - set().union(*sources)) > 0
        for o, s in zip(pm.objects, sources, strict=True):
            m = pm.masks[o["index"]]
            gt = np.zeros_like(m)
            for i in s:
                gt |= rec.object_mask(i)
            eroded, dilated = (m <= gt).all(), (m >= gt).all()
            assert eroded or dilated
            # unchanged only where the erosion (up to 2 passes of 3 x 3) emptied the mask: it is kept as is
            erodes_away = not cv2.erode(gt.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=2).any()
            assert (m & gt).any() and (not np.array_equal(m, gt) or erodes_away)
            x0, y0, x1, y1 = o["box"]
            rows, cols = np.nonzero(m)
            assert (x0, y0, x1, y1) == (cols.min(), rows.min(), cols.max(), rows.max())
    assert merged >= 1 and missed >= 1


def test_same_seed_same_arrays(tmp_path):
    from pixarmesh.data.toy import generate_toy_world

    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    generate_toy_world(a, 2, 3, 24, 32)
    generate_toy_world(b, 2, 3, 24, 32)
    generate_toy_world(c, 2, 4, 24, 32)
    ra, rb, rc = PackedReader(a), PackedReader(b), PackedReader(c)
    x, y, z = ra.record("train", 1, True), rb.record("train", 1, True), rc.record("train", 1, True)
    for name in ("image", "depth_raw", "classes", "instances", "K", "wrd2cam_rect"):
        np.testing.assert_array_equal(getattr(x, name), getattr(y, name))
    assert not np.array_equal(x.image, z.image)
    for p in sorted((a / "meshes").iterdir()):
        assert p.read_bytes() == (b / "meshes" / p.name).read_bytes()
    for p in sorted((a / "pred" / "depth").iterdir()):
        assert p.read_bytes() == (b / "pred" / "depth" / p.name).read_bytes()


def test_frames_depth_points_lie_on_the_placed_gt_meshes(toy_world):
    """Masked depth back-projected (p_grav = T_g^-1 F K^-1 [c, r, 1] d) lands on wrd2cam_rect * transforms[i] * mesh."""
    checked = 0
    for rec in _all_records(PackedReader(toy_world), with_meshes=True):
        for o in rec.objects:
            pts, _ = depth_to_gravity(rec.depth, rec.K, rec.wrd2cam_rect, rec.rect_inv, rec.object_mask(o.inst_id))
            if len(pts) < 20:
                continue
            d = point_mesh_distance(pts, object_to_gravity(o.vertices, o.transform, rec.wrd2cam_rect), o.faces)
            assert np.median(d) <= DEPTH_STEP, (rec.uid, o.model_id, np.median(d))
            checked += 1
    assert checked >= 10


def test_gravity_frame_is_y_up(toy_world):
    """The floor's back-projected points are a horizontal plane in the gravity frame (Y constant)."""
    for rec in _all_records(PackedReader(toy_world)):
        pts, _ = depth_to_gravity(rec.depth, rec.K, rec.wrd2cam_rect, rec.rect_inv, rec.classes == 13)
        if len(pts) > 50:
            assert pts[:, 1].std() < DEPTH_STEP
            assert np.ptp(pts[:, 0]) > 0.5 and np.ptp(pts[:, 2]) > 0.5


def test_panoptic_encoding_hand_example():
    ids = np.array([[0, 3 * 1000 + 7, 12 * 1000 + 1]])
    rgb = encode_panoptic(ids)
    assert rgb[0, 1].tolist() == [0, 11, 191]  # 3007 = 11 * 256 + 191
    cls, inst = decode_panoptic(rgb)
    assert cls.tolist() == [[0, 3, 12]] and inst.tolist() == [[0, 7, 1]]


def test_reader_errors_name_the_file(tmp_path, toy_world):
    with pytest.raises(DataError, match="not found"):
        PackedReader(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="neither a save_to_disk"):
        PackedReader(tmp_path / "empty")
    reader = PackedReader(toy_world)
    with pytest.raises(DataError, match="no split"):
        reader.split("nope")
    with pytest.raises(DataError, match="predicted depth not found"):
        reader.pred_depth("missing-uid")
    bad = tmp_path / "meta" / "bad.jsonl"
    bad.parent.mkdir()
    bad.write_text(json.dumps({"image_id": "x"}) + "\n")
    r2 = PackedReader.__new__(PackedReader)
    r2.root = tmp_path
    with pytest.raises(DataError, match=r"bad\.jsonl:1"):
        r2.eval_subset("bad")
    assert reader.eval_subset("test_obj") == [{"image_id": reader.object_table("test")["uid"][0],
                                               "width": TOY_WIDTH, "height": TOY_HEIGHT}]


def test_parquet_files_read_like_the_saved_dict(toy_world, tmp_path):
    reader = PackedReader(toy_world)
    out = tmp_path / "pq"
    out.mkdir()
    for split in reader.splits:
        reader.split(split).to_parquet(str(out / f"{split}-00000-of-00001.parquet"))
    pq = PackedReader(out)
    assert pq.splits == reader.splits
    a, b = reader.record("train", 0, True), pq.record("train", 0, True)
    np.testing.assert_array_equal(a.image, b.image)
    np.testing.assert_array_equal(a.depth_raw, b.depth_raw)
    np.testing.assert_array_equal(a.objects[0].vertices, b.objects[0].vertices)


def test_array_columns_read_like_image_columns(toy_world, tmp_path):
    """A packed variant that stores image / depth / mask as nested uint8 arrays reads the same."""
    from datasets import Dataset, Features, List, Value

    reader = PackedReader(toy_world)
    ds = reader.split("val")
    feats = dict(ds.features)
    for k in ("image", "panoptic_mask"):
        feats[k] = List(List(List(Value("uint8"))))
    feats["depth"] = List(List(Value("uint8")))
    rec = reader.record("val", 0, True)
    row = {k: ds[0][k] for k in ("uid", "scene_id", "K", "wrd2cam_rect", "rect_inv", "objects")}
    row.update(image=rec.image.tolist(), depth=rec.depth_raw.tolist(),
               panoptic_mask=encode_panoptic(panoptic_id(rec.classes, rec.instances)).tolist())
    out = tmp_path / "arr"
    Dataset.from_list([row], features=Features(feats)).to_parquet(str(out / "val-00000.parquet"))
    b = PackedReader(out).record("val", 0, True)
    for name in ("image", "depth_raw", "classes", "instances", "K"):
        np.testing.assert_array_equal(getattr(b, name), getattr(rec, name))


def test_rooms_place_objects_without_overlap_and_cameras_pitch_down(toy_world):
    from pixarmesh.geometry.boxes import aabb_corners, box_iou

    reader = PackedReader(toy_world)
    pairs = 0
    for rec in _all_records(reader):
        boxes = [transform_points(o.transform, aabb_corners(*o.bounds)) for o in rec.objects]
        for o in rec.objects:  # standing on the floor (y = 0), upright, yawed
            t = o.transform[:3, :3]
            assert abs(transform_points(o.transform, aabb_corners(*o.bounds))[:, 1].min()) < 1e-9
            np.testing.assert_allclose(t[1], [0, np.linalg.norm(t[1]), 0], atol=1e-12)
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                assert box_iou(boxes[i], boxes[j]) == 0.0
                pairs += 1
        pitch = np.arctan2(rec.rect_inv[1, 2], rec.rect_inv[1, 1])
        assert 0.2 <= pitch <= 0.45  # looking down into the room
        np.testing.assert_allclose(rec.rect_inv[0], [1, 0, 0], atol=1e-12)
    assert pairs >= 5


def test_catalog_has_every_class_low_and_high_poly():
    import trimesh

    catalog = make_catalog(0, 16)  # 4 models per class
    assert sorted(catalog) == list(range(1, 12))
    faces = [len(e.faces) for entries in catalog.values() for e in entries]
    assert sum(f > 1000 for f in faces) >= 3  # marching-cubes variants give preprocessing real work
    assert sum(f <= 300 for f in faces) >= len(faces) // 2  # mostly artist-like low poly
    for entries in catalog.values():
        for e in entries:
            lo, hi = e.vertices.min(0), e.vertices.max(0)
            assert abs(lo[1]) < 1e-9 and np.allclose((lo + hi)[[0, 2]], 0)  # on the floor, centred
            assert trimesh.Trimesh(e.vertices, e.faces, process=False).volume > 0  # outward faces


def test_models_per_class_sets_the_shared_catalogue(tmp_path):
    summary = generate_toy_world(tmp_path / "w", 4, seed=3, height=24, width=32, models_per_class=1)
    assert summary["models"] == len(make_catalog(3, 4, 1)) == 11 and summary["models_per_class"] == 1
    assert sorted(p.name for p in (tmp_path / "w" / "meshes").iterdir()) == sorted(
        f"{e.model_id}.ply" for entries in make_catalog(3, 4, 1).values() for e in entries)
    with pytest.raises(ValueError, match="models_per_class"):
        make_catalog(0, 4, 0)


def test_split_sizes_default_and_explicit():
    assert split_of_scenes(10) == ["train"] * 7 + ["val"] + ["test"] * 2
    assert split_of_scenes(2) == ["train", "train"]
    assert split_of_scenes(10, test=3, val=0) == ["train"] * 7 + ["test"] * 3
    assert split_of_scenes(10, test=1) == ["train"] * 8 + ["val"] + ["test"]
    assert split_of_scenes(2, test=0) == ["train", "train"]  # below 3 scenes a size left out is 0
    assert split_of_scenes(2, test=1) == ["train", "test"]
    with pytest.raises(ValueError, match="no training scene"):
        split_of_scenes(4, test=2, val=2)


def test_bad_split_sizes_write_nothing(tmp_path):
    with pytest.raises(ValueError, match="no training scene"):
        generate_toy_world(tmp_path / "w", 3, test_scenes=3)
    assert not (tmp_path / "w").exists()
