"""Writes a toy world in the packed 3D-FRONT schema (the embedded data of the demo and the tests).

`generate_toy_world(out, scenes, seed)` builds, all at once and atomically (`io.atomic_output_dir`:
a new folder appears in one rename, or not at all; in a folder holding an earlier toy world only the
entries below are replaced, so `processed/` and any other file stay; a non-empty folder it did not
write is refused unless `overwrite`):

- `out/packed/`: a `datasets.DatasetDict` (`train`, `val`, `test`; an empty split is left out) via
  `save_to_disk`, one row per image;
- `out/meshes/{model_id}.ply`: the GT furniture meshes in their local frame;
- `out/meta/test_obj.jsonl`, `out/meta/test_scene.jsonl`: `{"image_id", "width", "height"}` per line;
- `out/pred/depth/{uid}.png` and `out/pred/masks/{uid}/{masks.npz, annotations.json}`: predicted-like
  inputs (formats in `pixarmesh.data.schema`);
- `out/summary.json`: counts and generation time.

Everything is drawn from `numpy.random.default_rng([seed, ...])`, so one seed gives identical arrays.
"""

from __future__ import annotations

import io
import json
import math
import time
from pathlib import Path

import numpy as np

from pixarmesh.data.schema import (
    ANNOTATIONS_FILE,
    CLASS_NAMES,
    MASKS_FILE,
    encode_depth,
    encode_panoptic,
    encode_pred_depth,
    is_object_class,
    packed_features,
    panoptic_id,
)
from pixarmesh.data.toy.furniture import FURNITURE_CLASSES, make_furniture
from pixarmesh.data.toy.predicted import predicted_depth, predicted_masks
from pixarmesh.data.toy.render import render
from pixarmesh.data.toy.room import CatalogEntry, make_room
from pixarmesh.geometry.boxes import transform_points
from pixarmesh.io import atomic_output_dir, atomic_write_bytes, atomic_write_text, check_output_dir

__all__ = ["generate_toy_world", "make_catalog", "split_of_scenes", "mesh_to_ply_bytes"]

_PALETTE = {1: (0.55, 0.35, 0.2), 2: (0.8, 0.75, 0.65), 3: (0.6, 0.4, 0.25), 4: (0.35, 0.45, 0.6),
            5: (0.65, 0.5, 0.3), 6: (0.5, 0.5, 0.5), 7: (0.7, 0.55, 0.4), 8: (0.9, 0.85, 0.5),
            9: (0.45, 0.3, 0.2), 10: (0.5, 0.35, 0.25), 11: (0.3, 0.6, 0.3), 12: (0.85, 0.85, 0.8),
            13: (0.6, 0.55, 0.5), 14: (0.95, 0.95, 0.95)}
HIGH_POLY_FRACTION = 0.25
TOY_OWNER = "make-toy-data"  # the command named in the output folder's manifest


def make_catalog(seed: int, scenes: int, models_per_class: int | None = None) -> dict[int, list[CatalogEntry]]:
    """Furniture models shared by all rooms, a quarter high-poly.

    `models_per_class` defaults to max(2, ceil(scenes / 4)); a small catalogue makes each model recur
    in many rooms, as 3D-FUTURE models do across 3D-FRONT scenes.
    """
    per_class = models_per_class if models_per_class is not None else max(2, math.ceil(scenes / 4))
    if per_class < 1:
        raise ValueError(f"models_per_class must be >= 1, got {per_class}")
    catalog = {}
    for cid in sorted(FURNITURE_CLASSES):
        entries = []
        for k in range(per_class):
            rng = np.random.default_rng([seed, 1, cid, k])
            v, f = make_furniture(cid, rng, high_poly=rng.random() < HIGH_POLY_FRACTION)
            entries.append(CatalogEntry(f"toy-{CLASS_NAMES[cid]}-{k:03d}", cid, v, f))
        catalog[cid] = entries
    return catalog


def split_of_scenes(scenes: int, test: int | None = None, val: int | None = None) -> list[str]:
    """Split name per scene: the last `test` scenes test, the `val` before them val, the rest train.

    A size left None defaults to ~20 % (test) / ~10 % (val), at least one each from 3 scenes on and
    none below 3 scenes (so a tiny world is all train).
    """
    def default(fraction: float) -> int:
        return max(1, round(fraction * scenes)) if scenes >= 3 else 0

    n_test = default(0.2) if test is None else test
    n_val = default(0.1) if val is None else val
    if n_test < 0 or n_val < 0 or n_test + n_val >= max(scenes, 1):
        raise ValueError(f"{n_test} test and {n_val} val scenes leave no training scene out of {scenes}")
    return ["train"] * (scenes - n_test - n_val) + ["val"] * n_val + ["test"] * n_test


def mesh_to_ply_bytes(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False)
    return trimesh.exchange.ply.export_ply(mesh, encoding="binary")


def _png(array: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", array)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def _scene_row(seed: int, s: int, catalog, height: int, width: int, num_objects, root: Path) -> dict:
    rng = np.random.default_rng([seed, 2, s])
    room = make_room(rng, catalog, height, width, num_objects)
    models = {e.model_id: e for entries in catalog.values() for e in entries}
    items = []
    for cls, inst, v, f in room.surfaces:
        items.append((v, f, int(panoptic_id(cls, inst)), np.asarray(_PALETTE[cls])))
    for ob in room.objects:
        e = models[ob.model_id]
        tint = rng.uniform(0.75, 1.25, 3)
        items.append((transform_points(ob.transform, e.vertices), e.faces, int(panoptic_id(ob.class_id, ob.inst_id)),
                      np.clip(np.asarray(_PALETTE[ob.class_id]) * tint, 0, 1)))
    rgb, depth, ids = render(items, room.K, room.extrinsic, height, width)
    classes, insts = ids // 1000, ids % 1000
    visible = {int(i) for i in np.unique(insts[is_object_class(classes)])}
    objs = [ob for ob in room.objects if ob.inst_id in visible]
    uid = f"toy{seed}_{s:05d}"
    pd = predicted_depth(depth, rng)
    atomic_write_bytes(root / "pred" / "depth" / f"{uid}.png", _png(encode_pred_depth(pd)))
    masks, ann = predicted_masks(classes, insts, rng)
    buf = io.BytesIO()
    np.savez_compressed(buf, masks=masks)
    atomic_write_bytes(root / "pred" / "masks" / uid / MASKS_FILE, buf.getvalue())
    atomic_write_text(root / "pred" / "masks" / uid / ANNOTATIONS_FILE,
                      json.dumps({"image_id": uid, "height": height, "width": width, "objects": ann}, indent=1))
    return {
        "uid": uid,
        "scene_id": f"toy{seed}_scene{s:05d}",
        "image": rgb,
        "depth": encode_depth(depth),
        "K": room.K.tolist(),
        "wrd2cam_rect": room.wrd2cam_rect.tolist(),
        "rect_inv": room.rect_inv.tolist(),
        "panoptic_mask": encode_panoptic(ids),
        "objects": {
            "bounds": [np.stack([models[o.model_id].vertices.min(0), models[o.model_id].vertices.max(0)]).tolist()
                       for o in objs],
            "transforms": [o.transform.tolist() for o in objs],
            "model_ids": [o.model_id for o in objs],
            "inst_ids": [o.inst_id for o in objs],
            "vertices": [models[o.model_id].vertices.astype(np.float32).tolist() for o in objs],
            "faces": [models[o.model_id].faces.astype(np.int32).tolist() for o in objs],
        },
    }


def generate_toy_world(out: str | Path, scenes: int, seed: int = 0, height: int = 484, width: int = 648,
                       num_objects: tuple[int, int] = (3, 8), models_per_class: int | None = None,
                       test_scenes: int | None = None, val_scenes: int | None = None, overwrite: bool = False) -> dict:
    """Write a toy world with `scenes` rooms (one image each) to `out`; returns the summary dict.

    `test_scenes` / `val_scenes`: sizes of those splits (default ~20 % / ~10 %, see `split_of_scenes`).
    `overwrite`: write into a non-empty folder that holds no toy world, replacing only the toy world's entries.
    """
    import datasets
    from datasets import Dataset, DatasetDict

    datasets.disable_progress_bars()
    if scenes < 1:
        raise ValueError(f"scenes must be >= 1, got {scenes}")
    if height < 8 or width < 8:
        raise ValueError(f"image size {height}x{width} is too small (at least 8x8)")
    splits = split_of_scenes(scenes, test_scenes, val_scenes)  # checked before anything is written
    check_output_dir(out, TOY_OWNER, overwrite)
    t0 = time.perf_counter()
    catalog = make_catalog(seed, scenes, models_per_class)
    with atomic_output_dir(out, TOY_OWNER, overwrite) as tmp:
        for entries in catalog.values():
            for e in entries:
                atomic_write_bytes(tmp / "meshes" / f"{e.model_id}.ply", mesh_to_ply_bytes(e.vertices, e.faces))
        t1 = time.perf_counter()
        rows: dict[str, list[dict]] = {"train": [], "val": [], "test": []}
        for s in range(scenes):
            rows[splits[s]].append(_scene_row(seed, s, catalog, height, width, num_objects, tmp))
        t2 = time.perf_counter()
        features = packed_features()
        # an empty split cannot be saved and loaded back, so it is left out (e.g. below 3 scenes, or --val-scenes 0)
        dd = DatasetDict({k: Dataset.from_list(v, features=features) for k, v in rows.items() if v})
        dd.save_to_disk(str(tmp / "packed"))
        lines = "".join(json.dumps({"image_id": r["uid"], "width": width, "height": height}) + "\n"
                        for r in rows["test"])
        atomic_write_text(tmp / "meta" / "test_obj.jsonl", lines)
        atomic_write_text(tmp / "meta" / "test_scene.jsonl", lines)
        summary = {
            "seed": seed, "scenes": scenes, "height": height, "width": width, "models_per_class": len(catalog[1]),
            "splits": {k: len(v) for k, v in rows.items()},
            "test_scenes": len(rows["test"]), "val_scenes": len(rows["val"]),
            "models": sum(len(v) for v in catalog.values()),
            "objects": sum(len(r["objects"]["inst_ids"]) for v in rows.values() for r in v),
            "seconds_catalog": round(t1 - t0, 3),
            "seconds_per_scene": round((t2 - t1) / scenes, 4),
            "seconds_total": round(time.perf_counter() - t0, 3),
        }
        atomic_write_text(tmp / "summary.json", json.dumps(summary, indent=1) + "\n")
    return summary
