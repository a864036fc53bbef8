"""A prediction folder (what `pixarmesh infer` and `pixarmesh baseline` write) loaded for scoring.

The format and its checking reader live in `pixarmesh.infer.prediction`; this module loads every
complete image of a folder with its canonical meshes as arrays, and places them in the gravity frame
(normalized = (R_y(yaw) p - centre) * scale, p in metres). An image whose file is malformed is listed
in `unreadable` (its objects then count as missing); an object whose mesh cannot be read fails alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pixarmesh.data.augment import SceneTransform
from pixarmesh.data.front3d import DataError, read_ply
from pixarmesh.eval.protocol import has_area
from pixarmesh.geometry.boxes import aabb_corners, box_corners, box_params, transform_points
from pixarmesh.infer.prediction import PREDICTION_FILE, PredictionError, read_prediction

__all__ = ["PredictedObject", "PredictedImage", "PredictionSet", "read_predictions"]

@dataclass
class PredictedObject:
    index: int
    inst_id: int | None  # the GT instance this object stands for, None when unmatched
    class_id: int
    class_name: str
    ok: bool
    error: str | None
    corners: np.ndarray | None  # (8, 3) normalized scene frame
    transform: np.ndarray | None  # (4, 4) canonical -> normalized scene frame
    vertices: np.ndarray | None  # (V, 3) canonical mesh
    faces: np.ndarray | None  # (F, 3)


@dataclass
class PredictedImage:
    uid: str
    method: str
    inputs: dict
    seconds: float
    normalization: SceneTransform
    objects: list[PredictedObject] = field(default_factory=list)
    grow_boxes: float | None = None  # quantile the boxes were grown to the observed points with (None: as decoded)

    def placed(self, obj: PredictedObject) -> np.ndarray:
        """(V, 3) the object's canonical vertices placed in the gravity frame (metres)."""
        return self.normalization.inverse_points(transform_points(obj.transform, obj.vertices))

    def box_gravity(self, obj: PredictedObject) -> np.ndarray | None:
        """(8, 3) the object's predicted box in the gravity frame (metres), None without a pose.

        An ok object's box is its mesh's AABB placed by its transform (the box it sits in); an object
        whose mesh failed but whose pose parsed gets the gravity-aligned box fit of its decoded corners.
        """
        if obj.ok:
            box = transform_points(obj.transform, aabb_corners(obj.vertices.min(axis=0), obj.vertices.max(axis=0)))
        elif obj.corners is not None:
            box = box_corners(*box_params(obj.corners))
        else:
            return None
        return self.normalization.inverse_points(box)


@dataclass
class PredictionSet:
    root: Path
    images: dict[str, PredictedImage]
    unreadable: dict[str, str]  # uid -> why its prediction could not be read

    @property
    def method(self) -> str:
        methods = sorted({p.method for p in self.images.values()})
        return methods[0] if len(methods) == 1 else "+".join(methods) or "unknown"

    @property
    def inputs(self) -> dict:
        for p in self.images.values():
            return dict(p.inputs)
        return {}

    @property
    def grow_boxes(self) -> float | None:
        for p in self.images.values():
            return p.grow_boxes
        return None


def _load_image(folder: Path) -> PredictedImage:
    """One image's prediction (checked by the format's own reader) with its canonical meshes loaded."""
    p = read_prediction(folder)
    n = p.normalization
    objects = []
    for o in p.objects:
        ok, error, v, f = o.status == "ok", o.error, None, None
        if ok:
            try:
                v, f = read_ply(folder / o.mesh)
            except DataError as e:  # an unreadable or empty mesh fails this object, not the image
                ok, error = False, str(e)
            if ok and not np.isfinite(v).all():
                ok, error, v, f = False, "mesh has non-finite vertex coordinates", None, None
            if ok and not has_area(v, f):
                ok, error, v, f = False, "mesh has no area (all faces degenerate)", None, None
        objects.append(PredictedObject(
            index=o.index, inst_id=o.inst_id, class_id=o.class_id, class_name=o.class_name, ok=ok, error=error,
            corners=None if o.corners is None else np.asarray(o.corners, np.float64),
            transform=None if o.transform is None else np.asarray(o.transform, np.float64), vertices=v, faces=f))
    return PredictedImage(uid=p.uid, method=p.method, inputs=dict(p.inputs), seconds=p.seconds,
                          normalization=SceneTransform(np.asarray(n["centre"], np.float64), n["scale"], n["yaw"]),
                          objects=objects, grow_boxes=p.grow_boxes)


def read_predictions(root: str | Path) -> PredictionSet:
    """Every complete image prediction under `root`; unreadable ones are listed, not fatal."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: prediction folder not found")
    images, unreadable = {}, {}
    for path in sorted(root.glob(f"*/{PREDICTION_FILE}")):
        try:
            pred = _load_image(path.parent)
            images[pred.uid] = pred
        except PredictionError as e:
            unreadable[path.parent.name] = str(e)
    return PredictionSet(root=root, images=images, unreadable=unreadable)
