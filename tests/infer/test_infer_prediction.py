"""The prediction format: write/read round trip, every malformed field rejected naming the file; GLB and preview export."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pixarmesh.geometry.boxes import aabb_corners
from pixarmesh.geometry.camera import camera_from_pose, gravity_from_camera
from pixarmesh.infer.export import read_glb_nodes, write_object_ply, write_scene_glb
from pixarmesh.infer.prediction import (
    PREDICTION_FILE,
    ImagePrediction,
    ObjectPrediction,
    PredictionError,
    mesh_relpath,
    read_prediction,
    write_prediction,
)
from pixarmesh.infer.preview import render_reconstruction, side_by_side


def _prediction(folder) -> ImagePrediction:
    write_object_ply(folder / mesh_relpath(0, 8), np.eye(3), np.array([[0, 1, 2]]))
    ok = ObjectPrediction(0, 5, 8, "lamp", "ok", None, aabb_corners([-1] * 3, [1] * 3).tolist(), np.eye(4).tolist(),
                          mesh_relpath(0, 8), 1, 3, 40)
    bad = ObjectPrediction(1, None, 2, "bed", "failed", "hit the max-token cap (5 tokens)", None, None, None, 0, 0, 6)
    return ImagePrediction("u1", "test", {"depth": "gt", "masks": "pred", "layout": "pred"}, "pixarmesh", "run",
                           1.5, {"centre": [0.0, 1.0, 2.0], "scale": 0.5, "yaw": 0.0}, [ok, bad])


def test_write_read_round_trip(tmp_path):
    pred = _prediction(tmp_path)
    write_prediction(tmp_path, pred)
    assert read_prediction(tmp_path) == pred
    assert mesh_relpath(3, 10) == "objects/003_bookshelf.ply"
    pred.grow_boxes = 0.02
    write_prediction(tmp_path, pred)
    assert read_prediction(tmp_path).grow_boxes == 0.02
    d = json.loads((tmp_path / PREDICTION_FILE).read_text())
    del d["grow_boxes"]  # files written before the field existed read as "boxes as decoded"
    (tmp_path / PREDICTION_FILE).write_text(json.dumps(d))
    assert read_prediction(tmp_path).grow_boxes is None


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.pop("uid"), "bad prediction"),
    (lambda d: d.update(method="magic"), "method must be one of"),
    (lambda d: d["normalization"].update(scale=0), "positive scale"),
    (lambda d: d["objects"][0].update(status="maybe"), "status must be"),
    (lambda d: d["objects"][0].update(mesh=None), "needs corners, transform and mesh"),
    (lambda d: d["objects"][0].update(corners=[[0, 0, 0]] * 7), "corners must be a finite"),
    (lambda d: d["objects"][0].update(mesh="objects/nope.ply"), "not found"),
    (lambda d: d["objects"][1].update(error=None), "needs its error"),
])
def test_malformed_predictions_are_rejected_naming_the_file(tmp_path, edit, message):
    path = write_prediction(tmp_path, _prediction(tmp_path))
    d = json.loads(path.read_text())
    edit(d)
    path.write_text(json.dumps(d))
    with pytest.raises(PredictionError, match=message) as e:
        read_prediction(path)
    assert str(path) in str(e.value)
    with pytest.raises(PredictionError, match="not found"):
        read_prediction(tmp_path / "missing")


def test_glb_nodes_round_trip_and_empty_scene(tmp_path):
    tri = np.array([[0, 1, 2]])
    nodes = [("000_lamp", np.eye(3), tri, 8), ("001_bed", np.eye(3) * 2 + 1, tri, 2)]
    write_scene_glb(tmp_path / "s.glb", nodes)
    back = read_glb_nodes(tmp_path / "s.glb")
    assert sorted(back) == ["000_lamp", "001_bed"]
    for name, v, f, _ in nodes:
        np.testing.assert_allclose(back[name][0], v, atol=1e-6)
        assert np.array_equal(back[name][1], f)
    write_scene_glb(tmp_path / "e.glb", [])
    assert read_glb_nodes(tmp_path / "e.glb") == {}


def test_preview_render_hits_where_the_object_projects():
    h, w = 24, 32
    K, w2c, rect_inv, _ = camera_from_pose([0, 1, 0], 0.0, 0.2, 30.0, h, w)
    # a wall 3 m ahead of the camera on its optical axis (gravity frame), facing it, covering the left half of the view
    g = gravity_from_camera(w2c, rect_inv)  # OpenCV camera -> gravity
    quad_cv = np.array([[-5, -5, 3], [0, -5, 3], [0, 5, 3], [-5, 5, 3.0]])
    quad = quad_cv @ g[:3, :3].T + g[:3, 3]
    img = render_reconstruction([(quad, np.array([[0, 1, 2], [0, 2, 3]]), 8)], K, w2c, rect_inv, h, w)
    background = np.array([40, 40, 40])
    assert (img[:, : w // 2 - 1] != background).any(axis=2).all()  # x < 0 in OpenCV = left image half
    assert (img[:, w // 2 + 1:] == background).all()
    both = side_by_side(np.zeros((h, w, 3), np.uint8), img)
    assert both.shape == (h, 2 * w + 4, 3) and (both[:, w:w + 4] == 255).all()
