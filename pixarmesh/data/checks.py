"""`pixarmesh check-data`: does a packed dataset follow the conventions this code assumes? (a few rows)

The toy world is written with the same formulas the reader uses, so it can only agree with itself;
real data can differ in ways no error message would catch (a camera-centred `wrd2cam_rect`, loose
`bounds`, mirrored instances). Run this on a few rows before training. Per sampled row:

- frames: the object's masked depth points, back-projected to the gravity frame (DESIGN §3), lie on
  its GT mesh placed by `wrd2cam_rect @ transforms[i]` (median point-to-mesh distance per object;
  the toy world gives about 5 mm, a different convention tens of centimetres);
- bounds: each object's `bounds` equals its mesh's AABB (training boxes come from the mesh,
  evaluation's layout boxes from `bounds`);
- mirrored instances: a local -> world transform with a negative determinant (a box target cannot
  express a reflection);
- objects listed but not visible in the panoptic mask; rows the reader rejects (counted by reason).

And once: the evaluation subset files of the test split exist and name images of that split.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterable

import numpy as np

from pixarmesh.data.front3d import DataError, ImageRecord, PackedReader
from pixarmesh.geometry.camera import depth_to_gravity, object_to_gravity
from pixarmesh.geometry.distance import point_mesh_distance

__all__ = ["check_records", "check_dataset", "format_report",
           "FRAME_TOLERANCE", "BOUNDS_TOLERANCE", "MIN_POINTS"]

FRAME_TOLERANCE = 0.05  # metres: median depth-point-to-mesh distance above which the frames are suspect
BOUNDS_TOLERANCE = 1e-3  # local units: largest |bounds - mesh AABB| accepted
MIN_POINTS = 20  # masked depth points an object needs for the frame check


def check_records(records: Iterable[ImageRecord | DataError]) -> dict:
    """The per-row checks over records read `with_meshes=True` (a DataError stands for a rejected row)."""
    frame, bounds_err = [], []  # per object: median distance (m); per object: max |bounds - AABB|
    worst_frame: tuple[float, str] = (0.0, "")
    mirrored, invisible, objects, rows = 0, 0, 0, 0
    rejected: Counter = Counter()
    for rec in records:
        rows += 1
        if isinstance(rec, DataError):
            rejected[re.sub(r"\d+", "N", str(rec).split(": ", 1)[-1])] += 1  # the reason, ids and sizes as N
            continue
        for o in rec.objects:
            objects += 1
            if np.linalg.det(np.asarray(o.transform, np.float64)[:3, :3]) < 0:
                mirrored += 1
            v = np.asarray(o.vertices, np.float64)
            if len(v):
                bounds_err.append(float(np.abs(np.stack([v.min(0), v.max(0)]) - o.bounds).max()))
            mask = rec.object_mask(o.inst_id)
            if not mask.any():
                invisible += 1
                continue
            pts, _ = depth_to_gravity(rec.depth, rec.K, rec.wrd2cam_rect, rec.rect_inv, mask)
            if len(pts) < MIN_POINTS or len(o.faces) == 0:
                continue
            d = float(np.median(point_mesh_distance(pts, object_to_gravity(v, o.transform, rec.wrd2cam_rect), o.faces)))
            frame.append(d)
            worst_frame = max(worst_frame, (d, f"{rec.uid} inst {o.inst_id} ({o.model_id})"))
    frame_median = float(np.median(frame)) if frame else None
    checks = {
        "frames": {"ok": frame_median is not None and frame_median <= FRAME_TOLERANCE, "objects": len(frame),
                   "median_m": frame_median, "worst_m": worst_frame[0] if frame else None, "worst": worst_frame[1]},
        "bounds": {"ok": not bounds_err or max(bounds_err) <= BOUNDS_TOLERANCE,
                   "max_error": max(bounds_err) if bounds_err else None,
                   "objects_off": int(sum(e > BOUNDS_TOLERANCE for e in bounds_err))},
        "mirrored": {"ok": mirrored == 0, "objects": mirrored},
        "rejected_rows": {"ok": not rejected, "rows": sum(rejected.values()), "reasons": dict(rejected)},
    }
    return {"rows": rows, "objects": objects, "not_visible": invisible, "checks": checks}


def _subset_check(reader: PackedReader, split: str) -> dict:
    out = {"ok": True, "files": {}}
    for name in (f"{split}_obj", f"{split}_scene"):
        try:
            out["files"][name] = f"{len(reader.subset_uids(split, name))} images"
        except DataError as e:
            out["ok"], out["files"][name] = False, str(e)
    return out


def check_dataset(root: str, split: str = "train", rows: int = 8, seed: int = 0, test_split: str = "test") -> dict:
    """Run the checks on `rows` seeded-random rows of `split`, and the subset check on `test_split`."""
    reader = PackedReader(root)
    n = reader.num_rows(split)
    picked = sorted(np.random.default_rng(seed).choice(n, min(rows, n), replace=False).tolist())

    def read():
        for i in picked:
            try:
                yield reader.record(split, i, with_meshes=True)
            except DataError as e:
                yield e

    report = {"root": str(root), "split": split, "row_indices": picked, **check_records(read())}
    if test_split in reader.splits:
        report["checks"]["eval_subsets"] = _subset_check(reader, test_split)
    report["ok"] = all(c["ok"] for c in report["checks"].values())
    return report


def format_report(report: dict) -> str:
    """The report as a few human-readable lines, one per check."""
    c = report["checks"]
    f = c["frames"]
    lines = [f"{report['root']} [{report['split']}]: {report['rows']} rows, {report['objects']} objects "
             f"({report['not_visible']} not visible in the mask)"]

    def line(name: str, text: str) -> None:
        lines.append(f"  [{'ok' if c[name]['ok'] else 'FAIL'}] {name:14s} {text}")

    line("frames", "no object with enough depth points" if f["median_m"] is None else
         f"median depth-point-to-mesh distance {f['median_m'] * 1000:.1f} mm over {f['objects']} objects "
         f"(limit {FRAME_TOLERANCE * 1000:.0f} mm; worst {f['worst_m'] * 1000:.1f} mm, {f['worst']})")
    b = c["bounds"]
    line("bounds", "no meshes" if b["max_error"] is None else
         f"largest |bounds - mesh AABB| {b['max_error']:.2e} ({b['objects_off']} objects over {BOUNDS_TOLERANCE:g})")
    line("mirrored", f"{c['mirrored']['objects']} objects with a reflecting transform")
    r = c["rejected_rows"]
    line("rejected_rows", f"{r['rows']} rows the reader rejects" + (f": {r['reasons']}" if r["reasons"] else ""))
    if "eval_subsets" in c:
        line("eval_subsets", "; ".join(f"{k}: {v}" for k, v in c["eval_subsets"]["files"].items()))
    return "\n".join(lines)
