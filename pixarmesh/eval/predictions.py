"""Reading a prediction folder (what `pixarmesh infer` and `pixarmesh baseline` write).

Layout: `DIR/{uid}/prediction.json` per image (written last, so its presence marks a complete image)
with its objects' canonical meshes under `DIR/{uid}/objects/`. The JSON holds the inputs used, the
method, the wall time, the scene normalization (normalized = (R_y(yaw) p - centre) * scale, p in the
gravity frame, metres) and per object: index, the GT `inst_id` it stands for (or null), class,
status ("ok" / "failed") with the error, the 8 box corners and the canonical -> normalized transform.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pixarmesh.data.augment import SceneTransform
from pixarmesh.data.front3d import DataError, read_ply
from pixarmesh.geometry.boxes import transform_points

__all__ = ["PredictedObject", "ImagePrediction", "PredictionSet", "read_predictions", "PREDICTION_FILE"]

PREDICTION_FILE = "prediction.json"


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
class ImagePrediction:
    uid: str
    method: str
    inputs: dict
    seconds: float
    normalization: SceneTransform
    objects: list[PredictedObject] = field(default_factory=list)

    def placed(self, obj: PredictedObject) -> np.ndarray:
        """(V, 3) the object's canonical vertices placed in the gravity frame (metres)."""
        return self.normalization.inverse_points(transform_points(obj.transform, obj.vertices))

    def corners_gravity(self, obj: PredictedObject) -> np.ndarray:
        """(8, 3) the object's box corners in the gravity frame (metres)."""
        return self.normalization.inverse_points(obj.corners)


@dataclass
class PredictionSet:
    root: Path
    images: dict[str, ImagePrediction]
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


def _matrix(value, shape, what: str, where: str) -> np.ndarray | None:
    if value is None:
        return None
    a = np.asarray(value, dtype=np.float64)
    if a.shape != shape or not np.isfinite(a).all():
        raise ValueError(f"{where}: {what} must be a finite {shape} array, got shape {a.shape}")
    return a


def _read_image(folder: Path) -> ImagePrediction:
    path = folder / PREDICTION_FILE
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: cannot read ({e})") from None
    try:
        norm = data["normalization"]
        st = SceneTransform(np.asarray(norm["centre"], np.float64), float(norm["scale"]), float(norm.get("yaw", 0.0)))
        objects = []
        for o in data["objects"]:
            where = f"{path} object {o.get('index')}"
            ok = o["status"] == "ok"
            corners = _matrix(o.get("corners"), (8, 3), "corners", where)
            transform = _matrix(o.get("transform"), (4, 4), "transform", where)
            v = f = None
            error = o.get("error")
            if ok:
                if o.get("mesh") is None or corners is None or transform is None:
                    raise ValueError(f"{where}: status ok needs mesh, corners and transform")
                try:
                    v, f = read_ply(folder / o["mesh"])
                except DataError as e:  # a missing or empty mesh fails this object, not the image
                    ok, error, v, f = False, str(e), None, None
            elif not error:
                error = "failed (no reason given)"
            objects.append(PredictedObject(
                index=int(o["index"]), inst_id=None if o.get("inst_id") is None else int(o["inst_id"]),
                class_id=int(o["class_id"]), class_name=str(o.get("class_name", "")), ok=ok, error=error,
                corners=corners, transform=transform, vertices=v, faces=f))
        return ImagePrediction(uid=str(data["uid"]), method=str(data.get("method", "unknown")),
                               inputs=dict(data.get("inputs", {})), seconds=float(data.get("seconds", float("nan"))),
                               normalization=st, objects=objects)
    except (KeyError, TypeError) as e:
        raise ValueError(f"{path}: malformed prediction ({type(e).__name__}: {e})") from None


def read_predictions(root: str | Path) -> PredictionSet:
    """Every complete image prediction under `root`; unreadable ones are listed, not fatal."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: prediction folder not found")
    images, unreadable = {}, {}
    for path in sorted(root.glob(f"*/{PREDICTION_FILE}")):
        try:
            pred = _read_image(path.parent)
            images[pred.uid] = pred
        except ValueError as e:
            unreadable[path.parent.name] = str(e)
    return PredictionSet(root=root, images=images, unreadable=unreadable)
