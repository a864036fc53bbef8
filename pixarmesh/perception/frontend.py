"""One photo -> the per-image inputs the reader and the dataset understand.

`perceive_image` runs Depth Pro (metric depth, and K when no intrinsics are given), the floor-plane
gravity estimate and Grounded-SAM, then cleans every instance mask by statistical outlier removal of
its back-projected points (flying pixels at depth edges leave the mask). The result, a
`PerceivedImage`, holds what a packed row holds for a real photo:

- `image` (H, W, 3) uint8 RGB, `depth` (H, W) float32 metres, `K` (3, 3);
- `rect_inv` (3, 3) and `wrd2cam_rect` (4, 4) (identity: the gravity frame is the world, see
  `gravity`), so `geometry.camera.gravity_from_camera(wrd2cam_rect, rect_inv)` is the rectification;
- instance masks (K, H, W) bool with class ids and scores.

`to_record()` gives a `data.front3d.ImageRecord` without GT objects (panoptic class / instance maps
painted from the masks, higher scores on top).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pixarmesh.data.front3d import ImageRecord
from pixarmesh.data.schema import encode_depth
from pixarmesh.geometry.camera import backproject
from pixarmesh.perception.depth import estimate_depth
from pixarmesh.perception.gravity import FloorSettings, Gravity, estimate_gravity, statistical_inliers
from pixarmesh.perception.instances import Instances, InstanceSettings, segment_instances

__all__ = ["PerceptionSettings", "PerceivedImage", "perceive_image", "clean_masks", "paint_instances"]


@dataclass(frozen=True)
class PerceptionSettings:
    instances: InstanceSettings = field(default_factory=InstanceSettings)
    floor: FloorSettings = field(default_factory=FloorSettings)
    outlier_neighbours: int = 20  # statistical outlier removal of object points
    outlier_std_ratio: float = 2.0


@dataclass
class PerceivedImage:
    uid: str
    image: np.ndarray  # (H, W, 3) uint8 RGB
    depth: np.ndarray  # (H, W) float32 metres
    K: np.ndarray  # (3, 3)
    fov_deg: float | None
    focal_source: str  # "given" | "depth_pro"
    gravity: Gravity
    instances: Instances  # masks after outlier removal
    outliers_removed: np.ndarray  # (K,) int64 pixels removed from each mask

    @property
    def rect_inv(self) -> np.ndarray:
        return self.gravity.rect_inv

    @property
    def wrd2cam_rect(self) -> np.ndarray:
        return self.gravity.wrd2cam_rect

    def panoptic(self) -> tuple[np.ndarray, np.ndarray]:
        return paint_instances(self.instances.masks, self.instances.class_ids, self.instances.scores)

    def to_record(self) -> ImageRecord:
        classes, insts = self.panoptic()
        return ImageRecord(uid=self.uid, scene_id=self.uid, image=self.image, depth_raw=encode_depth(self.depth),
                           depth=self.depth, K=self.K, wrd2cam_rect=self.wrd2cam_rect, rect_inv=self.rect_inv,
                           classes=classes, instances=insts, objects=[])


def paint_instances(masks: np.ndarray, class_ids: np.ndarray, scores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(classes (H, W) int64, instances (H, W) int64): mask k gets instance k + 1; higher scores paint last."""
    masks = np.asarray(masks, bool)
    classes = np.zeros(masks.shape[1:], np.int64)
    insts = np.zeros(masks.shape[1:], np.int64)
    for k in np.argsort(np.asarray(scores), kind="stable"):
        classes[masks[k]] = int(class_ids[k])
        insts[masks[k]] = k + 1
    return classes, insts


def clean_masks(masks: np.ndarray, depth: np.ndarray, K: np.ndarray, neighbours: int = 20,
                std_ratio: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """(cleaned masks (K, H, W) bool, removed pixels (K,) int64): each mask loses the pixels whose
    back-projected points are statistical outliers; pixels without valid depth stay."""
    masks = np.array(masks, bool, copy=True)
    depth = np.asarray(depth, np.float64)
    valid = np.isfinite(depth) & (depth > 0)
    removed = np.zeros(len(masks), np.int64)
    for k in range(len(masks)):
        rows, cols = np.nonzero(masks[k] & valid)
        keep = statistical_inliers(backproject(K, rows, cols, depth[rows, cols]), neighbours, std_ratio)
        masks[k, rows[~keep], cols[~keep]] = False
        removed[k] = int((~keep).sum())
    return masks, removed


def perceive_image(image: np.ndarray, models, intrinsics=None, uid: str = "image",
                   settings: PerceptionSettings | None = None) -> PerceivedImage:
    """Depth, intrinsics, gravity and instances of an (H, W, 3) uint8 RGB photo (`models`: `PerceptionModels`)."""
    settings = settings or PerceptionSettings()
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"{uid}: expected an (H, W, 3) uint8 RGB image, got {image.shape} {image.dtype}")
    d = estimate_depth(image, models.depth, intrinsics)
    gravity = estimate_gravity(d.depth, d.K, settings.floor, where=uid)
    inst = segment_instances(image, models.detector, models.segmenter, settings.instances)
    masks, removed = clean_masks(inst.masks, d.depth, d.K, settings.outlier_neighbours, settings.outlier_std_ratio)
    inst.masks = masks
    return PerceivedImage(uid, image, d.depth, d.K, d.fov_deg, d.focal_source, gravity, inst, removed)
