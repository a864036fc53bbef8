"""The packed reader: what it reads (object table, parquet layouts) and how it rejects bad rows and inputs."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pytest

from pixarmesh.data.front3d import DataError, PackedReader
from pixarmesh.data.schema import ANNOTATIONS_FILE, MASKS_FILE


def test_object_table_reads_chunked_splits_without_copying_the_meshes(toy_world):
    import datasets

    reader = PackedReader(toy_world)
    both = datasets.concatenate_datasets([reader.split("train"), reader.split("val")])
    objects = both.data.table.column("objects")
    assert objects.num_chunks >= 2
    mesh_bytes = sum(c.field(n).nbytes for c in objects.chunks for n in ("vertices", "faces"))
    reader._splits["both"] = both
    pool = pa.proxy_memory_pool(pa.default_memory_pool())
    before = pa.default_memory_pool()
    pa.set_memory_pool(pool)
    try:
        table = reader.object_table("both")
    finally:
        pa.set_memory_pool(before)
    assert pool.max_memory() < mesh_bytes / 20  # combining the chunks would copy every mesh (>= mesh_bytes)
    for key in ("uid", "inst_ids", "model_ids", "bounds", "transforms"):
        assert table[key] == reader.object_table("train")[key] + reader.object_table("val")[key]
    assert np.asarray(table["transforms"][-1]).shape[1:] == (4, 4)


def test_parquet_split_names_from_shards_folders_and_stems(toy_world, tmp_path):
    reader = PackedReader(toy_world)
    layouts = {  # file under the packed folder, per split
        "hub": {s: f"data/{s}-00000-of-00001.parquet" for s in reader.splits},
        "folders": {s: f"{s}/part-0.parquet" for s in reader.splits},
        "stems": {s: f"{s}.parquet" for s in reader.splits},
        "hub_hashed": {s: f"data/{s}-00000-of-00001-3f2a9c1d.parquet" for s in reader.splits},  # older push_to_hub
        "folder_shards": {s: f"{s}/data-00000-of-00001.parquet" for s in reader.splits},  # the folder wins
        "stem_suffix": {s: f"{s}-part1.parquet" for s in reader.splits},
    }
    for name, files in layouts.items():
        for split, rel in files.items():
            (tmp_path / name / rel).parent.mkdir(parents=True, exist_ok=True)
            reader.split(split).to_parquet(str(tmp_path / name / rel))
        pq = PackedReader(tmp_path / name)
        assert pq.splits == ["test", "train", "val"], name
        for split in pq.splits:
            assert pq.object_table(split)["uid"] == reader.object_table(split)["uid"], (name, split)


@pytest.mark.parametrize("edit, message", [
    (lambda ids: [ids[0]] * len(ids), "given to more than one object"),
    (lambda ids: [i + 1000 for i in ids], "outside 0..999"),  # full panoptic ids instead of instances
    (lambda ids: [-1] + ids[1:], "outside 0..999"),
])
def test_bad_inst_ids_name_the_row(toy_world, edit, message):
    reader = PackedReader(toy_world)
    ids = reader.object_table("train")["inst_ids"]
    row = next(r for r in range(len(ids)) if len(ids[r]) >= 2)
    reader.record("train", row)  # fine before the edit
    ids[row] = edit(ids[row])
    with pytest.raises(DataError, match=rf"\[train\] row {row}: inst_id .*{message}"):
        reader.record("train", row)


def _pred_root(toy_world, tmp_path):
    """A writable dataset root: the toy world's packed rows (linked) and a copy of its predicted inputs."""
    import shutil

    root = tmp_path / "root"
    root.mkdir()
    (root / "packed").symlink_to(toy_world / "packed")
    shutil.copytree(toy_world / "pred", root / "pred")
    reader = PackedReader(root)
    return reader, reader.object_table("test")["uid"][0]


def _rewrite(reader, uid, edit=None, masks=None):
    folder = reader.root / "pred" / "masks" / uid
    ann = json.loads((folder / ANNOTATIONS_FILE).read_text())
    if edit is not None:
        ann["objects"] = [edit(dict(o)) for o in ann["objects"]]
    (folder / ANNOTATIONS_FILE).write_text(json.dumps(ann))
    if masks is not None:
        np.savez(folder / MASKS_FILE, masks=masks)


@pytest.mark.parametrize("edit", [
    lambda o: {k: v for k, v in o.items() if k != "class_id"},  # label only
    lambda o: {**{k: v for k, v in o.items() if k not in ("class_id", "score")}, "label": f"{o['label']}(0.25)"},
    lambda o: {**o, "class_id": o["label"].upper()},  # the class given by name
    lambda o: {**o, "class_id": str(o["class_id"])},  # a number as a string
])
def test_predicted_mask_classes_by_label_or_name(toy_world, tmp_path, edit):
    reader, uid = _pred_root(toy_world, tmp_path)
    before = reader.pred_masks(uid).objects
    _rewrite(reader, uid, edit)
    after = reader.pred_masks(uid).objects
    assert [o["class_id"] for o in after] == [o["class_id"] for o in before] and len(after) >= 1
    scores = [o["score"] for o in after]
    assert scores == [0.25] * len(after) if "(0.25)" in after[0]["label"] else scores == [o["score"] for o in before]


def test_unknown_predicted_label_names_the_file_and_label(toy_world, tmp_path):
    reader, uid = _pred_root(toy_world, tmp_path)
    _rewrite(reader, uid, lambda o: {**{k: v for k, v in o.items() if k != "class_id"}, "label": "armchair(0.9)"})
    with pytest.raises(DataError, match=rf"{uid}/annotations\.json: annotation 0 has the unknown class label "
                                        r"'armchair\(0\.9\)'"):
        reader.pred_masks(uid)
    _rewrite(reader, uid, lambda o: {k: v for k, v in o.items() if k not in ("class_id", "label")})
    with pytest.raises(DataError, match="neither a class_id nor a label"):
        reader.pred_masks(uid)


def test_sam_shaped_masks_read_like_stacked_masks(toy_world, tmp_path):
    reader, uid = _pred_root(toy_world, tmp_path)
    masks = reader.pred_masks(uid).masks  # (K, H, W)
    _rewrite(reader, uid, masks=masks[:, None])  # (K, 1, H, W)
    np.testing.assert_array_equal(reader.pred_masks(uid).masks, masks)


def test_predicted_inputs_of_another_size_name_both_sizes(toy_world, tmp_path):
    import cv2

    reader, uid = _pred_root(toy_world, tmp_path)
    h, w = reader.record("test", 0).image.shape[:2]
    assert reader.pred_masks(uid, (h, w)).masks.shape[1:] == reader.pred_depth(uid, (h, w)).shape == (h, w)
    _rewrite(reader, uid, masks=reader.pred_masks(uid).masks[:, ::2, ::2])
    with pytest.raises(DataError, match=rf"masks\.npz: each mask is {(h + 1) // 2}x{(w + 1) // 2} .* image is {h}x{w}"):
        reader.pred_masks(uid, (h, w))
    path = reader.root / "pred" / "depth" / f"{uid}.png"
    cv2.imwrite(str(path), cv2.imread(str(path), cv2.IMREAD_UNCHANGED)[:h // 2])
    with pytest.raises(DataError, match=rf"{uid}\.png: the predicted depth is {h // 2}x{w} .* image is {h}x{w}"):
        reader.pred_depth(uid, (h, w))


def test_instance_zero_is_a_valid_id(toy_world):
    """A furniture pixel with panoptic id class * 1000 is instance 0 of its class: not rejected."""
    reader = PackedReader(toy_world)
    ids = reader.object_table("train")["inst_ids"]
    row = next(r for r in range(len(ids)) if 0 not in ids[r])
    ids[row] = [0] + ids[row][1:]
    assert reader.record("train", row).objects[0].inst_id == 0
