"""The packed reader: what it reads (object table, parquet layouts) and how it rejects bad rows and inputs."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from pixarmesh.data.front3d import DataError, PackedReader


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
    (lambda ids: [i + 1000 for i in ids], "outside 1..999"),  # full panoptic ids instead of instances
    (lambda ids: [0] + ids[1:], "outside 1..999"),
])
def test_bad_inst_ids_name_the_row(toy_world, edit, message):
    reader = PackedReader(toy_world)
    ids = reader.object_table("train")["inst_ids"]
    row = next(r for r in range(len(ids)) if len(ids[r]) >= 2)
    reader.record("train", row)  # fine before the edit
    ids[row] = edit(ids[row])
    with pytest.raises(DataError, match=rf"\[train\] row {row}: inst_id .*{message}"):
        reader.record("train", row)
