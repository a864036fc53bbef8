"""Metrics against brute force and hand-worked cases; alignment recovers a similarity transform."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pixarmesh.eval.align import AlignSettings, align_7dof
from pixarmesh.eval.layout import match_boxes, scene_layout_iou
from pixarmesh.eval.metrics import chamfer_distance, chamfer_one_way, f_score, nearest_sq_dists
from pixarmesh.geometry.boxes import box_corners, transform_points


def brute_sq(a, b):
    return ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1).min(1)


def test_nearest_and_chamfer_match_brute_force():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(300, 3)), rng.normal(size=(200, 3)) + 0.3
    assert np.allclose(nearest_sq_dists(a, b), brute_sq(a, b))
    assert chamfer_distance(a, b) == pytest.approx(brute_sq(a, b).mean() + brute_sq(b, a).mean())
    assert chamfer_distance(a, b) == pytest.approx(chamfer_distance(b, a))
    assert chamfer_one_way(a, b) == pytest.approx(brute_sq(a, b).mean())
    assert chamfer_distance(a, a) == 0.0


def test_hand_worked_chamfer_and_fscore():
    gt = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    pred = np.array([[0.0, 0, 0.04], [0.0, 0, 0.05], [3.0, 0, 0]])
    # pred -> gt squared: 0.0016, 0.0025, 4 ; gt -> pred: 0.0016, 1 + 0.0016
    assert chamfer_one_way(pred, gt) == pytest.approx((0.0016 + 0.0025 + 4) / 3)
    assert chamfer_distance(pred, gt) == pytest.approx((0.0016 + 0.0025 + 4) / 3 + (0.0016 + 1.0016) / 2)
    f, p, r = f_score(pred, gt, threshold=0.002)  # squared threshold: only the 0.0016 pair passes
    assert (p, r) == pytest.approx((100 / 3, 50.0))
    assert f == pytest.approx(2 * (100 / 3) * 50 / (100 / 3 + 50))
    assert f_score(pred, gt, threshold=0.0001) == (0.0, 0.0, 0.0)
    assert f_score(gt, gt) == (100.0, 100.0, 100.0)
    with pytest.raises(ValueError, match="non-empty"):
        chamfer_distance(np.zeros((0, 3)), gt)


def test_alignment_recovers_random_similarity():
    rng = np.random.default_rng(3)
    # an asymmetric shape (an L of two boxes) so the optimum is unique
    mesh = trimesh.util.concatenate([
        trimesh.creation.box(extents=[1.0, 0.2, 0.3]),
        trimesh.creation.box(extents=[0.2, 0.7, 0.3], transform=trimesh.transformations.translation_matrix([0.4, 0.45, 0])),
    ])
    pts = trimesh.sample.sample_surface(mesh, 600, seed=1)[0]
    for trial in range(2):
        yaw, pitch, roll = rng.uniform(-np.pi, np.pi), *rng.uniform(-0.2, 0.2, 2)
        s = rng.uniform(0.7, 1.4)
        t_true = np.eye(4)
        t_true[:3, :3] = s * trimesh.transformations.euler_matrix(pitch, yaw, roll, "rxyz")[:3, :3]
        t_true[:3, 3] = rng.uniform(-0.2, 0.2, 3)
        target = transform_points(t_true, pts)
        res = align_7dof(pts, target, AlignSettings(restarts=8, steps=120, seed=trial))
        assert res.loss < 1e-4
        assert np.abs(transform_points(res.transform, pts) - target).max() < 0.02
        assert np.allclose(res.transform, t_true, atol=0.02)


def test_layout_matching_hand_worked():
    gt = np.stack([box_corners([0, 0, 0], [2, 2, 2]), box_corners([5, 0, 0], [1, 1, 1])])
    pred = np.stack([box_corners([5, 0, 0], [1, 1, 1]),  # exactly GT 1
                     box_corners([1, 0, 0], [2, 2, 2]),  # half of GT 0 -> IoU 4/12
                     box_corners([-9, 0, 0], [1, 1, 1])])  # matches nothing
    pairs, ious = match_boxes(pred, gt)
    assert sorted(pairs) == [(0, 1), (1, 0)]
    assert ious[1, 0] == pytest.approx(1 / 3)
    assert scene_layout_iou(pred, gt) == pytest.approx((1 + 1 / 3) / 2)
    assert scene_layout_iou(pred[:1], gt) == pytest.approx(0.5)  # the missing box counts as 0
    assert scene_layout_iou(np.zeros((0, 8, 3)), gt) == 0.0


def _small_protocol():
    from pixarmesh.schema import EvalConfig

    return EvalConfig(points_per_mesh=800, fit_points=400, restarts=6, object_steps=60, scene_steps=80)


def test_object_metrics_are_invariant_to_a_similarity_and_punish_failure():
    from pixarmesh.eval.protocol import object_metrics

    cfg = _small_protocol()
    chair = trimesh.util.concatenate([
        trimesh.creation.box(extents=[0.8, 0.1, 0.8]),
        trimesh.creation.box(extents=[0.8, 0.9, 0.1], transform=trimesh.transformations.translation_matrix([0, 0.5, -0.35])),
    ])
    gt = (chair.vertices, chair.faces)
    t = trimesh.transformations.rotation_matrix(0.9, [0, 1, 0]) @ trimesh.transformations.scale_matrix(1.7)
    moved = (transform_points(t, chair.vertices), chair.faces)
    identical = object_metrics(gt, gt, cfg)  # the floor: sampling noise of two independent samples
    same = object_metrics(moved, gt, cfg)
    assert same["cd"] < 1.1 * identical["cd"] and same["f_score"] > 0.95 * identical["f_score"]
    other = trimesh.creation.icosphere(subdivisions=2)
    worse = object_metrics((other.vertices, other.faces), gt, cfg)
    assert worse["cd"] > 3 * same["cd"] and worse["f_score"] < same["f_score"]
    failed = object_metrics(None, gt, cfg)
    assert failed["failed"] and failed["f_score"] == 0.0 and failed["cd"] > worse["cd"]


def test_scene_metrics_recover_a_scaled_shifted_scene():
    from pixarmesh.eval.protocol import scene_metrics

    cfg = _small_protocol()
    a = trimesh.creation.box(extents=[1.0, 0.5, 0.6])
    b = trimesh.creation.box(extents=[0.4, 1.0, 0.4], transform=trimesh.transformations.translation_matrix([1.5, 0.2, 0.3]))
    gt = [(a.vertices, a.faces), (b.vertices, b.faces)]
    t = trimesh.transformations.translation_matrix([0.3, -0.2, 2.0]) @ trimesh.transformations.scale_matrix(0.6)
    pred = [(transform_points(t, v), f) for v, f in gt]
    res = scene_metrics(pred, gt, cfg)
    assert res["cd"] < 0.01 and res["cd_s"] < res["cd"] and res["f_score"] > 60
    missing_one = scene_metrics(pred[:1], gt, cfg)
    assert missing_one["f_score"] < res["f_score"]
    assert scene_metrics([], gt, cfg)["f_score"] == 0.0


def test_a_prediction_without_area_fails_instead_of_crashing():
    from pixarmesh.eval.protocol import has_area, object_metrics, scene_metrics

    cfg = _small_protocol()
    box = trimesh.creation.box()
    flat = (np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]), np.array([[0, 1, 2]]))  # collinear: no area
    assert not has_area(*flat) and has_area(box.vertices, box.faces)
    res = object_metrics(flat, (box.vertices, box.faces), cfg)
    assert res["failed"] and res["f_score"] == 0.0
    scene = scene_metrics([flat, (box.vertices, box.faces)], [(box.vertices, box.faces)], cfg)
    assert not scene["failed"] and scene["f_score"] > 50  # the degenerate object is left out of the scene


def test_a_missing_scene_scores_no_better_than_a_partial_one():
    from pixarmesh.eval.metrics import chamfer_one_way
    from pixarmesh.eval.protocol import sample_surface, scene_metrics

    cfg = _small_protocol()
    # a small box at the room's centre: the collapsed "prediction" point lies on it
    boxes = [trimesh.creation.box(extents=e, transform=trimesh.transformations.translation_matrix(c))
             for e, c in [([0.2, 0.2, 0.2], [0, 0, 0]), ([0.5, 1, 0.5], [-2, 0, 0]), ([0.5, 1, 0.5], [2, 0, 0])]]
    gt = [(b.vertices, b.faces) for b in boxes]
    missing = scene_metrics([], gt, cfg)
    partial = scene_metrics(gt[1:2], gt, cfg)
    assert missing["failed"] and missing["cd_s"] > partial["cd_s"]
    # the failed CD-S is the GT -> centre term: the mean squared distance of the GT points to the AABB centre
    scene = (np.concatenate([b.vertices for b in boxes]), np.concatenate([b.faces + 8 * i for i, b in enumerate(boxes)]))
    pts = sample_surface(*scene, cfg.points_per_mesh, seed=cfg.seed)  # the GT sample scene_metrics draws
    centre = (pts.min(0) + pts.max(0)) / 2
    assert missing["cd_s"] == pytest.approx(chamfer_one_way(pts, centre[None]))
    assert missing["cd_s"] == pytest.approx(((pts - centre) ** 2).sum(1).mean())
    assert missing["cd_s"] <= missing["cd"]


def test_prealign_scale_matches_sizes_and_survives_flat_clouds():
    from pixarmesh.eval.protocol import prealign_scale, scene_metrics

    rng = np.random.default_rng(0)
    solid = rng.uniform(-1, 1, (2000, 3)) * [1.0, 0.5, 0.25]  # extents 2 x 1 x 0.5
    assert prealign_scale(solid, 0.5 * solid) == pytest.approx(2.0, rel=1e-6)
    flat = solid * [1, 1, 0]  # extents 2 x 1 x 0: its volume is 0
    assert prealign_scale(flat, 0.25 * flat) == pytest.approx(4.0, rel=1e-6)
    line = solid * [1, 0, 0]
    assert prealign_scale(line, 0.5 * line) == pytest.approx(2.0, rel=1e-6)
    assert prealign_scale(solid, flat) == pytest.approx(1.0, rel=1e-4)  # the two sides both clouds have
    # a flat prediction of a thin slab (a rug) is not blown up by the volume ratio
    cfg = _small_protocol()
    slab = trimesh.creation.box(extents=[1.0, 0.01, 0.8])
    rug = (np.array([[-0.5, 0, -0.4], [0.5, 0, -0.4], [0.5, 0, 0.4], [-0.5, 0, 0.4]]), np.array([[0, 1, 2], [0, 2, 3]]))
    res = scene_metrics([rug], [(slab.vertices, slab.faces)], cfg)
    assert not res["failed"] and res["cd"] < 1e-2


def test_a_mesh_with_a_non_finite_vertex_cannot_be_sampled():
    from pixarmesh.eval.protocol import has_area, object_metrics

    box = trimesh.creation.box()
    v = box.vertices.copy()
    for bad in (np.nan, np.inf):
        v[0] = bad
        assert not has_area(v, box.faces)
        assert object_metrics((v, box.faces), (box.vertices, box.faces), _small_protocol())["failed"]
