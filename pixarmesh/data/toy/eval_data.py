"""An evaluation-data folder in the released layout (`pixarmesh.data.eval_data`), derived from a toy world.

`write_toy_eval_data(world, out)` writes, for the test split of the toy world under `world`:

- `3D-FUTURE-model-ply/{model_id}.ply`: every catalogue mesh, each triangle split in four (the same
  surface with 4x the faces: the toy's "undecimated" meshes);
- `ar-eval-gt-undecimated/pcds/{uid}.npz` (`pcds`, (N, 3)): points on the image's GT objects placed by
  `wrd2cam_rect @ transforms[i]`, in the official scene frame (`OFFICIAL_FROM_GRAVITY`), metres;
- `ar-eval-gt-undecimated/bboxes/{uid}.npz` (`bboxes`, (M, 8, 3)): the objects' local AABBs placed the
  same way (our corner order);
- `depth_pro_aligned_npy/{uid}.npy`: the toy's predicted depth with its scale and shift fitted back to
  the GT depth by least squares on the valid GT pixels (what "aligned" means), 0 where invalid;
- `grounded_sam/{uid}/masks.npz` + `mask_annotations.json`: the toy's predicted masks, `class_name`
  per mask, plus one extra mask labelled "lamp" (a block of the image) that readers must skip;
- `test_obj_sub_100.jsonl`, `test_scene.jsonl`: the test images.

The folder appears in one rename, or not at all.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from pixarmesh.data.eval_data import (
    BOXES_DIR,
    DEPTH_DIR,
    MASK_ANNOTATIONS_FILE,
    MASKS_DIR,
    MESH_DIR,
    OBJECT_SUBSET,
    OFFICIAL_FROM_GRAVITY,
    POINTS_DIR,
    SCENE_SUBSET,
    SKIPPED_CLASS,
)
from pixarmesh.data.front3d import ImageRecord, PackedReader, read_ply
from pixarmesh.data.schema import CLASS_NAMES
from pixarmesh.data.toy.writer import mesh_to_ply_bytes
from pixarmesh.geometry.boxes import aabb_corners, transform_points
from pixarmesh.geometry.mesh import sample_surface
from pixarmesh.io import atomic_dir, atomic_write_bytes, atomic_write_text

__all__ = ["write_toy_eval_data", "subdivide"]


def subdivide(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each triangle split in four at its edge midpoints (same surface, 4x the faces)."""
    import trimesh

    v, f = trimesh.remesh.subdivide(np.asarray(vertices, np.float64), np.asarray(faces, np.int64))
    return np.asarray(v, np.float64), np.asarray(f, np.int64)


def _npz(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def _scene_gt(rec: ImageRecord, points: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, 3), boxes (M, 8, 3)) of an image's GT objects in the official scene frame."""
    vs, fs, boxes, offset = [], [], [], 0
    for o in rec.objects:
        to_official = OFFICIAL_FROM_GRAVITY @ rec.wrd2cam_rect @ o.transform
        vs.append(transform_points(to_official, o.vertices))
        fs.append(o.faces + offset)
        offset += len(o.vertices)
        boxes.append(transform_points(to_official, aabb_corners(*o.bounds)))
    pts = sample_surface(np.concatenate(vs), np.concatenate(fs), points, seed)
    return pts, np.stack(boxes)


def _aligned_depth(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """`pred` with a x + b fitted to `gt` on the pixels valid in both; 0 where the result is not positive."""
    ok = np.isfinite(gt) & np.isfinite(pred)
    a, b = np.polyfit(pred[ok].astype(np.float64), gt[ok].astype(np.float64), 1)
    out = a * np.where(np.isfinite(pred), pred, 0.0) + b
    return np.where(np.isfinite(pred) & (out > 0), out, 0.0).astype(np.float32)


def _grounded_sam(reader: PackedReader, rec: ImageRecord) -> tuple[np.ndarray, list[dict]]:
    """The toy's predicted masks with `class_name` annotations, and a lamp mask appended."""
    pm = reader.pred_masks(rec.uid, rec.image.shape[:2])
    masks = [pm.masks[o["index"]] for o in pm.objects]
    ann = [{"class_name": CLASS_NAMES[o["class_id"]], "score": o["score"]} for o in pm.objects]
    h, w = rec.image.shape[:2]
    lamp = np.zeros((h, w), bool)
    lamp[: max(1, h // 6), : max(1, w // 6)] = True
    masks.append(lamp)
    ann.append({"class_name": SKIPPED_CLASS, "score": 0.5})
    return np.stack(masks), ann


def write_toy_eval_data(world: str | Path, out: str | Path, points: int = 4000, seed: int = 0,
                        split: str = "test") -> dict:
    """Write the evaluation-data folder of the toy world `world` to `out`; returns counts."""
    reader = PackedReader(world)
    uids = reader.object_table(split)["uid"]
    models = sorted({m for row in reader.object_table(split)["model_ids"] for m in row})
    with atomic_dir(out) as tmp:
        for m in models:
            v, f = subdivide(*read_ply(reader.root / "meshes" / f"{m}.ply"))
            atomic_write_bytes(tmp / MESH_DIR / f"{m}.ply", mesh_to_ply_bytes(v, f))
        lines = []
        for row, uid in enumerate(uids):
            rec = reader.record(split, row, with_meshes=True)
            pts, boxes = _scene_gt(rec, points, seed + row)
            atomic_write_bytes(tmp / POINTS_DIR / f"{uid}.npz", _npz(pcds=pts.astype(np.float32)))
            atomic_write_bytes(tmp / BOXES_DIR / f"{uid}.npz", _npz(bboxes=boxes.astype(np.float32)))
            depth = _aligned_depth(reader.pred_depth(uid, rec.image.shape[:2]), rec.depth)
            buf = io.BytesIO()
            np.save(buf, depth)
            atomic_write_bytes(tmp / DEPTH_DIR / f"{uid}.npy", buf.getvalue())
            masks, ann = _grounded_sam(reader, rec)
            atomic_write_bytes(tmp / MASKS_DIR / uid / "masks.npz", _npz(masks=masks))
            atomic_write_text(tmp / MASKS_DIR / uid / MASK_ANNOTATIONS_FILE, json.dumps(ann, indent=1))
            h, w = rec.image.shape[:2]
            lines.append(json.dumps({"image_id": uid, "width": w, "height": h}) + "\n")
        for name in (OBJECT_SUBSET, SCENE_SUBSET):
            atomic_write_text(tmp / f"{name}.jsonl", "".join(lines))
    return {"images": len(uids), "models": len(models), "points": points}
