"""The reference baseline: per class, the mean training box size and the class medoid mesh, placed at the observations.

Fitted on the TRAIN split (`fit_baseline`):

- mean box size: the mean full extents (metres, gravity frame, along the box's own axes, via
  `box_params`) of the class's GT boxes, the box of an object being its processed canonical mesh's
  AABB mapped local -> world -> gravity (the same corners the model is trained on);
- mean canonical mesh = the class MEDOID: among the class's distinct processed canonical meshes (at
  most `max_candidates`, a seeded random choice when there are more), the one with the lowest mean
  Chamfer distance (`eval.metrics.chamfer_distance` on `points` uniform surface samples) to the
  others. A medoid is a real, clean mesh (an average of meshes is not), and the canonical frame
  makes the meshes directly comparable;
- the all-classes statistics (mean size over all objects, medoid over all candidates) stand in for
  a class never seen in training.

At test time (`BaselinePredictor`) each object gets its class's mean-size box, yaw 0 in the gravity
frame, centred at the centroid of its observed points (the 3 x 3-eroded mask ∩ valid depth, exactly
the pixels the model sees, all of them, back-projected to the gravity frame), holding the class
medoid fitted into that box. The output is the same prediction format as the model's.

With `use_classes=False` (`pixarmesh baseline --no-classes`, method "baseline_no_classes") every object
gets the all-classes statistics instead: the same information as the class-agnostic model, which is
never told an object's class.
"""

from __future__ import annotations

import json
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from pixarmesh.data.dataset import load_processed
from pixarmesh.data.front3d import DataError, PackedReader
from pixarmesh.data.sampling import erode3x3
from pixarmesh.eval.protocol import sample_surface
from pixarmesh.geometry.boxes import box_corners, box_params, transform_points
from pixarmesh.geometry.camera import depth_to_gravity
from pixarmesh.infer.scene import PlacedObject, place_mesh
from pixarmesh.io import atomic_write_text

__all__ = ["ClassStats", "BaselineStats", "fit_baseline", "medoid_index", "BaselinePredictor", "observed_centroid",
           "write_stats"]

ALL_CLASSES = -1  # key of the all-classes statistics


@dataclass
class ClassStats:
    count: int  # training objects of the class
    size: list  # (3,) mean box extents, metres
    medoid: str  # model id of the medoid mesh
    medoid_mean_cd: float  # its mean Chamfer distance to the other candidates (0 with one candidate)
    candidates: int  # distinct meshes the medoid was chosen among


@dataclass
class BaselineStats:
    classes: dict[int, ClassStats]  # class id (ALL_CLASSES = every class) -> statistics
    skipped: dict  # training objects left out, by reason
    meshes: dict  # model id -> (vertices (V, 3), faces (F, 3)) of the medoids

    def for_class(self, class_id: int) -> tuple[ClassStats, bool]:
        """(statistics, True when the class was seen in training; else the all-classes fallback)."""
        if class_id in self.classes:
            return self.classes[class_id], True
        return self.classes[ALL_CLASSES], False

    def to_json(self) -> dict:
        return {"classes": {str(k): asdict(v) for k, v in sorted(self.classes.items())}, "skipped": self.skipped}


def medoid_index(clouds: list[np.ndarray]) -> tuple[int, float]:
    """(index, mean Chamfer distance to the others) of the medoid of point clouds (N_i, 3)."""
    from pixarmesh.eval.metrics import chamfer_distance

    n = len(clouds)
    if n == 1:
        return 0, 0.0
    d = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            d[i, j] = d[j, i] = chamfer_distance(clouds[i], clouds[j])
    mean = d.sum(axis=1) / (n - 1)
    best = int(np.argmin(mean))
    return best, float(mean[best])


def fit_baseline(reader: PackedReader, processed_dir: str | Path, split: str, max_candidates: int = 32,
                 points: int = 2000, seed: int = 0) -> BaselineStats:
    """Class statistics from the GT objects of `split` (the train split) of a dataset root."""
    processed_dir = Path(processed_dir)
    table = reader.object_table(split)
    sizes: dict[int, list] = defaultdict(list)
    models: dict[int, set] = defaultdict(set)
    skipped: Counter = Counter()
    for row in range(len(table["uid"])):
        try:
            rec = reader.record(split, row)
        except DataError:
            skipped["bad image"] += len(table["inst_ids"][row])
            continue
        for ob in rec.objects:
            cid = rec.object_class(ob.inst_id)
            if cid == 0:
                skipped["not visible (no class)"] += 1
                continue
            try:
                mesh = load_processed(processed_dir, ob.model_id)
            except DataError:
                skipped["no processed mesh"] += 1
                continue
            grav = transform_points(rec.wrd2cam_rect @ ob.transform, mesh.local_corners())  # (8, 3)
            sizes[cid].append(box_params(grav)[1])
            models[cid].add(ob.model_id)
    if not sizes:
        raise DataError(f"{reader.packed_path} [{split}]: no usable training objects for the baseline")
    rng = np.random.default_rng(seed)
    cloud_cache: dict[str, np.ndarray] = {}
    meshes: dict[str, tuple] = {}

    def pick(ids: set) -> tuple[str, float, int]:
        cand = sorted(ids)
        if len(cand) > max_candidates:
            cand = sorted(rng.choice(cand, max_candidates, replace=False).tolist())
        for m in cand:
            if m not in cloud_cache:
                p = load_processed(processed_dir, m)
                cloud_cache[m] = sample_surface(p.vertices, p.faces, points, seed)
        k, cd = medoid_index([cloud_cache[m] for m in cand])
        p = load_processed(processed_dir, cand[k])
        meshes[cand[k]] = (p.vertices, p.faces)
        return cand[k], cd, len(cand)

    classes = {}
    for cid in sorted(sizes):
        m, cd, n = pick(models[cid])
        classes[cid] = ClassStats(len(sizes[cid]), np.mean(sizes[cid], axis=0).tolist(), m, cd, n)
    every = [s for cid in sorted(sizes) for s in sizes[cid]]
    m, cd, n = pick(set().union(*models.values()))
    classes[ALL_CLASSES] = ClassStats(len(every), np.mean(every, axis=0).tolist(), m, cd, n)
    return BaselineStats(classes, dict(skipped), meshes)


def observed_centroid(ctx, mask: np.ndarray) -> np.ndarray:
    """(3,) gravity-frame centroid of the object's observed points: eroded mask ∩ valid depth."""
    rec = ctx.record
    pts, _ = depth_to_gravity(ctx.depth, rec.K, rec.wrd2cam_rect, rec.rect_inv, mask=erode3x3(mask))
    if len(pts) == 0:
        raise ValueError("no observed points under the mask")
    return pts.mean(axis=0)


class BaselinePredictor:
    """Per object: the class mean-size box (yaw 0) at the observed centroid, holding the class medoid.

    `use_classes=False`: the all-classes box size and medoid for every object (no class labels used).
    `stats` may be set after construction (`infer.commands.baseline` checks the output folder first).
    """

    needs_corners = needs_face_counts = False

    def __init__(self, stats: BaselineStats | None, checkpoint: str, use_classes: bool = True,
                 settings: dict | None = None):
        self.stats, self.checkpoint, self.use_classes = stats, checkpoint, use_classes
        self.settings = settings  # how the statistics were fitted, recorded with each prediction
        self.name = "baseline" if use_classes else "baseline_no_classes"

    def predict(self, samples: list[dict], keys: list[int], truths, ctx) -> list[PlacedObject]:
        out = []
        for s, k, t in zip(samples, keys, truths, strict=True):
            cid = int(s["class_id"])
            st, _ = self.stats.for_class(cid if self.use_classes else ALL_CLASSES)
            v, f = self.stats.meshes[st.medoid]
            try:
                centre = observed_centroid(ctx, ctx.masks[k])
            except ValueError as e:
                out.append(PlacedObject(k, t.inst_id, cid, str(e)))
                continue
            corners = ctx.transform.points(box_corners(centre, st.size, 0.0))  # (8, 3) normalized
            out.append(PlacedObject(k, t.inst_id, cid, None, corners=corners, transform=place_mesh(v, corners),
                                    vertices=v, faces=f, tokens=0))
        return out


def write_stats(path: str | Path, stats: BaselineStats, split: str) -> None:
    atomic_write_text(path, json.dumps({"split": split, **stats.to_json()}, indent=1))
