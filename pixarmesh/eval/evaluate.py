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
averages; the result then says so (`protocol.skip_failed`).
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from pathlib import Path

import numpy as np

from pixarmesh.data.front3d import DataError, PackedReader
from pixarmesh.data.schema import is_object_class
from pixarmesh.eval.layout import scene_layout_iou
from pixarmesh.eval.predictions import PredictedImage, PredictionSet, read_predictions
from pixarmesh.eval.protocol import object_metrics, scene_metrics
from pixarmesh.geometry.boxes import aabb_corners, transform_points
from pixarmesh.infer.prediction import PREDICTION_FILE, PredictionError
from pixarmesh.schema import EvalConfig

__all__ = ["evaluate_predictions", "GTObject"]


@dataclasses.dataclass
class GTObject:
    inst_id: int
    class_id: int
    local: tuple[np.ndarray, np.ndarray]  # (vertices (V, 3), faces (F, 3)) in the object's local frame
    to_gravity: np.ndarray  # (4, 4) local -> gravity frame
    bounds: np.ndarray  # (2, 3) local AABB
    mask_area: int  # pixels of its panoptic mask (not eroded)

    def placed(self) -> tuple[np.ndarray, np.ndarray]:
        return transform_points(self.to_gravity, self.local[0]), self.local[1]

    def corners(self) -> np.ndarray:
        return transform_points(self.to_gravity, aabb_corners(*self.bounds))


def _gt_objects(reader: PackedReader, split: str, uid: str) -> list[GTObject]:
    rec = reader.record(split, reader.index_of(split, uid), with_meshes=True)
    out = []
    for o in rec.objects:
        cls = rec.object_class(o.inst_id)
        if not is_object_class(cls):
            continue
        out.append(GTObject(o.inst_id, int(cls), (o.vertices, o.faces), rec.wrd2cam_rect @ o.transform, o.bounds,
                            int(rec.object_mask(o.inst_id).sum())))
    return out


def _subset(reader: PackedReader, split: str, name: str) -> tuple[list[str], str | None]:
    """(image uids, the subset file used; None: the file is missing and every image of the split is used)."""
    path = reader.subset_path(name)
    if not path.is_file():
        warnings.warn(f"{path}: evaluation subset file not found: evaluating every image of split {split!r} instead",
                      stacklevel=3)
        return list(reader.object_table(split)["uid"]), None
    return reader.subset_uids(split, name), f"meta/{name}.jsonl"


def _mean(rows: list[dict], key: str) -> float | None:
    """Mean of `key` over the rows that have it (None: not applicable, e.g. the seconds of a missing image).

    A non-finite value is a bug in the scoring, never a value to leave out quietly: it raises.
    """
    present = [r for r in rows if r.get(key) is not None]
    bad = [r.get("uid") for r in present if not np.isfinite(r[key])]
    if bad:
        raise ValueError(f"non-finite {key!r} in {len(bad)} row(s), e.g. image {bad[0]!r}")
    return float(np.mean([r[key] for r in present])) if present else None


def _match(pred: PredictedImage | None) -> dict[int, object]:
    """inst_id -> the first ok predicted object standing for it."""
    out = {}
    for o in (pred.objects if pred else []):
        if o.ok and o.inst_id is not None and o.inst_id not in out:
            out[o.inst_id] = o
    return out


def evaluate_predictions(predictions: str | Path | PredictionSet, data_root: str | Path, cfg: EvalConfig,
                         split: str = "test", device=None, progress: bool = False) -> dict:
    """Metrics of one prediction folder (see the module docstring); plain JSON-ready dict."""
    preds = predictions if isinstance(predictions, PredictionSet) else read_predictions(predictions)
    if not preds.images and not preds.unreadable:
        raise PredictionError(f"{preds.root}: no {PREDICTION_FILE} in any subfolder, so nothing to score "
                              f"(pass the --out folder of `pixarmesh infer` or `pixarmesh baseline`)")
    reader = PackedReader(data_root)
    obj_uids, obj_subset = _subset(reader, split, f"{split}_obj")
    scene_uids, scene_subset = _subset(reader, split, f"{split}_scene")
    t0 = time.perf_counter()
    object_rows, scene_rows, failures = [], [], {}
    small_masks = 0  # GT objects below min_mask_area, not scored at the object level
    gt_total = gt_covered = 0
    uids = list(dict.fromkeys(obj_uids + scene_uids))
    bar = None
    if progress:
        from pixarmesh.progress import progress_bar

        bar = progress_bar(len(uids), f"eval {preds.root.name}", "image")
    gt_unreadable: dict[str, str] = {}  # uid -> why the reader rejects the image's GT (not scored)
    for n, uid in enumerate(uids):
        try:
            gt = _gt_objects(reader, split, uid)
        except DataError as e:
            gt_unreadable[uid] = str(e)
            if bar is not None:
                bar.update(1)
            continue
        pred = preds.images.get(uid)
        matched = _match(pred)
        gt_total += len(gt)
        gt_covered += sum(g.inst_id in matched for g in gt)
        if pred is None:
            why = "prediction unreadable" if uid in preds.unreadable else "image not predicted"
            failures[why] = failures.get(why, 0) + len(gt)
        else:
            for o in pred.objects:
                if not o.ok:
                    failures[o.error] = failures.get(o.error, 0) + 1
        if uid in obj_uids:
            for k, g in enumerate(gt):
                if g.mask_area < cfg.min_mask_area:
                    small_masks += 1
                    continue
                p = matched.get(g.inst_id)
                row = object_metrics(None if p is None else (p.vertices, p.faces), g.local, cfg,
                                     seed=1000 * n + k, device=device)
                object_rows.append({"uid": uid, "inst_id": g.inst_id, "class_id": g.class_id, **row})
        if uid in scene_uids and gt:
            placed = [(pred.placed(o), o.faces) for o in pred.objects if o.ok] if pred else []
            row = scene_metrics(placed, [g.placed() for g in gt], cfg, seed=n, device=device)
            ok = [o for o in pred.objects if o.ok] if pred else []
            boxes = [b for b in (pred.box_gravity(o) for o in pred.objects) if b is not None] if pred else []
            pred_corners = np.stack(boxes) if boxes else np.zeros((0, 8, 3))
            row["box_iou"] = scene_layout_iou(pred_corners, np.stack([g.corners() for g in gt]))
            row["faces"] = int(sum(len(o.faces) for o in ok))
            row["vertices"] = int(sum(len(o.vertices) for o in ok))
            row["seconds"] = pred.seconds if pred else None
            scene_rows.append({"uid": uid, **row})
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()

    scored_objects = [r for r in object_rows if not (cfg.skip_failed and r["failed"])]
    scored_scenes = [r for r in scene_rows if not (cfg.skip_failed and r["failed"])]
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
        "coverage": gt_covered / gt_total if gt_total else None,
        "objects_expected": gt_total,
        "objects_predicted": gt_covered,
        "failures": failures,
        "unreadable_images": preds.unreadable,
        "unreadable_gt_images": gt_unreadable,
        "faces_per_scene": _mean(scene_rows, "faces"),
        "vertices_per_scene": _mean(scene_rows, "vertices"),
        "seconds_per_scene": _mean(scene_rows, "seconds"),
        "protocol": {**dataclasses.asdict(cfg), "split": split, "object_subset": obj_subset,
                     "scene_subset": scene_subset, "gt_unreadable_images": len(gt_unreadable),
                     "pred_unreadable_images": len(preds.unreadable),
                     "object_images": len(obj_uids),
                     "scene_images": len(scene_uids)},
        "eval_seconds": time.perf_counter() - t0,
        "per_object": object_rows,
        "per_scene": scene_rows,
    }
