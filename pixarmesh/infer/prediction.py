"""The prediction format one image's reconstruction is stored in (`DIR/{uid}/prediction.json`), and its reader.

    {"uid", "split", "inputs": {"depth", "masks", "layout"[, "source": "eval-data", "eval_data": DIR]},
     "method": "pixarmesh" | "baseline" | "baseline_no_classes",
     "checkpoint", "seconds", "normalization": {"centre": [3], "scale", "yaw"},
     "grow_boxes": null | quantile (decoded boxes grown to the observed points; absent = null),
     "settings": null | {...} (what else made it: the model's weights SHA-256, sampling and face-count
                 options; the baseline's fitting options; absent in older files = null),
     "objects": [{"index", "inst_id", "class_id", "class_name", "status": "ok" | "failed", "error",
                  "corners": 8 x [x, y, z] | null (normalized frame),
                  "transform": 4 x 4 | null (canonical mesh -> normalized frame),
                  "mesh": "objects/{index:03d}_{class_name}.ply" | null (canonical frame, relative to DIR/{uid}),
                  "faces", "vertices", "tokens"}]}

normalized = (R_y(yaw) p_gravity - centre) * scale. The file is written last and atomically, so its
presence marks a finished image. `read_prediction` checks every field and raises `PredictionError`
naming the file and the problem.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from pixarmesh.data.schema import CLASS_NAMES
from pixarmesh.io import atomic_write_text

__all__ = ["ObjectPrediction", "ImagePrediction", "PredictionError", "read_prediction", "write_prediction",
           "class_name", "mesh_relpath", "PREDICTION_FILE", "METHODS"]

PREDICTION_FILE = "prediction.json"
METHODS = ("pixarmesh", "baseline", "baseline_no_classes")


class PredictionError(ValueError):
    """A prediction file is missing or malformed; the message names the file and the problem."""


def class_name(class_id: int) -> str:
    return CLASS_NAMES.get(int(class_id), "unknown")


def mesh_relpath(index: int, class_id: int) -> str:
    return f"objects/{index:03d}_{class_name(class_id)}.ply"


@dataclass
class ObjectPrediction:
    index: int
    inst_id: int | None
    class_id: int
    class_name: str
    status: str  # "ok" | "failed"
    error: str | None
    corners: list | None  # (8, 3) normalized frame
    transform: list | None  # (4, 4) canonical -> normalized
    mesh: str | None
    faces: int = 0
    vertices: int = 0
    tokens: int = 0


@dataclass
class ImagePrediction:
    uid: str
    split: str
    inputs: dict
    method: str
    checkpoint: str
    seconds: float
    normalization: dict
    objects: list[ObjectPrediction] = field(default_factory=list)
    grow_boxes: float | None = None  # the quantile boxes were grown to the observed points with; None: as decoded
    settings: dict | None = None  # the predictor's other settings (weights digest, sampling); None: not recorded

    def to_json(self) -> dict:
        return asdict(self)


def write_prediction(folder: str | Path, pred: ImagePrediction) -> Path:
    path = Path(folder) / PREDICTION_FILE
    atomic_write_text(path, json.dumps(pred.to_json(), indent=1))
    return path


def _matrix(value, shape: tuple, what: str, where: str) -> list | None:
    if value is None:
        return None
    a = np.asarray(value, dtype=np.float64)
    if a.shape != shape or not np.isfinite(a).all():
        raise PredictionError(f"{where}: {what} must be a finite {shape} array, got shape {a.shape}")
    return a.tolist()


def read_prediction(path: str | Path) -> ImagePrediction:
    """Parse and check one prediction.json (a folder holding one is accepted too)."""
    path = Path(path)
    if path.is_dir():
        path = path / PREDICTION_FILE
    if not path.is_file():
        raise PredictionError(f"{path}: prediction file not found")
    try:
        d = json.loads(path.read_text())
        inputs = {k: str(d["inputs"][k]) for k in ("depth", "masks", "layout")}
        inputs.update({k: str(d["inputs"][k]) for k in ("source", "eval_data") if k in d["inputs"]})
        norm = d["normalization"]
        normalization = {"centre": [float(x) for x in norm["centre"]], "scale": float(norm["scale"]),
                         "yaw": float(norm["yaw"])}
        head = dict(uid=str(d["uid"]), split=str(d["split"]), inputs=inputs, method=str(d["method"]),
                    checkpoint=str(d["checkpoint"]), seconds=float(d["seconds"]), normalization=normalization,
                    grow_boxes=None if d.get("grow_boxes") is None else float(d["grow_boxes"]),
                    settings=None if d.get("settings") is None else dict(d["settings"]))
        raw_objects = list(d["objects"])
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise PredictionError(f"{path}: bad prediction ({type(e).__name__}: {e})") from e
    if head["method"] not in METHODS:
        raise PredictionError(f"{path}: method must be one of {METHODS}, got {head['method']!r}")
    if len(normalization["centre"]) != 3 or not normalization["scale"] > 0:
        raise PredictionError(f"{path}: normalization needs a 3-vector centre and a positive scale")
    objects = []
    for n, o in enumerate(raw_objects):
        where = f"{path} object {n}"
        try:
            ob = ObjectPrediction(
                index=int(o["index"]), inst_id=None if o["inst_id"] is None else int(o["inst_id"]),
                class_id=int(o["class_id"]), class_name=str(o["class_name"]), status=str(o["status"]),
                error=None if o["error"] is None else str(o["error"]),
                corners=_matrix(o["corners"], (8, 3), "corners", where),
                transform=_matrix(o["transform"], (4, 4), "transform", where),
                mesh=None if o["mesh"] is None else str(o["mesh"]),
                faces=int(o["faces"]), vertices=int(o["vertices"]), tokens=int(o["tokens"]))
        except (KeyError, TypeError, ValueError) as e:
            if isinstance(e, PredictionError):
                raise
            raise PredictionError(f"{where}: bad object ({type(e).__name__}: {e})") from e
        if ob.status not in ("ok", "failed"):
            raise PredictionError(f"{where}: status must be 'ok' or 'failed', got {ob.status!r}")
        if ob.status == "ok" and (ob.mesh is None or ob.transform is None or ob.corners is None):
            raise PredictionError(f"{where}: an 'ok' object needs corners, transform and mesh")
        if ob.status == "failed" and not ob.error:
            raise PredictionError(f"{where}: a failed object needs its error")
        if ob.mesh is not None and not (path.parent / ob.mesh).is_file():
            raise PredictionError(f"{where}: mesh file {path.parent / ob.mesh} not found")
        objects.append(ob)
    return ImagePrediction(**head, objects=objects)
