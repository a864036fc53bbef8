"""`pixarmesh reconstruct`: tiny Depth Pro, GroundingDINO and SAM, then a tiny random PixARMesh checkpoint,
flow from one photo to a GLB; every detected instance is an object or a recorded failure."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from pixarmesh.cli import main

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    """A run folder (config.yaml + checkpoints/last/model.safetensors) of the random tiny model."""
    import torch

    from pixarmesh.config import load_config, save_config
    from pixarmesh.models.pixarmesh import build_model
    from pixarmesh.tokenizers import tokenizer_from_config
    from pixarmesh.train.checkpoint import save_weights

    run = tmp_path_factory.mktemp("ckpt") / "run"
    cfg = load_config(REPO / "configs/models/tiny.yaml", [])
    torch.manual_seed(0)
    save_weights(build_model(cfg, tokenizer_from_config(cfg.tokenizer)).state_dict(),
                 run / "checkpoints" / "last" / "model.safetensors")
    save_config(cfg, run / "config.yaml")
    return run


def _args(d, photo, ckpt, out):
    return ["reconstruct", str(photo), "--checkpoint", str(ckpt), "--out", str(out), "--depth-model", str(d["depth"]),
            "--seg-models", str(d["detector"]), str(d["segmenter"]), "--device", "cpu", "--min-mask-pixels", "100",
            "--temperature", "1.0", "--max-new-tokens", "300"]


@pytest.mark.slow
def test_reconstruct_photo_to_glb(tiny_model_dirs, tiny_checkpoint, tmp_path, capsys):
    photo = tmp_path / "room.jpg"
    cv2.imwrite(str(photo), (np.random.default_rng(2).random((72, 96, 3)) * 255).astype(np.uint8))
    out = tmp_path / "rec"
    assert main([*_args(tiny_model_dirs, photo, tiny_checkpoint, out), "--grow-boxes", "0.02"]) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    doc = json.loads((out / "objects.json").read_text())
    ann = json.loads((out / "inference" / "input" / "pred" / "masks" / "room" / "annotations.json").read_text())
    # every instance mask is an object or a recorded failure, with its detector class and score
    by_mask = {o["index"]: o for o in ann["objects"]}
    got = sorted([o["mask_index"] for o in doc["objects"]] + [f["mask_index"] for f in doc["failed_objects"]])
    assert got == sorted(by_mask) and len(doc["objects"]) > 0
    assert printed["objects"] == len(doc["objects"]) and printed["failed"] == len(doc["failed_objects"])
    for o in doc["objects"]:
        a = by_mask[o["mask_index"]]
        assert o["class_id"] == a["class_id"] and o["score"] == pytest.approx(a["score"]) and o["box"] == a["box"]
        assert np.asarray(o["corners"]).shape == (8, 3)
    # the GLB holds one node per object, the same meshes as the per-object PLYs (gravity frame, metres)
    scene = trimesh.load(out / "scene.glb", force="scene", process=False)
    assert sorted(scene.geometry) == sorted(o["name"] for o in doc["objects"])
    for o in doc["objects"]:
        ply = trimesh.load(out / o["mesh"], process=False)
        np.testing.assert_allclose(scene.geometry[o["name"]].vertices, ply.vertices, atol=1e-5)
        assert len(ply.faces) == o["num_faces"] > 0
    assert cv2.imread(str(out / "preview.png")).shape == (72, 192, 3)
    assert doc["camera"]["intrinsics_source"] == "depth_pro" and np.asarray(doc["camera"]["rect_inv"]).shape == (3, 3)
    # the boxes were grown to the observed points, and both records say so
    pred = json.loads((out / "inference" / "infer" / "room" / "prediction.json").read_text())
    assert pred["grow_boxes"] == doc["grow_boxes"] == 0.02


def test_reconstruct_fails_at_once_on_missing_inputs(tiny_model_dirs, tiny_checkpoint, tmp_path, capsys, monkeypatch):
    photo = tmp_path / "room.png"
    cv2.imwrite(str(photo), np.zeros((40, 50, 3), np.uint8))
    assert main(_args(tiny_model_dirs, photo, tmp_path / "no-run", tmp_path / "a")) == 2
    assert "no weights" in capsys.readouterr().err and not (tmp_path / "a").exists()
    d = {**tiny_model_dirs, "segmenter": tmp_path / "no-sam"}
    assert main(_args(d, photo, tiny_checkpoint, tmp_path / "b")) == 2
    assert "facebook/sam-vit-huge" in capsys.readouterr().err and not (tmp_path / "b").exists()
    import pixarmesh.perception.reconstruct as rec

    def no_perception(*a, **k):
        raise AssertionError("perception ran before the arguments were checked")

    monkeypatch.setattr(rec, "load_perception_models", no_perception)
    assert main([*_args(tiny_model_dirs, photo, tiny_checkpoint, tmp_path / "q"), "--grow-boxes", "0.5"]) == 2
    assert "--grow-boxes: must be in [0, 0.5), got 0.5" in capsys.readouterr().err and not (tmp_path / "q").exists()
    (tmp_path / "bad.jpg").write_bytes(b"junk")
    assert main(_args(tiny_model_dirs, tmp_path / "bad.jpg", tiny_checkpoint, tmp_path / "c")) == 2
    assert "bad.jpg" in capsys.readouterr().err and not (tmp_path / "c").exists()


@pytest.mark.slow
def test_reconstruct_without_detections_writes_no_scene(tiny_model_dirs, tiny_checkpoint, tmp_path):
    photo = tmp_path / "empty.png"
    cv2.imwrite(str(photo), (np.random.default_rng(3).random((40, 50, 3)) * 255).astype(np.uint8))
    args = _args(tiny_model_dirs, photo, tiny_checkpoint, tmp_path / "rec")
    args[args.index("--min-mask-pixels") + 1] = str(10 ** 6)  # every mask is too small
    assert main(args) == 0
    doc = json.loads((tmp_path / "rec" / "objects.json").read_text())
    assert doc["scene"] is None and doc["objects"] == [] and doc["failed_objects"] == []
    assert doc["grow_boxes"] is None  # the default: boxes as decoded
    assert any("no furniture instance" in w for w in doc["warnings"])
    assert not (tmp_path / "rec" / "scene.glb").exists() and (tmp_path / "rec" / "preview.png").is_file()

