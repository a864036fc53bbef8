"""`reconstruct` outputs from objects in the gravity frame: GLB, per-object meshes, JSON, preview."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
import trimesh

from pixarmesh.geometry.camera import project_to_pixels
from pixarmesh.perception.export import ReconstructedObject, class_colour, export_reconstruction
from pixarmesh.perception.frontend import PerceivedImage
from pixarmesh.perception.gravity import Gravity, rect_from_pitch_roll
from pixarmesh.perception.instances import Instances


def _photo(h=60, w=80):
    rect = rect_from_pitch_roll(math.radians(15), 0.0)
    g = Gravity(15.0, 0.0, rect, np.eye(4), True, camera_height=1.4)
    K = np.array([[60.0, 0, (w - 1) / 2], [0, 60.0, (h - 1) / 2], [0, 0, 1]])
    masks = np.zeros((2, h, w), bool)
    masks[0, 20:40, 30:50] = True
    masks[1, 5:10, 5:10] = True
    inst = Instances(masks, np.array([3, 8]), np.array([0.9, 0.5]), np.array([0.8, 0.7]), np.zeros((2, 4)))
    img = np.full((h, w, 3), 90, np.uint8)
    return PerceivedImage("photo", img, np.full((h, w), 3.0, np.float32), K, 70.0, "depth_pro", g, inst,
                          np.zeros(2, np.int64))


def _box(center, size):
    m = trimesh.creation.box(extents=size)
    return np.asarray(m.vertices) + center, np.asarray(m.faces)


def test_export_writes_glb_meshes_json_and_preview(tmp_path):
    p = _photo()
    v0, f0 = _box([0.0, -0.5, 3.0], [0.6, 0.8, 0.6])  # a chair-sized box 3 m ahead, below eye level
    v1, f1 = _box([-1.0, 0.5, 4.0], [0.3, 0.3, 0.3])
    objs = [ReconstructedObject(v0, f0, 3, 0.9, 0, corners=np.zeros((8, 3))), ReconstructedObject(v1, f1, 8, 0.5, 1)]
    doc = export_reconstruction(tmp_path / "rec", p, objs)
    out = tmp_path / "rec"
    scene = trimesh.load(out / "scene.glb")
    assert isinstance(scene, trimesh.Scene) and sorted(scene.geometry) == ["00_chair", "01_lamp"]
    np.testing.assert_allclose(scene.geometry["00_chair"].vertices, v0, atol=1e-6)
    assert len(scene.geometry["01_lamp"].faces) == len(f1)
    ply = trimesh.load(out / "objects" / "00_chair.ply", process=False)
    np.testing.assert_allclose(ply.vertices, v0, atol=1e-6)
    js = json.loads((out / "objects.json").read_text())
    assert js == json.loads(json.dumps(doc))
    o = js["objects"][0]
    assert o["label"] == "chair" and o["class_id"] == 3 and o["score"] == 0.9 and o["box"] == [30, 20, 49, 39]
    assert o["num_faces"] == 12 and o["corners"] == [[0.0] * 3] * 8 and js["objects"][1]["corners"] is None
    np.testing.assert_allclose(o["bounds"], [[-0.3, -0.9, 2.7], [0.3, -0.1, 3.3]], atol=1e-9)
    assert js["camera"]["pitch_deg"] == 15.0 and js["scene"] == "scene.glb"
    preview = cv2.imread(str(out / "preview.png"))[..., ::-1]
    assert preview.shape == (60, 160, 3)
    # left: the chair mask is tinted, the background untouched
    assert not (preview[30, 40] == 90).all() and (preview[55, 75] == 90).all()
    # right: the render shows the chair where its centre projects, background elsewhere
    pix, _ = project_to_pixels(np.array([[0.0, -0.5, 2.7]]), p.K, p.wrd2cam_rect, p.rect_inv)  # front face centre
    r, c = np.rint(pix[0]).astype(int)
    assert 0 <= r < 60 and 0 <= c < 80
    px = preview[r, 80 + c].astype(int)
    hue = class_colour(3).astype(int)
    assert (px != 32).any() and np.argmax(px) == np.argmax(hue)
    assert (preview[0, 80] == 32).all()


def test_export_without_objects(tmp_path):
    doc = export_reconstruction(tmp_path / "rec", _photo(), [])
    assert doc["scene"] is None and doc["objects"] == []
    assert not (tmp_path / "rec" / "scene.glb").exists() and (tmp_path / "rec" / "preview.png").is_file()


def test_export_into_the_photos_folder_keeps_the_photo_and_replaces_only_its_own(tmp_path):
    from pixarmesh.errors import OutputExistsError

    folder = tmp_path / "holiday"
    folder.mkdir()
    (folder / "room.jpg").write_bytes(b"\xff\xd8 the user's photo")
    (folder / "notes.txt").write_text("the user's own file")
    mine = {p.name: p.read_bytes() for p in folder.iterdir()}
    with pytest.raises(OutputExistsError, match="holiday is not empty"):
        export_reconstruction(folder, _photo(), [])
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == mine
    work = tmp_path / "work"
    (work / "infer").mkdir(parents=True)
    export_reconstruction(folder, _photo(), [], inference=work, overwrite=True)
    assert all((folder / name).read_bytes() == data for name, data in mine.items())
    assert (folder / "objects.json").is_file() and (folder / "inference" / "infer").is_dir() and not work.exists()
    export_reconstruction(folder, _photo(), [])  # a rerun into its own outputs: no --overwrite needed
    assert all((folder / name).read_bytes() == data for name, data in mine.items())
    assert not (folder / "inference").exists()  # an output of the earlier run that this one did not write
