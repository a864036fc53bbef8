"""Scoring against the released evaluation data, and predictions in the official output layout."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from pixarmesh.cli import main
from pixarmesh.data.augment import SceneTransform
from pixarmesh.data.front3d import PackedReader
from pixarmesh.data.schema import CLASS_NAMES, is_object_class
from pixarmesh.data.toy.eval_data import write_toy_eval_data
from pixarmesh.eval.evaluate import evaluate_predictions
from pixarmesh.eval.official import read_official, write_official_layout
from pixarmesh.eval.tables import protocol_line
from pixarmesh.geometry.boxes import aabb_corners, transform_points
from pixarmesh.geometry.mesh import normalize_to_unit_cube
from pixarmesh.schema import EvalConfig

SMALL = EvalConfig(points_per_mesh=600, fit_points=300, restarts=4, object_steps=30, scene_steps=40, min_mask_area=0)
METRICS = [("object", "cd"), ("object", "f_score"), ("object", "count"), ("object", "failed"), ("scene", "cd"),
           ("scene", "cd_s"), ("scene", "f_score"), ("scene", "f_score_loose"), ("layout", "box_iou"),
           ("coverage",), ("faces_per_scene",), ("vertices_per_scene",)]


def _get(res: dict, key: tuple):
    for k in key:
        res = res[k]
    return res


def write_predictions(root, out, stretch: float = 1.0, fail_first: bool = False) -> None:
    """Our prediction layout: each GT object's canonical mesh (x stretched by `stretch` on every other object)."""
    reader = PackedReader(root)
    st = SceneTransform(np.array([0.1, -0.2, 1.5]), 0.4, 0.3)
    for row, uid in enumerate(reader.object_table("test")["uid"]):
        rec = reader.record("test", row, with_meshes=True)
        objects = []
        for k, o in enumerate(o for o in rec.objects if is_object_class(rec.object_class(o.inst_id))):
            cls = rec.object_class(o.inst_id)
            entry = {"index": k, "inst_id": o.inst_id, "class_id": cls, "class_name": CLASS_NAMES[cls],
                     "faces": len(o.faces), "vertices": len(o.vertices), "tokens": 0}
            if fail_first and k == 0:
                objects.append({**entry, "status": "failed", "error": "hit the token cap", "corners": None,
                                "transform": None, "mesh": None})
                continue
            canon, centre, scale = normalize_to_unit_cube(o.vertices)
            canon = canon * ([stretch, 1.0, 1.0] if k % 2 else 1.0)
            to_local = np.eye(4)
            to_local[:3, :3] /= scale
            to_local[:3, 3] = centre
            t = st.matrix() @ rec.wrd2cam_rect @ o.transform @ to_local
            name = f"objects/{k:03d}.ply"
            (out / uid / "objects").mkdir(parents=True, exist_ok=True)
            trimesh.Trimesh(canon, o.faces, process=False).export(out / uid / name)
            objects.append({**entry, "status": "ok", "error": None, "mesh": name, "transform": t.tolist(),
                            "corners": transform_points(t, aabb_corners(canon.min(0), canon.max(0))).tolist()})
        pred = {"uid": uid, "split": "test", "inputs": {"depth": "gt", "masks": "gt", "layout": "gt"},
                "method": "pixarmesh", "checkpoint": "hand-made", "seconds": 1.5,
                "normalization": {"centre": st.centre.tolist(), "scale": st.scale, "yaw": st.yaw}, "objects": objects}
        (out / uid / "prediction.json").write_text(json.dumps(pred))


@pytest.fixture(scope="module")
def eval_data(toy_world, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval_data") / "released"
    write_toy_eval_data(toy_world, out, points=600)
    return out


def test_our_layout_and_the_official_layout_score_identically(toy_world, eval_data, tmp_path):
    write_predictions(toy_world, tmp_path / "ours", stretch=1.4, fail_first=True)
    write_official_layout(tmp_path / "ours", toy_world, tmp_path / "official")
    names = sorted(p.name for p in (tmp_path / "official").iterdir())
    uid = PackedReader(toy_world).object_table("test")["uid"][0]
    assert f"{uid}.glb" in names and not any(n.endswith("_0.ply") for n in names)  # object 0 failed: no file
    ours = evaluate_predictions(tmp_path / "ours", toy_world, SMALL, eval_data=eval_data)
    official = evaluate_predictions(read_official(tmp_path / "official"), toy_world, SMALL, eval_data=eval_data)
    for key in METRICS:
        assert _get(official, key) == pytest.approx(_get(ours, key), rel=1e-6, abs=1e-9), key
    assert ours["object"]["failed"] == 1 and ours["object"]["f_score"] < 90  # not a trivial perfect score
    assert ours["protocol"]["box_iou"] == official["protocol"]["box_iou"] == "aligned"
    assert official["protocol"]["pred_layout"] == "official"
    assert official["failures"] == {"no object file": 1}  # the failed object's missing file is named
    assert ours["failures"] == {"hit the token cap": 1}


def test_eval_data_gt_and_packed_gt_differ_when_the_meshes_differ(toy_world, eval_data, tmp_path):
    import shutil

    write_predictions(toy_world, tmp_path / "pred")
    packed = evaluate_predictions(tmp_path / "pred", toy_world, SMALL)
    same = evaluate_predictions(tmp_path / "pred", toy_world, SMALL, eval_data=eval_data)
    # the undecimated meshes are the packed ones subdivided: the same surface scores the same way
    assert same["object"]["f_score"] > 70 and packed["object"]["f_score"] > 70
    assert same["scene"]["f_score_loose"] == 100.0 and same["scene"]["cd"] < 2e-2
    changed = tmp_path / "changed"
    shutil.copytree(eval_data, changed)
    for ply in (changed / "3D-FUTURE-model-ply").glob("*.ply"):  # every undecimated mesh stretched along x
        m = trimesh.load(ply, process=False)
        m.vertices[:, 0] *= 1.8
        m.export(ply)
    other = evaluate_predictions(tmp_path / "pred", toy_world, SMALL, eval_data=changed)
    assert other["object"]["f_score"] < packed["object"]["f_score"] - 10
    assert other["object"]["cd"] > 2 * packed["object"]["cd"]
    assert "GT: the packed dataset's meshes" in protocol_line(packed["protocol"])
    assert f"GT: the evaluation data {changed} (undecimated meshes" in protocol_line(other["protocol"])
    assert other["protocol"]["gt_source"] == str(changed) and packed["protocol"]["gt_source"] == "packed"


def test_missing_gt_files_are_counted_named_and_not_fatal(toy_world, eval_data, tmp_path):
    import shutil

    write_predictions(toy_world, tmp_path / "pred")
    broken = tmp_path / "broken"
    shutil.copytree(eval_data, broken)
    reader = PackedReader(toy_world)
    uid = reader.object_table("test")["uid"][0]
    model = reader.object_table("test")["model_ids"][0][0]
    (broken / "3D-FUTURE-model-ply" / f"{model}.ply").unlink()
    (broken / "ar-eval-gt-undecimated" / "bboxes" / f"{uid}.npz").unlink()
    np.savez(broken / "ar-eval-gt-undecimated" / "pcds" / f"{uid}.npz", points=np.zeros((3, 3)))
    full = evaluate_predictions(tmp_path / "pred", toy_world, SMALL, eval_data=eval_data)
    res = evaluate_predictions(tmp_path / "pred", toy_world, SMALL, eval_data=broken)
    uses = sum(m == model for row in reader.object_table("test")["model_ids"] for m in row)
    assert res["protocol"]["gt_missing"] == {"GT object mesh missing": uses, "GT scene points unreadable": 1}
    assert res["object"]["count"] == full["object"]["count"] - uses
    assert res["scene"]["count"] == 0 and res["layout"]["box_iou"] is None  # its only scene: points unreadable
    line = protocol_line(res["protocol"])
    assert f"NOT scored for {uses} x GT object mesh missing, 1 x GT scene points unreadable" in line
    # boxes missing while the points are there: the scene is scored, its box IoU is not
    np.savez(broken / "ar-eval-gt-undecimated" / "pcds" / f"{uid}.npz",
             pcds=np.load(eval_data / "ar-eval-gt-undecimated" / "pcds" / f"{uid}.npz")["pcds"])
    res = evaluate_predictions(tmp_path / "pred", toy_world, SMALL, eval_data=broken)
    assert res["protocol"]["gt_missing"]["GT boxes missing"] == 1
    assert res["scene"]["count"] == 1 and res["layout"]["box_iou"] is None


def test_cli_scores_the_official_layout_against_the_eval_data(toy_world, eval_data, tmp_path):
    write_predictions(toy_world, tmp_path / "ours")
    write_official_layout(tmp_path / "ours", toy_world, tmp_path / "official")
    rc = main(["eval", "--pred", str(tmp_path / "official"), "--pred-layout", "official", "--eval-data", str(eval_data),
               "--data", str(toy_world), "--out", str(tmp_path / "ev"), "eval.points_per_mesh=600", "eval.fit_points=300",
               "eval.restarts=4", "eval.object_steps=20", "eval.scene_steps=20", "eval.min_mask_area=0"])
    assert rc == 0
    m = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert m["protocol"]["gt_source"] == str(eval_data) and m["protocol"]["pred_layout"] == "official"
    assert m["protocol"]["object_subset"] == "test_obj_sub_100.jsonl (eval data)"
    assert m["object"]["f_score"] > 70 and m["method"] == "official (official layout)"
    table = (tmp_path / "ev" / "table.md").read_text()
    assert "| official (official layout) |" in table and f"GT: the evaluation data {eval_data}" in table


def test_a_folder_of_one_level_is_scored_at_that_level_only(toy_world, eval_data, tmp_path, capsys):
    # the official code writes object files and scene files into different folders: each folder alone
    # must not score the other level as all failed
    write_predictions(toy_world, tmp_path / "ours")
    write_official_layout(tmp_path / "ours", toy_world, tmp_path / "objects")
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    for glb in (tmp_path / "objects").glob("*.glb"):
        glb.rename(scenes / glb.name)
    args = ["--pred-layout", "official", "--eval-data", str(eval_data), "--data", str(toy_world),
            "eval.points_per_mesh=600", "eval.fit_points=300", "eval.restarts=4", "eval.object_steps=20",
            "eval.scene_steps=20", "eval.min_mask_area=0"]

    def run(pred, out, *levels):
        return main(["eval", "--pred", str(pred), "--out", str(tmp_path / out), *levels, *args])

    assert run(tmp_path / "objects", "e0") == 2  # both levels asked of a folder of object files
    err = capsys.readouterr().err
    assert "no {uid}.glb scene file" in err and "pass --levels object" in err and not (tmp_path / "e0").exists()
    assert run(tmp_path / "objects", "eo", "--levels", "object") == 0
    obj = json.loads((tmp_path / "eo" / "metrics.json").read_text())
    assert obj["protocol"]["levels"] == ["object"] and obj["scene"]["count"] == 0 and obj["scene"]["failed"] == 0
    assert obj["object"]["count"] > 0 and obj["object"]["failed"] == 0
    assert "levels scored: object;" in (tmp_path / "eo" / "table.md").read_text()
    assert run(scenes, "es", "--levels", "scene") == 0
    sc = json.loads((tmp_path / "es" / "metrics.json").read_text())
    assert sc["protocol"]["levels"] == ["scene"] and sc["object"]["count"] == 0 and sc["scene"]["failed"] == 0
    assert sc["scene"]["count"] == 1 and sc["scene"]["f_score_loose"] == 100.0
    assert run(scenes, "e1") == 2
    assert "no {uid}_{obj}.ply object file" in capsys.readouterr().err


def test_official_rule_drops_the_failed_objects_from_the_same_rows(toy_world, eval_data, tmp_path):
    write_predictions(toy_world, tmp_path / "pred", stretch=1.4, fail_first=True)
    res = evaluate_predictions(tmp_path / "pred", toy_world, SMALL, eval_data=eval_data)
    kept = [r for r in res["per_object"] if not r["failed"]]
    assert res["object"]["failed"] == 1 and len(kept) == res["object"]["count"] - 1
    assert res["official_rule"]["object"]["count"] == len(kept)
    assert res["official_rule"]["object"]["f_score"] == pytest.approx(np.mean([r["f_score"] for r in kept]))
    assert res["official_rule"]["object"]["f_score"] > res["object"]["f_score"]  # the failure's 0 left out
    dropped = evaluate_predictions(tmp_path / "pred", toy_world, EvalConfig(**{**SMALL.__dict__, "skip_failed": True}),
                                   eval_data=eval_data)
    assert dropped["object"]["f_score"] == pytest.approx(res["official_rule"]["object"]["f_score"])


def test_the_undecimated_mesh_cache_is_bounded_and_least_recently_used(monkeypatch):
    import pixarmesh.eval.evaluate as ev

    reads = []

    class Data:
        root = "released"

        def gt_mesh(self, model_id):
            reads.append(model_id)
            return np.zeros((100, 3)), np.zeros((10, 3), np.int64)  # 2,400 + 240 bytes

    monkeypatch.setattr(ev, "MESH_CACHE_BYTES", 3 * 2640)
    gt = ev._EvalDataGT(None, Data())

    def get(m):
        return gt.object_mesh(ev.GTObject(0, 0, None, None, None, 0, 0, m))

    for m in "abcab":
        get(m)
    assert reads == list("abc")  # a and b came from the cache
    get("d")  # over three meshes: c, the least recently used, is dropped
    assert list(gt._meshes) == ["a", "b", "d"] and gt._cached_bytes == 3 * 2640
    get("c")
    get("b")
    assert reads == list("abcdc")


def test_the_inference_index_reads_only_the_run_subset_and_names_what_is_missing(toy_world, eval_data, tmp_path):
    import shutil

    from pixarmesh.data.dataset import ObjectDataset
    from pixarmesh.data.eval_data import EvalDataReader
    from pixarmesh.infer.loading import inference_config

    broken = tmp_path / "broken"
    shutil.copytree(eval_data, broken)
    uid = PackedReader(toy_world).object_table("test")["uid"][0]
    (broken / "depth_pro_aligned_npy" / f"{uid}.npy").unlink()
    cfg = inference_config(None, toy_world, "pred", "pred")
    reader = EvalDataReader(toy_world, broken)
    outside = ObjectDataset(cfg, "test", train=False, targets=False, reader=reader, uids=[])
    assert outside.items == [] and dict(outside.skipped) == {}  # the image is not in the run: never read
    inside = ObjectDataset(cfg, "test", train=False, targets=False, reader=reader, uids=[uid])
    assert inside.items == [] and dict(inside.skipped) == {"aligned depth missing": 1}
    whole = ObjectDataset(cfg, "test", train=False, targets=False, reader=EvalDataReader(toy_world, eval_data),
                          uids=[uid])
    assert whole.items and not whole.skipped.get("bad image")
