"""Writes perception outputs in the predicted-input formats of `data.schema` (what `PackedReader` reads).

Per image `uid`, under `root`:

- `pred/depth/{uid}.png`: 16-bit grey PNG, metres = v / 65535 * 20 (`encode_pred_depth`);
- `pred/masks/{uid}/masks.npz` (`masks` (K, H, W) bool) and `annotations.json` (image_id, height,
  width, objects with index, label, class_id, score, box = the mask's inclusive pixel box, plus
  `det_box` (the detector's box) and `mask_score` (SAM's predicted IoU)); the folder appears in one rename;
- `pred/camera/{uid}.json`: image size, K and where it came from, Depth Pro's FoV, and the gravity
  estimate (pitch, roll, `rect_inv`, `wrd2cam_rect`, `camera_to_gravity` = the rotation taking
  OpenCV camera points to the gravity frame, the floor plane).

`write_packed(root, items)` also writes the photos as packed rows (`root/packed`, one split, no GT
objects; the uint8 packed depth is the coarse GT encoding, so read depth with `data.depth: pred`),
`pred/` for each and `meta/test_obj.jsonl` / `meta/test_scene.jsonl`: a dataset root that
`PackedReader` opens like the toy world.

Every file is written atomically (`pixarmesh.io`).
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from pixarmesh.data.schema import (
    ANNOTATIONS_FILE,
    CLASS_NAMES,
    MASKS_FILE,
    encode_panoptic,
    encode_pred_depth,
    packed_features,
    panoptic_id,
)
from pixarmesh.io import atomic_dir, atomic_write_bytes, atomic_write_text
from pixarmesh.perception.instances import mask_box

__all__ = ["write_perceived", "write_packed", "packed_row", "annotations", "camera_json", "depth_png", "CAMERA_DIR"]

CAMERA_DIR = "camera"


def depth_png(depth_m: np.ndarray) -> bytes:
    """16-bit PNG bytes of a metric depth map (H, W) in the predicted-depth encoding."""
    import cv2

    ok, buf = cv2.imencode(".png", encode_pred_depth(depth_m))
    if not ok:
        raise RuntimeError("16-bit PNG encoding failed")
    return buf.tobytes()


def annotations(p) -> dict:
    """The `annotations.json` content of a `PerceivedImage` (empty masks are left out of the file's list)."""
    h, w = p.depth.shape
    inst = p.instances
    objects = []
    for k in range(len(inst)):
        if not inst.masks[k].any():
            continue
        cid = int(inst.class_ids[k])
        objects.append({"index": k, "label": CLASS_NAMES[cid], "class_id": cid, "score": float(inst.scores[k]),
                        "box": mask_box(inst.masks[k]), "det_box": [float(v) for v in inst.boxes[k]],
                        "mask_score": float(inst.mask_scores[k]), "outliers_removed": int(p.outliers_removed[k])})
    return {"image_id": p.uid, "height": int(h), "width": int(w), "objects": objects}


def camera_json(p, source: str | None = None) -> dict:
    h, w = p.depth.shape
    return {"image_id": p.uid, "source": source, "height": int(h), "width": int(w), "K": p.K.tolist(),
            "intrinsics": {"fx": float(p.K[0, 0]), "fy": float(p.K[1, 1]), "cx": float(p.K[0, 2]),
                           "cy": float(p.K[1, 2]), "source": p.focal_source},
            "fov_deg": p.fov_deg, "gravity": p.gravity.to_json(), "detections": dict(p.instances.counts)}


def write_perceived(root: str | Path, p, source: str | None = None) -> dict[str, Path]:
    """Write one `PerceivedImage` under `root/pred/`; returns the written paths."""
    pred = Path(root) / "pred"
    depth_path = pred / "depth" / f"{p.uid}.png"
    atomic_write_bytes(depth_path, depth_png(p.depth))
    mask_dir = pred / "masks" / p.uid
    with atomic_dir(mask_dir) as tmp:
        buf = io.BytesIO()
        np.savez_compressed(buf, masks=np.asarray(p.instances.masks, bool))
        atomic_write_bytes(tmp / MASKS_FILE, buf.getvalue())
        atomic_write_text(tmp / ANNOTATIONS_FILE, json.dumps(annotations(p), indent=1))
    cam_path = pred / CAMERA_DIR / f"{p.uid}.json"
    atomic_write_text(cam_path, json.dumps(camera_json(p, source), indent=1))
    return {"depth": depth_path, "masks": mask_dir / MASKS_FILE, "annotations": mask_dir / ANNOTATIONS_FILE,
            "camera": cam_path}


def packed_row(p) -> dict:
    """A packed-schema row of a `PerceivedImage` (panoptic ids = 1000 class + instance, no GT objects)."""
    rec = p.to_record()
    ids = np.where(rec.instances > 0, panoptic_id(rec.classes, rec.instances), 0)
    empty = {"bounds": [], "transforms": [], "model_ids": [], "inst_ids": [], "vertices": [], "faces": []}
    return {"uid": p.uid, "scene_id": rec.scene_id, "image": rec.image, "depth": rec.depth_raw,
            "K": rec.K.tolist(), "wrd2cam_rect": rec.wrd2cam_rect.tolist(), "rect_inv": rec.rect_inv.tolist(),
            "panoptic_mask": encode_panoptic(ids), "objects": empty}


def write_packed(root: str | Path, items: list, split: str = "test", sources: list | None = None) -> Path:
    """Write `PerceivedImage`s as a dataset root (module docstring); `root/packed` appears in one rename."""
    import datasets
    from datasets import Dataset, DatasetDict

    if not items:
        raise ValueError(f"{root}: no images to pack")
    datasets.disable_progress_bars()
    root = Path(root)
    for i, p in enumerate(items):
        write_perceived(root, p, None if sources is None else sources[i])
    with atomic_dir(root / "packed") as tmp:
        DatasetDict({split: Dataset.from_list([packed_row(p) for p in items], features=packed_features())}
                    ).save_to_disk(str(tmp))
    lines = "".join(json.dumps({"image_id": p.uid, "width": int(p.depth.shape[1]), "height": int(p.depth.shape[0])})
                    + "\n" for p in items)
    for name in ("test_obj", "test_scene"):
        atomic_write_text(root / "meta" / f"{name}.jsonl", lines)
    return root / "packed"
