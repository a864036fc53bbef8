"""Reader for the released evaluation-data folder (`--eval-data DIR`), the official protocol's GT and inputs.

The folder, as it unpacks (uid = the packed row's `uid`, model_id = an object's `model_ids` entry):

    DIR/3D-FUTURE-model-ply/{model_id}.ply            undecimated GT object mesh, the model's own frame
    DIR/ar-eval-gt-undecimated/pcds/{uid}.npz         key `pcds` (N, 3): GT scene points, official scene frame
    DIR/ar-eval-gt-undecimated/bboxes/{uid}.npz       key `bboxes` (M, 8, 3): GT boxes, same frame
    DIR/depth_pro_aligned_npy/{uid}.npy               (H, W) Depth Pro depth in metres, aligned to the GT depth
    DIR/grounded_sam/{uid}/masks.npz                  key `masks` (K, H, W) bool (or (K, 1, H, W))
    DIR/grounded_sam/{uid}/mask_annotations.json      list of K entries, one per mask, each with `class_name`
    DIR/test_obj_sub_100.jsonl, DIR/test_scene.jsonl  `{"image_id", "width", "height"}` per line

Units and frames, as the official scripts use each file:

- object meshes: compared after each cloud is normalized on its own (AABB centre, longest side) and a
  7-DoF alignment, so their frame and units do not matter beyond the rotation the alignment can find
  (random initial yaw about Y: Y must point up, as in 3D-FUTURE's models and our canonical meshes);
- scene points and boxes: the composed prediction is pre-aligned to them (scale about the origin,
  centroids) and then 7-DoF aligned, whose initial rotations are yaws about Y. The official scene GLB
  is the normalized gravity frame with x and y negated (`compose_scene.py`'s `diag(-1, -1, 1)`), so
  the GT points must share that orientation: `OFFICIAL_FROM_GRAVITY @ p` for a point p of our gravity
  frame (Y up), i.e. a gravity-rectified OpenCV camera frame (x right, y down, z forward). Units: the
  Chamfer distances and the F-score thresholds are in the GT points' units, taken as metres (the
  points are the scene's surface; nothing in the scripts rescales them);
- boxes: the scripts compare them with the axis-aligned boxes of the aligned predicted meshes; they
  do not show whether the released boxes are oriented (placed local AABBs, as the training targets
  are) or axis-aligned in that frame, and this reader takes them as given;
- aligned depth: read with `np.load` and used as the metric depth in metres at the image's size,
  pixels <= 1e-6 invalid; "aligned" means a scale and shift fitted to the GT depth (the official
  `align_depth`: RANSAC linear regression on the valid GT pixels), so it carries GT information;
- masks: mask k is the k-th annotation; entries with `class_name` "lamp" are skipped (the official
  inference does), the others keep their index, so a prediction for mask k is object k.

Every problem with a file raises `DataError` naming the file and what is wrong; a file that is not
there raises `MissingFileError` (a `DataError`), so runs can count missing files apart from bad ones.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pixarmesh.data.front3d import (
    DataError,
    PackedReader,
    PredMasks,
    annotation_class,
    load_mask_stack,
    read_ply,
    read_subset_file,
)
from pixarmesh.geometry.camera import FLIP

__all__ = ["EvalData", "EvalDataReader", "MissingFileError", "OFFICIAL_FROM_GRAVITY", "OBJECT_SUBSET", "SCENE_SUBSET",
           "SKIPPED_CLASS", "MESH_DIR", "POINTS_DIR", "BOXES_DIR", "DEPTH_DIR", "MASKS_DIR", "MASK_ANNOTATIONS_FILE"]

MESH_DIR = "3D-FUTURE-model-ply"
POINTS_DIR = "ar-eval-gt-undecimated/pcds"
BOXES_DIR = "ar-eval-gt-undecimated/bboxes"
DEPTH_DIR = "depth_pro_aligned_npy"
MASKS_DIR = "grounded_sam"
MASK_ANNOTATIONS_FILE = "mask_annotations.json"
OBJECT_SUBSET, SCENE_SUBSET = "test_obj_sub_100", "test_scene"
SKIPPED_CLASS = "lamp"  # the official inference makes no object of a lamp mask
VALID_DEPTH = 1e-6  # metres; the official inference treats depth at or below this as invalid

# official scene frame <- our gravity frame (Y up): x and y negated; its own inverse
OFFICIAL_FROM_GRAVITY = np.diag([*np.diag(FLIP), 1.0])


class MissingFileError(DataError):
    """A file the evaluation-data folder should hold is not there; `what` names the kind (e.g. "aligned depth")."""

    def __init__(self, path: Path, what: str):
        super().__init__(f"{path}: {what} not found")
        self.what = what


def _require(path: Path, what: str) -> Path:
    if not path.is_file():
        raise MissingFileError(path, what)
    return path


def _npz_array(path: Path, key: str, what: str) -> np.ndarray:
    try:
        with np.load(_require(path, what)) as z:
            if key not in z.files:
                raise DataError(f"{path}: no key {key!r} (has {', '.join(z.files) or 'none'})")
            a = np.asarray(z[key])
    except DataError:
        raise
    except Exception as e:  # a truncated or non-npz file
        raise DataError(f"{path}: cannot read {what} ({e})") from e
    if not np.issubdtype(a.dtype, np.number):
        raise DataError(f"{path}: {key!r} is {a.dtype}, expected numbers")
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        raise DataError(f"{path}: {key!r} contains NaN or infinite values")
    return a


class EvalData:
    """The evaluation-data folder `root` (see the module docstring)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        if not self.root.is_dir():
            raise DataError(f"{self.root}: evaluation-data folder not found")

    def mesh_path(self, model_id: str) -> Path:
        return self.root / MESH_DIR / f"{model_id}.ply"

    def gt_mesh(self, model_id: str) -> tuple[np.ndarray, np.ndarray]:
        """(vertices (V, 3), faces (F, 3)) of the undecimated GT mesh of `model_id`."""
        return read_ply(_require(self.mesh_path(model_id), "GT object mesh"))

    def scene_points(self, uid: str) -> np.ndarray:
        """(N, 3) float64 GT scene points of image `uid` (official scene frame)."""
        path = self.root / POINTS_DIR / f"{uid}.npz"
        a = _npz_array(path, "pcds", "GT scene points")
        if a.ndim != 2 or a.shape[1] != 3 or len(a) == 0:
            raise DataError(f"{path}: 'pcds' has shape {a.shape}, expected (N, 3) with N >= 1")
        return a

    def scene_boxes(self, uid: str) -> np.ndarray:
        """(M, 8, 3) float64 GT boxes of image `uid` (official scene frame, our corner order)."""
        path = self.root / BOXES_DIR / f"{uid}.npz"
        a = _npz_array(path, "bboxes", "GT boxes")
        if a.ndim != 3 or a.shape[1:] != (8, 3) or len(a) == 0:
            raise DataError(f"{path}: 'bboxes' has shape {a.shape}, expected (M, 8, 3) with M >= 1")
        return a

    def aligned_depth(self, uid: str, size: tuple[int, int] | None = None) -> np.ndarray:
        """(H, W) float32 metres, NaN where the file has <= 1e-6 (invalid); another size than `size` is an error."""
        path = _require(self.root / DEPTH_DIR / f"{uid}.npy", "aligned depth")
        try:
            d = np.load(path, allow_pickle=False)
        except Exception as e:
            raise DataError(f"{path}: cannot read the aligned depth ({e})") from e
        if d.ndim != 2 or not np.issubdtype(d.dtype, np.number):
            raise DataError(f"{path}: aligned depth must be an (H, W) array of numbers, got {d.shape} {d.dtype}")
        if size is not None and tuple(d.shape) != tuple(size):
            raise DataError(f"{path}: the aligned depth is {d.shape[0]}x{d.shape[1]} (H x W) but the image is "
                            f"{size[0]}x{size[1]}")
        d = d.astype(np.float32)
        return np.where(np.isfinite(d) & (d > VALID_DEPTH), d, np.float32(np.nan))

    def masks(self, uid: str, size: tuple[int, int] | None = None) -> PredMasks:
        """Grounded-SAM masks of `uid` with their classes; lamp masks left out (`objects` keep mask indices)."""
        folder = self.root / MASKS_DIR / uid
        masks = load_mask_stack(_require(folder / "masks.npz", "Grounded-SAM masks"), size)
        apath = _require(folder / MASK_ANNOTATIONS_FILE, "Grounded-SAM mask annotations")
        try:
            ann = json.loads(apath.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise DataError(f"{apath}: bad annotations ({e})") from e
        if not isinstance(ann, list) or not all(isinstance(a, dict) for a in ann):
            raise DataError(f"{apath}: expected a list of objects, one per mask")
        if len(ann) != len(masks):
            raise DataError(f"{apath}: {len(ann)} annotations for {len(masks)} masks in {folder / 'masks.npz'}")
        objects = []
        for k, a in enumerate(ann):
            name = a.get("class_name")
            if not isinstance(name, str):
                raise DataError(f"{apath}: annotation {k} has no class_name")
            if name.strip().lower() == SKIPPED_CLASS:
                continue
            cid, suffix = annotation_class({"index": k, "label": name}, str(apath))
            score = a.get("score", a.get("confidence", suffix))
            try:
                score = 1.0 if score is None else float(score)
            except (TypeError, ValueError) as e:
                raise DataError(f"{apath}: annotation {k} has a bad score ({e})") from e
            objects.append({"index": k, "label": name, "class_id": cid, "score": score})
        return PredMasks(masks, objects)

    def subset(self, name: str) -> list[dict]:
        """Lines of `DIR/{name}.jsonl` (`OBJECT_SUBSET`, `SCENE_SUBSET`)."""
        return read_subset_file(self.subset_path(name))

    def subset_path(self, name: str) -> Path:
        return self.root / f"{name}.jsonl"


class EvalDataReader(PackedReader):
    """The packed dataset with its predicted inputs taken from an evaluation-data folder.

    `pred_depth` gives the aligned Depth Pro depth and `pred_masks` the Grounded-SAM masks (lamps
    skipped) of `eval_data`; everything else comes from the packed dataset under `root`.
    """

    def __init__(self, root: str | Path, eval_data: str | Path | EvalData):
        super().__init__(root)
        self.eval_data = eval_data if isinstance(eval_data, EvalData) else EvalData(eval_data)

    def pred_depth(self, uid: str, size: tuple[int, int] | None = None) -> np.ndarray:
        return self.eval_data.aligned_depth(uid, size)

    def pred_masks(self, uid: str, size: tuple[int, int] | None = None) -> PredMasks:
        return self.eval_data.masks(uid, size)
