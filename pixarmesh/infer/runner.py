"""Inference over a split: every image once, resumable, failures counted, in the fixed prediction format.

    run_inference(predictor, cfg, split, out, subset=None)

For each image of the split (or of the subset file's image ids) that has no `out/{uid}/prediction.json`
yet (one made with other settings, such as another method, other weights, inputs, sampling or box
growth, is an error, never mixed in: `check_resumable`): the data layer's inference samples of the
image (one per GT object or predicted mask, scene normalization from the observed depth only) go to `predictor.predict` (the model: one batched call;
the baseline: per-object boxes), then

    out/{uid}/objects/{index:03d}_{class}.ply   canonical meshes of the ok objects
    out/{uid}/scene_normalized.glb              the scene in the normalized frame, one node per object
    out/{uid}/scene.glb                         the same in metres (gravity frame, Y up)
    out/{uid}/scene_camera.glb                  the same in metric camera coordinates (OpenCV: x right,
                                                y down, z forward; projects onto the image through K)
    out/{uid}/preview.png                       input image | render of the reconstruction
    out/{uid}/prediction.json                   written last (its presence marks the image done)

An object the data layer could not make a sample of (too few observed points) and an object the
predictor failed on are both recorded as failed with the reason; a GT object that is not visible at
all (GT masks: no pixel of a furniture class, which evaluation ignores too) is left out of the
image's objects and counted as `not_visible`; an image that cannot be read is
counted in `summary.json` with its reason and skipped. `summary.json` covers every image of the run
(done now or found done): images done / skipped / failed, objects ok / failed by reason, coverage,
seconds per image (reconstruction only, file writing excluded), faces and vertices per scene.
"""

from __future__ import annotations

import json
import logging
import time
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pixarmesh.data.augment import SceneTransform, fit_scene_transform
from pixarmesh.data.dataset import ObjectDataset, load_processed, match_pred_masks
from pixarmesh.data.eval_data import EvalDataReader
from pixarmesh.data.front3d import DataError, ImageRecord
from pixarmesh.geometry.boxes import transform_points
from pixarmesh.geometry.camera import depth_to_gravity, gravity_from_camera
from pixarmesh.infer.export import write_object_ply, write_scene_glb
from pixarmesh.infer.prediction import (
    PREDICTION_FILE,
    ImagePrediction,
    ObjectPrediction,
    PredictionError,
    class_name,
    mesh_relpath,
    read_prediction,
    write_prediction,
)
from pixarmesh.infer.preview import render_reconstruction, write_preview
from pixarmesh.infer.scene import ObjectTruth, PlacedObject
from pixarmesh.io import atomic_write_text

__all__ = ["ImageContext", "run_inference", "run_settings", "run_inputs", "check_resumable", "read_subset", "summarize",
           "SUMMARY_FILE"]

log = logging.getLogger(__name__)
SUMMARY_FILE = "summary.json"


@dataclass
class ImageContext:
    """What a predictor may look at besides the samples: the record, the inputs and the normalization."""

    record: ImageRecord
    depth: np.ndarray  # (H, W) float32 metres (GT or predicted), NaN invalid
    masks: dict[int, np.ndarray]  # object key -> (H, W) bool mask (GT object or predicted mask)
    transform: SceneTransform  # gravity metres -> normalized


def read_subset(path: str | Path, root: str | Path | None = None) -> list[str]:
    """Image ids of a subset file (`{"image_id": ...}` per line); a relative path may be relative to `root`."""
    p = Path(path)
    if not p.is_file() and root is not None and (Path(root) / p).is_file():
        p = Path(root) / p
    if not p.is_file():
        raise DataError(f"{path}: subset file not found")
    ids = []
    for n, line in enumerate(p.read_text().splitlines(), 1):
        if line.strip():
            try:
                ids.append(str(json.loads(line)["image_id"]))
            except (json.JSONDecodeError, KeyError, TypeError) as e:
                raise DataError(f"{p}:{n}: bad subset line ({e})") from e
    if not ids:
        raise DataError(f"{p}: lists no image; nothing to do (one {{\"image_id\": ...}} line per image)")
    return ids


def _gt_positions(ds: ObjectDataset, rec: ImageRecord, masks: dict[int, np.ndarray]) -> dict[int, int | None]:
    """Object key -> position in `rec.objects` of the GT object it stands for (None: no match)."""
    if ds.data.masks == "gt":
        return {k: k for k in masks}
    keys = sorted(masks)
    if not keys:
        return {}
    stack = np.stack([masks[k] for k in keys])  # (K, H, W)
    match = match_pred_masks(stack, {o.inst_id: rec.object_mask(o.inst_id) for o in rec.objects})
    by_key = {keys[j]: inst for inst, j in match.items()}
    pos = {o.inst_id: n for n, o in enumerate(rec.objects)}
    return {k: pos[by_key[k]] if k in by_key else None for k in keys}


def _truth(ds: ObjectDataset, rec: ImageRecord, position: int | None, st: SceneTransform,
           corners: bool, faces: bool) -> ObjectTruth:
    if position is None:
        return ObjectTruth(None)
    ob = rec.objects[position]
    t = ObjectTruth(ob.inst_id)
    if corners or faces:
        mesh = load_processed(ds.processed_dir, ob.model_id)  # DataError names the file when missing
        if corners:
            grav = transform_points(rec.wrd2cam_rect @ ob.transform, mesh.local_corners())
            t.corners = st.points(grav)
        if faces:
            t.num_faces = int(len(mesh.faces))
    return t


def _normalization(ds: ObjectDataset, samples: list[dict], rec: ImageRecord, depth: np.ndarray) -> SceneTransform:
    if samples:
        n = samples[0]["normalization"]
        return SceneTransform(np.asarray(n["centre"], np.float64), float(n["scale"]), float(n["yaw"]))
    pts, _ = depth_to_gravity(depth, rec.K, rec.wrd2cam_rect, rec.rect_inv)  # same fit the dataset makes
    if len(pts) == 0:
        raise DataError(f"{rec.uid}: no valid depth pixels")
    return fit_scene_transform(pts, ds.data.test_bound)


def _write_image(folder: Path, rec: ImageRecord, placed: list[PlacedObject], st: SceneTransform) -> list[ObjectPrediction]:
    """Write PLYs, the three GLBs and the preview of one image; return the objects' prediction entries."""
    objects, norm_nodes, metric_nodes, camera_nodes, render_items = [], [], [], [], []
    to_metric = np.linalg.inv(st.matrix())  # (4, 4) normalized -> gravity metres
    to_camera = np.linalg.inv(gravity_from_camera(rec.wrd2cam_rect, rec.rect_inv))  # (4, 4) gravity -> OpenCV camera
    for p in sorted(placed, key=lambda p: p.index):
        name = f"{p.index:03d}_{class_name(p.class_id)}"
        entry = ObjectPrediction(
            index=p.index, inst_id=p.inst_id, class_id=p.class_id, class_name=class_name(p.class_id),
            status="ok" if p.ok else "failed", error=p.error,
            corners=None if p.corners is None else np.asarray(p.corners, np.float64).tolist(),
            transform=None, mesh=None, tokens=int(p.tokens))
        if p.ok:
            rel = mesh_relpath(p.index, p.class_id)
            write_object_ply(folder / rel, p.vertices, p.faces)
            entry.transform, entry.mesh = np.asarray(p.transform).tolist(), rel
            entry.faces, entry.vertices = int(len(p.faces)), int(len(p.vertices))
            v_norm = transform_points(p.transform, p.vertices)  # (V, 3)
            v_metric = transform_points(to_metric, v_norm)
            norm_nodes.append((name, v_norm, p.faces, p.class_id))
            metric_nodes.append((name, v_metric, p.faces, p.class_id))
            camera_nodes.append((name, transform_points(to_camera, v_metric), p.faces, p.class_id))
            render_items.append((v_metric, p.faces, p.class_id))
        objects.append(entry)
    write_scene_glb(folder / "scene_normalized.glb", norm_nodes)
    write_scene_glb(folder / "scene.glb", metric_nodes)
    write_scene_glb(folder / "scene_camera.glb", camera_nodes)
    h, w = rec.image.shape[:2]
    write_preview(folder / "preview.png", rec.image,
                  render_reconstruction(render_items, rec.K, rec.wrd2cam_rect, rec.rect_inv, h, w))
    return objects


def _predict_image(predictor, ds: ObjectDataset, row: int, items: list[tuple[int, int]], split: str,
                   inputs: dict, folder: Path) -> ImagePrediction:
    """Reconstruct one image and write its files (prediction.json is left to the caller).

    `seconds` is the reconstruction's wall time: reading the inputs, building the samples, the
    predictor and the box fits; writing meshes, GLBs and the preview is not counted.
    """
    t0 = time.perf_counter()
    rec = ds.reader.record(split, row)
    depth = ds.depth_of(rec)
    masks = ds.inference_masks(rec)  # every object of the image, before the dataset's too-few-points filter
    samples = [ds[i] for i, _ in items]
    keys = [k for _, k in items]
    st = _normalization(ds, samples, rec, depth)
    positions = _gt_positions(ds, rec, masks)
    truths = [_truth(ds, rec, positions.get(k), st, getattr(predictor, "needs_corners", False),
                     getattr(predictor, "needs_face_counts", False)) for k in keys]
    placed = predictor.predict(samples, keys, truths, ImageContext(rec, depth, masks, st))
    for k in sorted(set(masks) - set(keys)):  # objects the data layer made no sample of
        cid = int(ds.inference_class(rec, k))
        pos = positions.get(k)
        placed.append(PlacedObject(k, None if pos is None else rec.objects[pos].inst_id, cid,
                                   f"too few valid points (< data.min_object_points = {ds.data.min_object_points})"))
    seconds = time.perf_counter() - t0
    objects = _write_image(folder, rec, placed, st)
    return ImagePrediction(
        uid=rec.uid, split=split, inputs=inputs, method=predictor.name, checkpoint=str(predictor.checkpoint),
        seconds=seconds, objects=objects,
        normalization={"centre": np.asarray(st.centre, np.float64).tolist(), "scale": float(st.scale), "yaw": float(st.yaw)},
        grow_boxes=getattr(predictor, "grow_boxes", None), settings=getattr(predictor, "settings", None),
    )


def reason_of(error: str) -> str:
    """The failure category of an error message (its text before the first colon or parenthesis)."""
    return error.split(":")[0].split(" (")[0].strip()


def _mean(x: list) -> float | None:
    return float(np.mean(x)) if x else None


def summarize(preds: list[ImagePrediction], counts: dict, image_failures: dict, not_visible: int = 0) -> dict:
    """The run summary over finished predictions (see the module docstring); `not_visible`: their objects left out."""
    ok = sum(o.status == "ok" for p in preds for o in p.objects)
    total = sum(len(p.objects) for p in preds)
    reasons = Counter(reason_of(o.error) for p in preds for o in p.objects if o.status == "failed")
    faces = [sum(o.faces for o in p.objects if o.status == "ok") for p in preds]
    verts = [sum(o.vertices for o in p.objects if o.status == "ok") for p in preds]
    return {
        "images": {**counts, "failed_reasons": dict(image_failures)},
        "objects": {"total": total, "ok": ok, "failed": total - ok, "failed_reasons": dict(reasons),
                    "not_visible": int(not_visible)},
        "coverage": ok / total if total else None,
        "seconds_per_image": _mean([p.seconds for p in preds]),
        "faces_per_scene": _mean(faces), "vertices_per_scene": _mean(verts),
    }


def run_settings(predictor, inputs: dict) -> dict:
    """What a finished image must have been made with for a run of `predictor` on `inputs` to reuse it."""
    return {"method": predictor.name, "inputs": dict(inputs), "grow_boxes": getattr(predictor, "grow_boxes", None),
            "settings": getattr(predictor, "settings", None)}


def run_inputs(cfg, layout: str, eval_data: str | Path | None = None) -> dict:
    """The `inputs` record of a run: depth and masks of the config, and the layout.

    With `eval_data` and a predicted input, the predicted inputs are the evaluation data's (aligned
    Depth Pro depth, Grounded-SAM masks): `source` "eval-data" and the folder are recorded.
    """
    inputs = {"depth": cfg.data.depth, "masks": cfg.data.masks, "layout": layout}
    if eval_data is not None and "pred" in (cfg.data.depth, cfg.data.masks):
        inputs.update(source="eval-data", eval_data=str(eval_data))
    return inputs


def check_resumable(out: str | Path, want: dict) -> dict[str, ImagePrediction]:
    """The finished images under `out` by uid, or ValueError when one was made with other settings than `want`.

    `want` comes from `run_settings`.
    Compared: method, inputs, box growth and, when the file records them (files written before
    settings were recorded do not), the predictor's other settings: the model's weights digest,
    sampling options and precision (fp32 in files from before it was recorded), the baseline's
    fitting options. Unreadable files are left out (to be redone).
    """
    finished = {}
    for path in sorted(Path(out).glob(f"*/{PREDICTION_FILE}")):
        try:
            found = read_prediction(path)
        except PredictionError as e:
            log.warning("redoing %s: %s", path.parent.name, e)
            continue
        settings = found.settings
        if settings is not None and "precision" in (want.get("settings") or {}) and "precision" not in settings:
            settings = {**settings, "precision": "fp32"}  # files from before it was recorded: generation ran in fp32
        have = {"method": found.method, "inputs": dict(found.inputs), "grow_boxes": found.grow_boxes,
                "settings": settings}
        keys = [k for k in want if k != "settings" or found.settings is not None]
        diff = [f"{k} {have[k]!r} (this run: {want[k]!r})" for k in keys if have[k] != want[k]]
        if diff:
            raise ValueError(f"{path} was made with other settings: {'; '.join(diff)}. "
                             f"Write to another --out, or delete {Path(out)} to start over")
        finished[path.parent.name] = found
    return finished


def _check_something_to_do(uids: list[str], subset: list[str] | None, split: str) -> None:
    """DataError when the split has no image, or the subset names none of its images: the run would do nothing."""
    if not len(uids):
        raise DataError(f"split {split!r} has no images; nothing to do (choose another --split)")
    if subset is not None and not set(subset) & set(uids):
        example = f", e.g. {sorted(subset)[0]!r}" if subset else ""
        raise DataError(f"the subset names no image of split {split!r} ({len(set(subset))} image ids{example}); "
                        f"nothing to do (check the subset file and --split)")


def run_inference(predictor, cfg, split: str, out: str | Path, subset: list[str] | None = None,
                  layout: str = "pred", eval_data: str | Path | None = None,
                  shard: tuple[int, int] | None = None) -> dict:
    """Run `predictor` over the images of `split` (optionally only `subset` uids); returns and writes the summary.

    `eval_data`: the predicted depth and masks come from this evaluation-data folder (`EvalDataReader`).
    `shard` (i, n): only the i-th of every n selected images is predicted (one of n processes writing
    into the same `out`); the summary covers those images and is returned, not written (a run
    without `shard` afterwards finds every image done and writes the whole run's summary). The
    samples of an image are the same in every shard: the index is built over the whole selection.
    """
    out = Path(out)
    if shard is not None and not (shard[1] >= 1 and 0 <= shard[0] < shard[1]):
        raise ValueError(f"shard must be (i, n) with 0 <= i < n, got {shard}")
    reader = EvalDataReader(cfg.data.root, eval_data) if eval_data is not None else None
    ds = ObjectDataset(cfg, split, train=False, targets=False, reader=reader, uids=subset)
    _check_something_to_do(ds.reader.object_table(split)["uid"], subset, split)
    out.mkdir(parents=True, exist_ok=True)
    by_row: dict[int, list[tuple[int, int]]] = defaultdict(list)
    for i, (row, k) in enumerate(ds.items):
        by_row[row].append((i, k))
    uids = ds.reader.object_table(split)["uid"]
    wanted = None if subset is None else set(subset)
    inputs = run_inputs(cfg, layout, eval_data)
    finished = check_resumable(out, run_settings(predictor, inputs))  # before any new work is written
    counts = {"selected": 0, "done": 0, "skipped": 0, "failed": 0}
    failures: Counter = Counter()
    preds = []
    not_visible = 0
    position = -1  # of the image among the selected ones
    for row, uid in enumerate(uids):
        if wanted is not None and uid not in wanted:
            continue
        position += 1
        if shard is not None and position % shard[1] != shard[0]:
            continue  # another shard's image
        counts["selected"] += 1
        folder = out / uid
        if uid in finished:
            preds.append(finished[uid])
            counts["skipped"] += 1
            listed = {o.index for o in finished[uid].objects}  # files from before the rule list them as failed
            not_visible += sum(k not in listed for k in ds.not_visible.get(row, []))
            continue
        try:
            pred = _predict_image(predictor, ds, row, by_row.get(row, []), split, inputs, folder)
            write_prediction(folder, pred)
        except (DataError, PredictionError, ValueError, OSError) as e:
            counts["failed"] += 1
            failures[f"{type(e).__name__}: {e}"] += 1
            log.warning("image %s failed: %s", uid, e)
            continue
        counts["done"] += 1
        preds.append(pred)
        not_visible += len(ds.not_visible.get(row, []))
    if wanted is not None:
        missing = wanted - set(uids)
        counts["not_in_split"] = len(missing)
    summary = {"method": predictor.name, "checkpoint": str(predictor.checkpoint), "split": split, "inputs": inputs,
               "grow_boxes": getattr(predictor, "grow_boxes", None), "settings": getattr(predictor, "settings", None),
               "decoding": {k: getattr(cfg.model, k) for k in ("decode_constraint", "uv_frame", "mesh_cleanup")}
               if getattr(predictor, "model", None) is not None else None,
               **summarize(preds, counts, failures, not_visible)}
    if shard is None:
        atomic_write_text(out / SUMMARY_FILE, json.dumps(summary, indent=1))
    return summary
