"""The packed 3D-FRONT schema (DESIGN §4): columns, class table, depth / panoptic / predicted encodings.

One row per image:

- `uid`, `scene_id` (str); `image` (H, W, 3) uint8 RGB; `depth` (H, W) uint8 with
  metres = (1 - v / 255) * 10 and 255 = invalid; `K` (3, 3); `wrd2cam_rect` (4, 4); `rect_inv` (3, 3);
- `panoptic_mask` (H, W, 3) uint8 RGB with id = 65536 R + 256 G + B, instance = id % 1000,
  class = id // 1000 (0 = nothing);
- `objects`: per-object lists `bounds` (2, 3) local AABB, `transforms` (4, 4) local -> world,
  `model_ids` (str), `inst_ids` (int), `vertices` (V, 3), `faces` (F, 3) in the local frame.

Predicted inputs (the formats of Depth Pro and Grounded-SAM outputs as the pipeline reads them):

- depth: `pred/depth/{uid}.png`, a 16-bit grey PNG with metres = v / 65535 * 20;
- masks: `pred/masks/{uid}/masks.npz` holding `masks` (K, H, W) bool, plus
  `pred/masks/{uid}/annotations.json` = ``{"image_id": uid, "height": H, "width": W,
  "objects": [{"index": k, "label": name, "class_id": int, "score": float,
  "box": [x0, y0, x1, y1]}, ...]}`` where `index` is the mask's position in `masks` and `box` is the
  inclusive pixel box (x = column, y = row). The toy world adds `"source_inst_ids"` (the GT instances a
  mask came from); readers ignore unknown keys. The reader also takes `masks` (K, 1, H, W) as SAM returns
  them, and a class given by name (`class_id` or `label`, Grounded-SAM's "chair(0.89)" included;
  names from `CLASS_NAMES`, the suffix's score standing in for a missing `score`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["CLASS_NAMES", "OBJECT_CLASSES", "WALL", "FLOOR", "CEILING", "CLASS_IDS", "is_object_class",
           "encode_depth", "decode_depth", "DEPTH_MAX", "DEPTH_STEP", "encode_panoptic", "decode_panoptic",
           "panoptic_id", "encode_pred_depth", "decode_pred_depth", "PRED_DEPTH_MAX", "packed_features",
           "MASKS_FILE", "ANNOTATIONS_FILE", "MAX_INST_ID"]

CLASS_NAMES = {
    1: "cabinet", 2: "bed", 3: "chair", 4: "sofa", 5: "table", 6: "desk", 7: "dresser", 8: "lamp",
    9: "nightstand", 10: "bookshelf", 11: "other", 12: "wall", 13: "floor", 14: "ceiling",
}
CLASS_IDS = {name: cid for cid, name in CLASS_NAMES.items()}
OBJECT_CLASSES = tuple(range(1, 12))  # furniture; 12+ are walls / floor / ceiling
WALL, FLOOR, CEILING = 12, 13, 14

DEPTH_MAX = 10.0  # metres at v = 0
DEPTH_STEP = DEPTH_MAX / 255  # metres per uint8 step
PRED_DEPTH_MAX = 20.0  # metres at v = 65535 in the 16-bit predicted depth

MAX_INST_ID = 999  # object instances are 0..999: panoptic id = class * 1000 + instance

MASKS_FILE = "masks.npz"
ANNOTATIONS_FILE = "annotations.json"


def is_object_class(class_id) -> np.ndarray:
    c = np.asarray(class_id)
    return (c >= 1) & (c < WALL)


def encode_depth(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) uint8 packed depth from metres (NaN / <= 0 = invalid -> 255); clipped to [0, 10) m."""
    d = np.asarray(depth_m, np.float64)
    ok = np.isfinite(d) & (d > 0)
    v = np.full(d.shape, 255, np.uint8)
    v[ok] = np.clip(np.rint((1.0 - d[ok] / DEPTH_MAX) * 255), 0, 254).astype(np.uint8)
    return v


_DEPTH_LUT = np.where(np.arange(256) == 255, np.nan, (1.0 - np.arange(256) / 255.0) * DEPTH_MAX).astype(np.float32)


def decode_depth(v: np.ndarray) -> np.ndarray:
    """(H, W) float32 metres from the packed uint8 depth; invalid (255) -> NaN."""
    v = np.asarray(v)
    if v.ndim == 3:  # stored as an RGB/LA image: take the first channel
        v = v[..., 0]
    if v.dtype != np.uint8:
        raise ValueError(f"packed depth must be uint8, got {v.dtype}")
    return _DEPTH_LUT[v]


def panoptic_id(class_id, inst_id) -> np.ndarray:
    return np.asarray(class_id, np.int64) * 1000 + np.asarray(inst_id, np.int64)


def encode_panoptic(ids: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB from panoptic ids (H, W) (id = 65536 R + 256 G + B)."""
    ids = np.asarray(ids, np.int64)
    if ids.min(initial=0) < 0 or ids.max(initial=0) >= 1 << 24:
        raise ValueError("panoptic ids must lie in [0, 2^24)")
    return np.stack([(ids >> 16) & 255, (ids >> 8) & 255, ids & 255], axis=-1).astype(np.uint8)


def decode_panoptic(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(class (H, W) int32, instance (H, W) int32) from the RGB panoptic mask."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] < 3:
        raise ValueError(f"panoptic mask must be (H, W, 3) RGB, got shape {rgb.shape}")
    ids = (rgb[..., 0].astype(np.int32) << 16) | (rgb[..., 1].astype(np.int32) << 8) | rgb[..., 2]
    classes = ids // 1000
    return classes, ids - classes * 1000


def encode_pred_depth(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) uint16 predicted-depth encoding, v = round(d / 20 * 65535), clipped to [0, 20] m."""
    d = np.nan_to_num(np.asarray(depth_m, np.float64), nan=0.0)
    return np.clip(np.rint(d / PRED_DEPTH_MAX * 65535), 0, 65535).astype(np.uint16)


def decode_pred_depth(v: np.ndarray) -> np.ndarray:
    """(H, W) float32 metres from the 16-bit predicted depth; 0 -> NaN (no prediction)."""
    v = np.asarray(v)
    if v.dtype != np.uint16:
        raise ValueError(f"predicted depth must be 16-bit, got {v.dtype}")
    d = v.astype(np.float32) / 65535.0 * PRED_DEPTH_MAX
    d[v == 0] = np.nan
    return d


def packed_features():
    """The `datasets.Features` of a packed row (images as lossless PNG)."""
    from datasets import Features, Image, List, Value

    f32 = Value("float32")
    f64 = Value("float64")
    return Features({
        "uid": Value("string"),
        "scene_id": Value("string"),
        "image": Image(),
        "depth": Image(),
        "K": List(List(f64)),
        "wrd2cam_rect": List(List(f64)),
        "rect_inv": List(List(f64)),
        "panoptic_mask": Image(),
        "objects": {
            "bounds": List(List(List(f64))),
            "transforms": List(List(List(f64))),
            "model_ids": List(Value("string")),
            "inst_ids": List(Value("int32")),
            "vertices": List(List(List(f32))),
            "faces": List(List(List(Value("int32")))),
        },
    })
