"""Writes perception outputs in the predicted-input formats of `data.schema` (what `PackedReader` reads).

Per image `uid`, under `root`:

- `pred/depth/{uid}.png`: 16-bit grey PNG, metres = v / 65535 * 20 (`encode_pred_depth`);
- `pred/masks/{uid}/masks.npz` (`masks` (K, H, W) bool) and `annotations.json` (image_id, height,
  width, objects with index, label, class_id, score, box = the mask's inclusive pixel box, plus
  `det_box` (the detector's box) and `mask_score` (SAM's predicted IoU)); the folder appears in one rename;
- `pred/camera/{uid}.json`: image size, K and where it came from, Depth Pro's FoV, and the gravity
  estimate (pitch, roll, `rect_inv`, `wrd2cam_rect`, the floor plane).

Every file is written atomically (`pixarmesh.io`).
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from pixarmesh.data.schema import ANNOTATIONS_FILE, CLASS_NAMES, MASKS_FILE, encode_pred_depth
from pixarmesh.io import atomic_dir, atomic_write_bytes, atomic_write_text
from pixarmesh.perception.instances import mask_box

__all__ = ["write_perceived", "annotations", "camera_json", "depth_png", "CAMERA_DIR"]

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
