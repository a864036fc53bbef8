"""The evaluation protocol on meshes: object level and scene level (DESIGN §3, reference protocol).

Object level: sample `points_per_mesh` surface points on the predicted and the GT canonical mesh,
normalize each cloud independently (AABB centre at the origin, divided by its longest side), fit a
7-DoF alignment of prediction onto GT on `fit_points` of them (`object_steps` Adam steps), then score
all points: Chamfer distance and F-score.

Scene level: compose the predicted objects and the GT objects into one mesh each, sample both (or
take the released GT points as they are),
pre-align the prediction by the cube root of the oriented-box volume ratio and by the centroids, fit a
7-DoF alignment (`scene_steps`), then score CD, CD-S (prediction -> GT only) and F-score.

A missing or failed prediction is scored, not dropped: F-score 0, and the CD of a prediction
collapsed to a single point at the GT's AABB centre (finite, growing with the object's size); its
CD-S is the GT -> point term of that CD, never the point -> GT term, which is near 0 whenever some GT
surface passes near the centre and would score a missing scene better than a partial one. The
reference instead leaves such objects out of its averages; `EvalConfig.skip_failed` reproduces that,
and the tables say so when it is on.

The scene pre-alignment scale is the cube root of the oriented-box volume ratio. When either cloud
is flat (or a line), its volume says nothing about its size, so the ratio falls back to the square
root of the ratio of the two largest extents' products (or to the ratio of the longest extents).
"""

from __future__ import annotations

import numpy as np
import trimesh

from pixarmesh.eval.align import AlignSettings, align_7dof
from pixarmesh.eval.metrics import chamfer_distance, chamfer_one_way, f_score
from pixarmesh.geometry.boxes import transform_points
from pixarmesh.geometry.mesh import sample_surface
from pixarmesh.schema import EvalConfig

__all__ = ["sample_surface", "has_area", "normalize_cloud", "object_metrics", "scene_metrics", "oriented_extents",
           "prealign_scale"]

Mesh = tuple[np.ndarray, np.ndarray]  # (vertices (V, 3), faces (F, 3))


def has_area(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """True when the mesh can be sampled: finite vertices and at least one face of positive area."""
    if faces is None or len(faces) == 0:
        return False
    v = np.asarray(vertices, np.float64)
    if not np.isfinite(v).all():
        return False
    f = np.asarray(faces, np.int64)
    return bool((np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1) > 0).any())


def normalize_cloud(points: np.ndarray) -> np.ndarray:
    """Points with their AABB centred at the origin, divided by the AABB's longest side."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    extent = float((hi - lo).max())
    return (points - (lo + hi) / 2) / (extent if extent > 0 else 1.0)


def oriented_extents(points: np.ndarray) -> np.ndarray:
    """(3,) side lengths of the minimum-volume oriented bounding box of `points` (trimesh), largest first."""
    points = np.asarray(points, np.float64)
    try:
        _, extents = trimesh.bounds.oriented_bounds(points)
    except Exception:  # noqa: BLE001 - a line or a point: no hull; trimesh fails in several ways
        centred = points - points.mean(axis=0)
        axes = np.linalg.svd(centred, full_matrices=False)[2]  # (3, 3) principal axes
        proj = centred @ axes.T
        extents = proj.max(axis=0) - proj.min(axis=0)
    return np.sort(np.asarray(extents, np.float64))[::-1]


FLAT = 1e-3  # an oriented-box side below this fraction of the longest side counts as flat


def prealign_scale(gt: np.ndarray, pred: np.ndarray) -> float:
    """Scale taking `pred` (N, 3) to the size of `gt` (M, 3): (volume ratio)^(1/3) of the oriented boxes.

    Only the sides that are not flat in both clouds take part: (product ratio)^(1/k) over the k largest.
    """
    eg, ep = oriented_extents(gt), oriented_extents(pred)
    if eg[0] <= 0 or ep[0] <= 0:
        return 1.0  # a single point: no size to match
    k = int(min((eg >= FLAT * eg[0]).sum(), (ep >= FLAT * ep[0]).sum()))
    return float((np.prod(eg[:k]) / np.prod(ep[:k])) ** (1 / k))


def _scores(pred: np.ndarray, gt: np.ndarray, cfg: EvalConfig, one_way: bool) -> dict:
    f, p, r = f_score(pred, gt, cfg.f_threshold)
    out = {"cd": chamfer_distance(pred, gt), "f_score": f, "precision": p, "recall": r,
           "f_score_loose": f_score(pred, gt, cfg.f_threshold_loose)[0]}
    if one_way:
        out["cd_s"] = chamfer_one_way(pred, gt)
    return out


def _failed(gt: np.ndarray, cfg: EvalConfig, one_way: bool) -> dict:
    """Scores of a missing prediction: CD of a single point at the GT's AABB centre, F-score 0.

    CD-S is the GT -> point term (the point -> GT term alone could be ~0 and reward a missing scene).
    """
    lo, hi = gt.min(axis=0), gt.max(axis=0)
    centre = ((lo + hi) / 2)[None]  # (1, 3)
    out = _scores(centre, gt, cfg, one_way=False)
    if one_way:
        out["cd_s"] = chamfer_one_way(gt, centre)
    out.update(f_score=0.0, precision=0.0, recall=0.0, f_score_loose=0.0, failed=True)
    return out


def _settings(cfg: EvalConfig, steps: int, seed: int) -> AlignSettings:
    return AlignSettings(restarts=cfg.restarts, steps=steps, lr=cfg.align_lr, seed=seed)


def object_metrics(pred: Mesh | None, gt: Mesh, cfg: EvalConfig, seed: int = 0, device=None) -> dict:
    """CD / F-score of one predicted canonical mesh against its GT (None: a failed prediction)."""
    gt_pts = normalize_cloud(sample_surface(*gt, cfg.points_per_mesh, seed=cfg.seed + seed))
    if pred is None or not has_area(*pred):  # a generated mesh whose faces are all degenerate fails too
        return _failed(gt_pts, cfg, one_way=False)
    pred_pts = normalize_cloud(sample_surface(*pred, cfg.points_per_mesh, seed=cfg.seed + seed + 1))
    rng = np.random.default_rng([cfg.seed, seed])
    k = min(cfg.fit_points, cfg.points_per_mesh)
    fit = align_7dof(pred_pts[rng.choice(len(pred_pts), k, replace=False)],
                     gt_pts[rng.choice(len(gt_pts), k, replace=False)],
                     _settings(cfg, cfg.object_steps, cfg.seed + seed), device=device)
    return {**_scores(transform_points(fit.transform, pred_pts), gt_pts, cfg, one_way=False), "failed": False}


def _compose(meshes: list[Mesh]) -> Mesh:
    vs, fs, offset = [], [], 0
    for v, f in meshes:
        vs.append(np.asarray(v, np.float64))
        fs.append(np.asarray(f, np.int64) + offset)
        offset += len(v)
    return np.concatenate(vs), np.concatenate(fs)


def scene_metrics(pred: list[Mesh], gt: list[Mesh] | np.ndarray, cfg: EvalConfig, seed: int = 0, device=None) -> dict:
    """CD / CD-S / F-score of a composed predicted scene against the GT scene.

    `gt`: GT meshes (composed and sampled like the prediction), or (N, 3) GT points used as given (the
    released GT's rule). The predicted meshes may be in any frame; `alignment` in the result is the
    (4, 4) map from their frame onto the GT's (pre-alignment, then the 7-DoF fit), absent when the
    prediction is missing.
    """
    if isinstance(gt, np.ndarray):
        gt_pts = np.asarray(gt, np.float64)
    else:
        gt_pts = sample_surface(*_compose(gt), cfg.points_per_mesh, seed=cfg.seed + seed)
    pred = [m for m in pred if m is not None and has_area(*m)]
    if not pred:
        return _failed(gt_pts, cfg, one_way=True)
    pred_pts = sample_surface(*_compose(pred), cfg.points_per_mesh, seed=cfg.seed + seed + 1)
    scale = prealign_scale(gt_pts, pred_pts)
    pre_t = np.eye(4)  # x -> scale * (x - pred centroid) + GT centroid
    pre_t[:3, :3] *= scale
    pre_t[:3, 3] = gt_pts.mean(axis=0) - scale * pred_pts.mean(axis=0)
    pre = transform_points(pre_t, pred_pts)
    fit = align_7dof(pre, gt_pts, _settings(cfg, cfg.scene_steps, cfg.seed + seed), device=device)
    return {**_scores(transform_points(fit.transform, pre), gt_pts, cfg, one_way=True), "failed": False,
            "alignment": (fit.transform @ pre_t).tolist()}
