"""Score a prediction folder against the ground truth of a packed dataset (the reference protocol).

Per image of the object subset (`meta/test_obj.jsonl`; without that file every image of the split,
with a warning, and the result records which): every GT object whose panoptic mask has at least
`min_mask_area` pixels (the reference script's rule; the others are counted as skipped) is scored
at the object level against the prediction standing for it (same `inst_id`); a GT object without an
ok prediction is a failure, scored as a collapsed prediction (see `protocol.py`). Coverage counts
every visible GT object of every evaluated image. An image whose GT the reader rejects (a `DataError`,
e.g. duplicate instance ids) is not scored; it is listed with its reason and counted in the protocol. Per image of the scene subset (`meta/test_scene.jsonl`,
else every image): the composed scene (every ok prediction, placed in the gravity frame) against the
GT scene (every GT object placed by `wrd2cam_rect @ transform`): CD, CD-S, F-score; layout box IoU
with Hungarian matching of every predicted box (an ok object's placed mesh box, or the box fit of a
parsed pose whose mesh failed) against the GT boxes; faces and vertices per scene; seconds per scene.

`EvalConfig.skip_failed` reproduces the reference's rule of dropping failed objects from the
averages; the result then says so (`protocol.skip_failed`). Whatever the setting, `official_rule`
holds the averages under the reference's rule too (failed objects and failed scenes left out, box
IoU over the scenes kept), from the same rows.

GT source. By default the GT is the packed dataset's (its object meshes, the scene composed of them,
its boxes). With `eval_data` (the released evaluation-data folder, `pixarmesh.data.eval_data`) the
images come from its `test_obj_sub_100.jsonl` / `test_scene.jsonl`, each object is compared with its
undecimated mesh `3D-FUTURE-model-ply/{model_id}.ply`, each scene with the GT points `pcds/{uid}.npz`
as given (in the official scene frame: predictions of ours are moved there), and the layout with
`bboxes/{uid}.npz`. A GT file that is missing or bad leaves its object or scene (or scene box IoU)
unscored, counted per reason in `gt_missing` and named in the protocol line; the run goes on.

Box IoU. With the packed GT and predictions of ours, predicted boxes are the placed boxes in the
gravity frame (metres), compared as they are ("metric"). With the evaluation data or predictions in
the official layout (`pixarmesh.eval.official`, whose scenes have no metric frame) it is the official
rule ("aligned"): each predicted mesh's axis-aligned box after the scene's alignment transform
(pre-alignment and 7-DoF fit), against the GT boxes.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections import Counter, OrderedDict
from pathlib import Path

import numpy as np

from pixarmesh.data.eval_data import (
    OBJECT_SUBSET,
    OFFICIAL_FROM_GRAVITY,
    SCENE_SUBSET,
    EvalData,
    MissingFileError,
)
from pixarmesh.data.front3d import DataError, PackedReader
from pixarmesh.data.schema import is_object_class
from pixarmesh.eval.layout import scene_layout_iou
from pixarmesh.eval.official import OfficialImage, OfficialSet
from pixarmesh.eval.predictions import PredictedImage, PredictionSet, read_predictions
from pixarmesh.eval.protocol import object_metrics, scene_metrics
from pixarmesh.geometry.boxes import aabb_corners, transform_points
from pixarmesh.infer.prediction import PREDICTION_FILE, PredictionError
from pixarmesh.schema import EvalConfig

__all__ = ["evaluate_predictions", "GTObject"]

Mesh = tuple[np.ndarray, np.ndarray]
MESH_CACHE_BYTES = 256 * 2**20  # undecimated GT meshes kept between the objects that share a model


@dataclasses.dataclass
class GTObject:
    inst_id: int
    class_id: int
    local: tuple[np.ndarray, np.ndarray]  # (vertices (V, 3), faces (F, 3)) in the object's local frame
    to_gravity: np.ndarray  # (4, 4) local -> gravity frame
    bounds: np.ndarray  # (2, 3) local AABB
    mask_area: int  # pixels of its panoptic mask (not eroded)
    position: int = 0  # index in the packed row's object lists (the official layout's object number)
    model_id: str = ""

    def placed(self) -> tuple[np.ndarray, np.ndarray]:
        return transform_points(self.to_gravity, self.local[0]), self.local[1]

    def corners(self) -> np.ndarray:
        return transform_points(self.to_gravity, aabb_corners(*self.bounds))


def _gt_objects(reader: PackedReader, split: str, uid: str) -> list[GTObject]:
    rec = reader.record(split, reader.index_of(split, uid), with_meshes=True)
    out = []
    for k, o in enumerate(rec.objects):
        cls = rec.object_class(o.inst_id)
        if not is_object_class(cls):
            continue
        out.append(GTObject(o.inst_id, int(cls), (o.vertices, o.faces), rec.wrd2cam_rect @ o.transform, o.bounds,
                            int(rec.object_mask(o.inst_id).sum()), k, o.model_id))
    return out


# --- GT sources -----------------------------------------------------------------------------------
class _PackedGT:
    """The packed dataset's GT: its meshes, the scene composed of them, its boxes (gravity frame, metres)."""

    frame = "gravity"
    name = "packed"

    def __init__(self, reader: PackedReader):
        self.reader = reader

    def subset(self, split: str, name: str) -> tuple[list[str], str | None]:
        path = self.reader.subset_path(f"{split}_{name}")
        if not path.is_file():
            return _whole_split(self.reader, split, path)
        return self.reader.subset_uids(split, f"{split}_{name}"), f"meta/{path.name}"

    def object_mesh(self, g: GTObject) -> Mesh:
        return g.local

    def scene(self, uid: str, gt: list[GTObject]) -> list[Mesh]:
        return [g.placed() for g in gt]

    def boxes(self, uid: str, gt: list[GTObject]) -> np.ndarray:
        return np.stack([g.corners() for g in gt])


class _EvalDataGT:
    """The released evaluation data: undecimated meshes by model_id, scene points and boxes by uid."""

    frame = "official"

    def __init__(self, reader: PackedReader, eval_data: EvalData):
        self.reader, self.data = reader, eval_data
        self.name = str(eval_data.root)
        self._meshes: OrderedDict[str, Mesh] = OrderedDict()  # least recently used first
        self._cached_bytes = 0

    def subset(self, split: str, name: str) -> tuple[list[str], str | None]:
        path = self.data.subset_path(OBJECT_SUBSET if name == "obj" else SCENE_SUBSET)
        if not path.is_file():
            return _whole_split(self.reader, split, path)
        wanted = [s["image_id"] for s in self.data.subset(path.stem)]
        have = set(self.reader.object_table(split)["uid"])
        missing = [u for u in wanted if u not in have]
        if missing:
            raise DataError(f"{path}: {len(missing)} image(s) not in split {split!r} of the packed dataset, "
                            f"e.g. {missing[0]!r}")
        return wanted, f"{path.name} (eval data)"

    def object_mesh(self, g: GTObject) -> Mesh:
        """The undecimated mesh of `g.model_id`, from a cache of the most recently used ones (at most
        `MESH_CACHE_BYTES`; a mesh larger than that is read each time it is asked for)."""
        mesh = self._meshes.get(g.model_id)
        if mesh is not None:
            self._meshes.move_to_end(g.model_id)
            return mesh
        mesh = self.data.gt_mesh(g.model_id)
        size = mesh[0].nbytes + mesh[1].nbytes
        if size <= MESH_CACHE_BYTES:
            self._meshes[g.model_id] = mesh
            self._cached_bytes += size
            while self._cached_bytes > MESH_CACHE_BYTES:
                _, (v, f) = self._meshes.popitem(last=False)
                self._cached_bytes -= v.nbytes + f.nbytes
        return mesh

    def scene(self, uid: str, gt: list[GTObject]) -> np.ndarray:
        return self.data.scene_points(uid)

    def boxes(self, uid: str, gt: list[GTObject]) -> np.ndarray:
        return self.data.scene_boxes(uid)


def _whole_split(reader: PackedReader, split: str, path: Path) -> tuple[list[str], None]:
    uids = list(reader.object_table(split)["uid"])  # an unknown split is an error before any warning
    warnings.warn(f"{path}: evaluation subset file not found: evaluating every image of split {split!r} instead",
                  stacklevel=4)
    return uids, None


def _gt_problem(kind: str, e: DataError) -> str:
    """The reason key of a GT file that could not be used, e.g. "GT object mesh missing"."""
    return f"{kind} {'missing' if isinstance(e, MissingFileError) else 'unreadable'}"


# --- one image's prediction, in either layout -----------------------------------------------------
@dataclasses.dataclass
class _View:
    objects: dict[int, Mesh]  # GT inst_id -> ok canonical mesh
    failures: Counter  # reason -> failed objects
    scene: list[Mesh]  # ok meshes placed in `frame`
    frame: str  # "gravity" (metres) or "official"
    boxes: np.ndarray | None  # (P, 8, 3) gravity-frame predicted boxes; None: the layout has none
    seconds: float | None


def _view_ours(pred: PredictedImage) -> _View:
    objects, failures = {}, Counter()
    for o in pred.objects:
        if not o.ok:
            failures[o.error] += 1
        elif o.inst_id is not None and o.inst_id not in objects:
            objects[o.inst_id] = (o.vertices, o.faces)
    boxes = [b for b in (pred.box_gravity(o) for o in pred.objects) if b is not None]
    return _View(objects, failures, [(pred.placed(o), o.faces) for o in pred.objects if o.ok], "gravity",
                 np.stack(boxes) if boxes else np.zeros((0, 8, 3)), pred.seconds)


def _view_official(pred: OfficialImage, gt: list[GTObject]) -> _View:
    objects, failures = {}, Counter()
    for g in gt:
        mesh = pred.objects.get(g.position)
        if isinstance(mesh, str):
            failures["object file unreadable"] += 1
        elif mesh is None:
            failures["no object file"] += 1
        else:
            objects[g.inst_id] = mesh
    return _View(objects, failures, pred.scene or [], "official", None, None)


def _view(preds, uid: str, gt: list[GTObject]) -> tuple[_View | None, str | None]:
    """(the image's view, None) or (None, why there is none)."""
    pred = preds.images.get(uid)
    if pred is None:
        return None, "prediction unreadable" if uid in preds.unreadable else "image not predicted"
    return (_view_official(pred, gt) if isinstance(pred, OfficialImage) else _view_ours(pred)), None


# --- scoring --------------------------------------------------------------------------------------
def _to_frame(meshes: list[Mesh], have: str, want: str) -> list[Mesh]:
    if have == want:
        return meshes
    return [(transform_points(OFFICIAL_FROM_GRAVITY, v), f) for v, f in meshes]  # the flip is its own inverse


def _score_scene(view: _View | None, uid: str, n: int, gt: list[GTObject], source, aligned: bool, cfg: EvalConfig,
                 device, gt_missing: Counter) -> dict | None:
    """The scene row of one image (None: its GT scene is missing or bad, counted in `gt_missing`)."""
    try:
        gt_scene = source.scene(uid, gt)
    except DataError as e:
        gt_missing[_gt_problem("GT scene points", e)] += 1
        return None
    placed = _to_frame(view.scene, view.frame, source.frame) if view else []
    row = scene_metrics(placed, gt_scene, cfg, seed=n, device=device)
    alignment = np.asarray(row.pop("alignment")) if "alignment" in row else None
    try:
        gt_boxes = source.boxes(uid, gt)
    except DataError as e:
        gt_missing[_gt_problem("GT boxes", e)] += 1
        gt_boxes = None
    if gt_boxes is None:
        row["box_iou"] = None
    elif aligned:
        pred_boxes = [aabb_corners(*_bounds(transform_points(alignment, v))) for v, _ in placed] if alignment is not None else []
        row["box_iou"] = scene_layout_iou(np.stack(pred_boxes) if pred_boxes else np.zeros((0, 8, 3)), gt_boxes)
    else:
        row["box_iou"] = scene_layout_iou(view.boxes if view else np.zeros((0, 8, 3)), gt_boxes)
    row["faces"] = int(sum(len(f) for _, f in placed))
    row["vertices"] = int(sum(len(v) for v, _ in placed))
    row["seconds"] = view.seconds if view else None
    return {"uid": uid, **row}


def _bounds(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return v.min(axis=0), v.max(axis=0)


def _mean(rows: list[dict], key: str) -> float | None:
    """Mean of `key` over the rows that have it (None: not applicable, e.g. the seconds of a missing image).

    A non-finite value is a bug in the scoring, never a value to leave out quietly: it raises.
    """
    present = [r for r in rows if r.get(key) is not None]
    bad = [r.get("uid") for r in present if not np.isfinite(r[key])]
    if bad:
        raise ValueError(f"non-finite {key!r} in {len(bad)} row(s), e.g. image {bad[0]!r}")
    return float(np.mean([r[key] for r in present])) if present else None


def _load(predictions) -> PredictionSet | OfficialSet:
    return predictions if isinstance(predictions, (PredictionSet, OfficialSet)) else read_predictions(predictions)


def evaluate_predictions(predictions: str | Path | PredictionSet | OfficialSet, data_root: str | Path, cfg: EvalConfig,
                         split: str = "test", device=None, progress: bool = False,
                         eval_data: str | Path | EvalData | None = None,
                         levels: tuple[str, ...] = ("object", "scene")) -> dict:
    """Metrics of one prediction folder (see the module docstring); plain JSON-ready dict.

    `predictions`: a folder of ours, or an `OfficialSet` (`pixarmesh.eval.official.read_official`).
    `levels`: the levels scored (a run made for one level, e.g. with the GT layout, scores only that).
    """
    preds = _load(predictions)
    if isinstance(preds, PredictionSet) and not preds.images and not preds.unreadable:
        raise PredictionError(f"{preds.root}: no {PREDICTION_FILE} in any subfolder, so nothing to score "
                              f"(pass the --out folder of `pixarmesh infer` or `pixarmesh baseline`)")
    reader = PackedReader(data_root)
    if eval_data is not None:
        source = _EvalDataGT(reader, eval_data if isinstance(eval_data, EvalData) else EvalData(eval_data))
    else:
        source = _PackedGT(reader)
    aligned = eval_data is not None or isinstance(preds, OfficialSet)
    obj_uids, obj_subset = source.subset(split, "obj") if "object" in levels else ([], "object level not scored")
    scene_uids, scene_subset = source.subset(split, "scene") if "scene" in levels else ([], "scene level not scored")
    t0 = time.perf_counter()
    object_rows, scene_rows, failures, gt_missing = [], [], Counter(), Counter()
    small_masks = gt_total = gt_covered = 0
    uids = list(dict.fromkeys(obj_uids + scene_uids))
    bar = None
    if progress:
        from pixarmesh.progress import progress_bar

        bar = progress_bar(len(uids), f"eval {preds.root.name}", "image")
    gt_unreadable: dict[str, str] = {}  # uid -> why the reader rejects the image's GT (not scored)
    for n, uid in enumerate(uids):
        if bar is not None:
            bar.update(1)
        try:
            gt = _gt_objects(reader, split, uid)
        except DataError as e:
            gt_unreadable[uid] = str(e)
            continue
        view, why = _view(preds, uid, gt)
        gt_total += len(gt)
        gt_covered += sum(g.inst_id in view.objects for g in gt) if view else 0
        failures.update(view.failures if view else {why: len(gt)})
        if uid in obj_uids:
            for k, g in enumerate(gt):
                if g.mask_area < cfg.min_mask_area:
                    small_masks += 1
                    continue
                try:
                    gt_mesh = source.object_mesh(g)
                except DataError as e:
                    gt_missing[_gt_problem("GT object mesh", e)] += 1
                    continue
                p = view.objects.get(g.inst_id) if view else None
                row = object_metrics(p, gt_mesh, cfg, seed=1000 * n + k, device=device)
                object_rows.append({"uid": uid, "inst_id": g.inst_id, "class_id": g.class_id, **row})
        if uid in scene_uids and gt:
            row = _score_scene(view, uid, n, gt, source, aligned, cfg, device, gt_missing)
            if row is not None:
                scene_rows.append(row)
    if bar is not None:
        bar.close()
    protocol = {**dataclasses.asdict(cfg), "split": split, "object_subset": obj_subset, "scene_subset": scene_subset,
                "gt_unreadable_images": len(gt_unreadable), "pred_unreadable_images": len(preds.unreadable),
                "object_images": len(obj_uids),
                "scene_images": len(scene_uids), "gt_source": source.name, "gt_missing": dict(gt_missing),
                "box_iou": "aligned" if aligned else "metric", "pred_layout": getattr(preds, "layout", "ours"),
                "levels": [lv for lv in ("object", "scene") if lv in levels]}
    return _result(preds, object_rows, scene_rows, cfg, failures, small_masks, gt_total, gt_covered, gt_unreadable,
                   protocol, time.perf_counter() - t0)


def _result(preds, object_rows, scene_rows, cfg, failures, small_masks, gt_total, gt_covered, gt_unreadable,
            protocol, seconds) -> dict:
    scored_objects = [r for r in object_rows if not (cfg.skip_failed and r["failed"])]
    scored_scenes = [r for r in scene_rows if not (cfg.skip_failed and r["failed"])]
    kept_objects = [r for r in object_rows if not r["failed"]]
    kept_scenes = [r for r in scene_rows if not r["failed"]]
    return {
        "method": preds.method,
        "inputs": preds.inputs,
        "grow_boxes": preds.grow_boxes,
        "predictions": str(preds.root),
        "object": {"cd": _mean(scored_objects, "cd"), "f_score": _mean(scored_objects, "f_score"),
                   "f_score_loose": _mean(scored_objects, "f_score_loose"), "count": len(scored_objects),
                   "failed": sum(r["failed"] for r in object_rows), "small_masks_skipped": small_masks},
        "scene": {"cd": _mean(scored_scenes, "cd"), "cd_s": _mean(scored_scenes, "cd_s"),
                  "f_score": _mean(scored_scenes, "f_score"), "f_score_loose": _mean(scored_scenes, "f_score_loose"),
                  "count": len(scored_scenes), "failed": sum(r["failed"] for r in scene_rows)},
        "layout": {"box_iou": _mean(scene_rows, "box_iou")},
        "official_rule": {  # the official scripts' averages: failed objects and scenes left out, whatever skip_failed
            "object": {"cd": _mean(kept_objects, "cd"), "f_score": _mean(kept_objects, "f_score"),
                       "count": len(kept_objects)},
            "scene": {"cd": _mean(kept_scenes, "cd"), "cd_s": _mean(kept_scenes, "cd_s"),
                      "f_score": _mean(kept_scenes, "f_score"), "count": len(kept_scenes)},
            "layout": {"box_iou": _mean(kept_scenes, "box_iou")}},
        "coverage": gt_covered / gt_total if gt_total else None,
        "objects_expected": gt_total,
        "objects_predicted": gt_covered,
        "failures": dict(failures),
        "unreadable_images": preds.unreadable,
        "unreadable_gt_images": gt_unreadable,
        "faces_per_scene": _mean(scene_rows, "faces"),
        "vertices_per_scene": _mean(scene_rows, "vertices"),
        "seconds_per_scene": _mean(scene_rows, "seconds"),
        "protocol": protocol,
        "eval_seconds": seconds,
        "per_object": object_rows,
        "per_scene": scene_rows,
    }
