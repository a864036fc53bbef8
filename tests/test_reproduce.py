"""`pixarmesh reproduce table1` on the toy-derived evaluation data, on the CPU with a reduced protocol."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from pixarmesh.config import load_config
from pixarmesh.data.toy.eval_data import write_toy_eval_data
from pixarmesh.reproduce import PAPER, reproduce_table1
from pixarmesh.schema import EvalConfig

REPO = Path(__file__).resolve().parents[1]
os.environ["PIXARMESH_NO_PROGRESS"] = "1"
SMALL = EvalConfig(points_per_mesh=400, fit_points=200, restarts=2, object_steps=10, scene_steps=10, min_mask_area=0)


@pytest.fixture(scope="module")
def tiny_run(processed_toy_world, tmp_path_factory):
    from pixarmesh.train.trainer import train

    run = tmp_path_factory.mktemp("reproduce") / "run"
    cfg = load_config(REPO / "configs/toy/tiny.yaml", [
        f"data.root={processed_toy_world}", "data.num_workers=0", f"train.run_dir={run}", "train.max_steps=2",
        "train.global_batch_size=2", "train.micro_batch_size=2", "train.val_every=0", "train.save_every=1000",
        "train.warmup_steps=1"])
    train(cfg)
    return run


def test_reproduce_table1_fills_every_row_names_gt_inputs_protocol_and_resumes(processed_toy_world, tiny_run, tmp_path):
    ed = tmp_path / "released"
    write_toy_eval_data(processed_toy_world, ed, points=300)
    out = tmp_path / "table1"
    res = reproduce_table1(str(tiny_run), str(processed_toy_world), str(ed), out, SMALL, max_new_tokens=30)
    rows = {line.split(" | ")[0][2:]: line for line in (out / "table1.md").read_text().splitlines()
            if line.startswith("| PixARMesh") or line.startswith("| Difference")}
    assert list(rows) == ["PixARMesh-EdgeRunner (ours, failures scored)",
                          "PixARMesh-EdgeRunner (ours, official rule: failed dropped)", "PixARMesh-EdgeRunner (paper)",
                          "Difference (failures scored - paper)", "Difference (official rule - paper)"]
    for name in ("PixARMesh-EdgeRunner (ours, failures scored)", "PixARMesh-EdgeRunner (paper)",
                 "Difference (failures scored - paper)"):
        assert "—" not in rows[name], rows[name]  # every cell filled
    m = json.loads((out / "metrics.json").read_text())
    assert m["gt_source"] == str(ed) and m["paper"] == PAPER["edgerunner"] and m["reduced_protocol"] is True
    assert m["protocol"]["points_per_mesh"] == 400
    assert m["inputs"]["object"] == {"depth": "pred", "masks": "gt", "layout": "gt", "source": "eval-data",
                                     "eval_data": str(ed)}
    assert m["inputs"]["scene"]["masks"] == "pred"
    # the layout table's box IoU comes from GT-mask runs (paper: "we use ground-truth instance masks"),
    # with the aligned depth and with GT depth; Table 1's scene columns from the Grounded-SAM run
    assert m["inputs"]["layout"]["masks"] == "gt" and m["inputs"]["layout"]["depth"] == "pred"
    assert m["inputs"]["layout_gt_depth"] == {"depth": "gt", "masks": "gt", "layout": "pred"}
    assert m["ours"]["box_iou"] == pytest.approx(100 * m["runs"]["layout"]["layout"]["box_iou"])
    assert m["ours"]["box_iou_gt_depth"] == pytest.approx(100 * m["runs"]["layout_gt_depth"]["layout"]["box_iou"])
    assert m["ours"]["scene_f"] == pytest.approx(m["runs"]["scene"]["scene"]["f_score"])
    assert m["difference"]["object_f"] == pytest.approx(m["ours"]["object_f"] - 82.27)
    assert m["ours"]["object_f"] == pytest.approx(m["runs"]["object"]["object"]["f_score"])
    # the official scripts' rule, from the same evaluations: failed objects and scenes left out
    assert m["ours_official_rule"]["object_f"] == m["runs"]["object"]["official_rule"]["object"]["f_score"]
    assert m["ours_official_rule"]["faces"] == m["ours"]["faces"] and m["rule"] == "failures scored"
    assert "leave failed or missing predictions out of the averages" in (out / "table1.md").read_text()
    assert m["runs"]["object"]["protocol"]["gt_source"] == str(ed)
    text = (out / "table1.md").read_text()
    assert "REDUCED protocol" in text and f"GT: the evaluation data {ed}" in text
    assert "object: PixARMesh (aligned Depth Pro depth, GT masks, GT layout)" in text
    assert r"\begin{tabular}" in (out / "table1.tex").read_text()
    stamp = (out / "eval_scene" / "metrics.json").stat().st_mtime_ns
    again = reproduce_table1(str(tiny_run), str(processed_toy_world), str(ed), out, SMALL, max_new_tokens=30)
    assert again["ours"] == res["ours"]
    assert (out / "eval_scene" / "metrics.json").stat().st_mtime_ns == stamp  # the evaluation was reused
    assert json.loads((out / "infer_scene" / "summary.json").read_text())["images"]["skipped"] == 1


def test_an_evaluation_is_redone_when_the_eval_data_or_the_split_change(tmp_path, monkeypatch):
    # a stale reuse would report the old metrics (and the old "NOT scored for ... missing" line) after
    # a GT file is fixed; the split the predictions were made on is the split scored
    import pixarmesh.eval.report as report
    from pixarmesh.reproduce import _evaluate

    calls = []

    def fake_run_eval(preds, data, out, cfg, **kw):
        calls.append(kw["split"])
        out.mkdir(parents=True, exist_ok=True)
        (out / "metrics.json").write_text(json.dumps({"n": len(calls)}))
        return {"n": len(calls), "table": ""}

    monkeypatch.setattr(report, "run_eval", fake_run_eval)
    pred, ed, out = tmp_path / "pred", tmp_path / "released", tmp_path / "eval"
    (pred / "a").mkdir(parents=True)
    (pred / "a" / "prediction.json").write_text("{}")
    (ed / "ar-eval-gt-undecimated" / "bboxes").mkdir(parents=True)
    box = ed / "ar-eval-gt-undecimated" / "bboxes" / "a.npz"
    box.write_bytes(b"x")
    args = ("data", str(ed), out, EvalConfig(), "scene", None)
    assert _evaluate(pred, *args) == {"n": 1}
    assert _evaluate(pred, *args) == {"n": 1}  # unchanged: reused
    box.unlink()
    assert _evaluate(pred, *args) == {"n": 2}  # a GT file removed: scored again
    assert _evaluate(pred, *args, split="val") == {"n": 3}
    assert calls == ["test", "test", "val"]


def _hub_snapshot(cache: Path, repo: str, commit: str, seed: int) -> Path:
    """A released PixARMesh-EdgeRunner checkpoint (tiny) as huggingface_hub caches it: snapshots/<commit>/ + refs/main."""
    from tests.models.official_format import TINY_PRESET, official_checkpoint

    base = cache / f"models--{repo.replace('/', '--')}"
    snap = base / "snapshots" / commit
    official_checkpoint(snap, s=TINY_PRESET, seed=seed)
    (base / "refs").mkdir(exist_ok=True)
    (base / "refs" / "main").write_text(commit)
    return snap


@pytest.fixture
def hub_cache(tmp_path, monkeypatch):
    import huggingface_hub.constants as hc

    cache = tmp_path / "hf_cache"
    cache.mkdir()
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf_home"))
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setattr(hc, "HF_HUB_CACHE", str(cache))  # read once when huggingface_hub is imported
    return cache


def test_reproduce_imports_a_hub_id_into_out_and_reuses_it(processed_toy_world, hub_cache, tmp_path, capsys):
    from pixarmesh.cli import main

    snap = _hub_snapshot(hub_cache, "someone/pixarmesh-er-tiny", "1" * 40, seed=1)
    ed = tmp_path / "released"
    write_toy_eval_data(processed_toy_world, ed, points=300)
    out = tmp_path / "table1"
    args = ["reproduce", "table1", "--checkpoint", "someone/pixarmesh-er-tiny", "--data", str(processed_toy_world),
            "--eval-data", str(ed), "--out", str(out), "--config", str(REPO / "configs/toy/tiny.yaml"),
            "--device", "cpu", "--max-new-tokens", "30", "eval.points_per_mesh=400", "eval.fit_points=200",
            "eval.restarts=2", "eval.object_steps=10", "eval.scene_steps=10", "eval.min_mask_area=0"]
    assert main(args) == 0, capsys.readouterr().err
    report = json.loads((out / "imported" / "import_report.json").read_text())
    assert report["variant"] == "edgerunner" and Path(report["sources"]["decoder"]) == snap  # from model_type shape-opt
    m = json.loads((out / "metrics.json").read_text())
    assert m["checkpoint"] == "someone/pixarmesh-er-tiny" and m["run_dir"] == str(out / "imported")
    assert m["tokenizer"] == "edgerunner" and m["devices"] == ["cpu"]
    summary = json.loads((out / "infer_object" / "summary.json").read_text())
    assert summary["checkpoint"] == str(out / "imported") and summary["images"]["done"] == 1
    assert summary["decoding"]["decode_constraint"] == "official"  # the released model's switches came along
    weights = out / "imported" / "checkpoints" / "last" / "model.safetensors"
    before = weights.stat().st_mtime_ns
    assert main(args) == 0  # resumed: the import and every image reused
    assert weights.stat().st_mtime_ns == before
    assert json.loads((out / "infer_scene" / "summary.json").read_text())["images"]["skipped"] == 1


def test_an_import_is_redone_only_for_another_source_and_the_variant_must_be_known(hub_cache, tmp_path):
    from pixarmesh.models.weights import WeightLoadError
    from pixarmesh.reproduce import resolve_checkpoint

    tiny = REPO / "configs/toy/tiny.yaml"
    _hub_snapshot(hub_cache, "someone/er", "1" * 40, seed=1)
    out = tmp_path / "out"
    run = Path(resolve_checkpoint("someone/er", out, config=tiny))
    weights = run / "checkpoints" / "last" / "model.safetensors"
    first = weights.read_bytes()
    stamp = weights.stat().st_mtime_ns
    assert resolve_checkpoint("someone/er", out, config=tiny) == str(run) and weights.stat().st_mtime_ns == stamp
    assert resolve_checkpoint(str(run), tmp_path / "elsewhere") == str(run)  # a run dir of ours is used as it is
    _hub_snapshot(hub_cache, "someone/er", "2" * 40, seed=5)  # a new revision of the same hub id
    assert resolve_checkpoint("someone/er", out, config=tiny) == str(run)
    assert weights.read_bytes() != first  # imported again, from the new snapshot
    cfg_path = hub_cache / "models--someone--er" / "snapshots" / ("2" * 40) / "config.json"
    cfg_path.write_text(json.dumps({**json.loads(cfg_path.read_text()), "model_type": "mystery"}))
    with pytest.raises(WeightLoadError, match=r"model_type 'mystery' in .*config.json\); pass --variant, one of: edgerunner"):
        resolve_checkpoint("someone/er", tmp_path / "o2", config=tiny)
    cfg_path.unlink()
    with pytest.raises(WeightLoadError, match="no config.json model_type in .*; pass --variant"):
        resolve_checkpoint("someone/er", tmp_path / "o2", config=tiny)
    from pixarmesh.reproduce import _variant_of

    for model_type, variant in (("shape-opt", "edgerunner"), ("opt", "edgerunner"), ("bpt", "bpt")):
        cfg_path.write_text(json.dumps({"model_type": model_type}))
        assert _variant_of("someone/er", cfg_path.parent, None) == variant
    cfg_path.unlink()
    with pytest.raises(WeightLoadError, match="unknown variant 'meshgpt'; known: edgerunner"):
        resolve_checkpoint("someone/er", tmp_path / "o2", variant="meshgpt", config=tiny)
    with pytest.raises(WeightLoadError, match="huggingface-cli download someone/missing"):
        resolve_checkpoint("someone/missing", tmp_path / "o2")
    assert not (tmp_path / "o2").exists()


def _outputs(folder: Path) -> dict:
    """Every file under `folder` by relative path: bytes, or prediction.json without its timing."""
    files = {}
    for p in sorted(q for q in folder.rglob("*") if q.is_file() and q.name != "summary.json"):
        if p.name == "prediction.json":
            files[str(p.relative_to(folder))] = {k: v for k, v in json.loads(p.read_text()).items() if k != "seconds"}
        else:
            files[str(p.relative_to(folder))] = p.read_bytes()
    return files


def test_two_processes_write_what_one_process_writes(processed_toy_world, tiny_run, tmp_path):
    import torch

    from pixarmesh.data.front3d import PackedReader
    from pixarmesh.infer.commands import infer
    from pixarmesh.reproduce import infer_on_devices

    subset = tmp_path / "subset.jsonl"  # three images: two in the first process, one in the second
    subset.write_text("".join(json.dumps({"image_id": u}) + "\n"
                              for u in PackedReader(processed_toy_world).object_table("train")["uid"][:3]))
    kw = dict(checkpoint=str(tiny_run), data=str(processed_toy_world), split="train", subset=str(subset), depth="gt",
              masks="gt", layout="pred", max_new_tokens=30)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the thread count each of the two processes gets (max(1, 1 // 2))
    try:
        one = infer(**kw, out=str(tmp_path / "one"), device="cpu")
        two = infer_on_devices(["cpu", "cpu"], **kw, out=str(tmp_path / "two"))
    finally:
        torch.set_num_threads(threads)
    a, b = _outputs(tmp_path / "one"), _outputs(tmp_path / "two")
    assert a.keys() == b.keys() and a == b
    preds = [v for k, v in a.items() if k.endswith("prediction.json")]
    assert len(preds) == one["images"]["selected"] == 3
    assert any(o["corners"] is not None for p in preds for o in p["objects"])  # generated poses compared
    # every image was made by the two processes; the last pass only wrote the run's summary
    assert two["images"] == {**one["images"], "done": 0, "skipped": 3}
    assert two["objects"] == one["objects"] and two["faces_per_scene"] == one["faces_per_scene"]
    # a finished folder starts no processes: a device that could not run is never used
    again = infer_on_devices(["cpu", "cuda:0" if not torch.cuda.is_available() else "cpu"], **kw,
                             out=str(tmp_path / "two"))
    assert again["images"] == two["images"] and _outputs(tmp_path / "two") == b


def test_a_failed_device_process_is_named_and_the_other_images_are_kept(processed_toy_world, tiny_run, tmp_path,
                                                                        capsys):
    from pixarmesh.cli import main
    from pixarmesh.data.front3d import PackedReader
    from pixarmesh.reproduce import InferenceWorkerError, infer_on_devices

    # a device this machine lacks is refused before anything runs
    assert main(["reproduce", "table1", "--checkpoint", str(tiny_run), "--data", str(processed_toy_world),
                 "--eval-data", str(tmp_path), "--out", str(tmp_path / "never"), "--devices", "cpu,cuda:7"]) == 2
    assert "--device cuda:7: this machine has" in capsys.readouterr().err and not (tmp_path / "never").exists()
    import torch

    if torch.cuda.is_available():
        pytest.skip("needs a machine where a CUDA device fails to start")
    out = tmp_path / "pred"
    with pytest.raises(InferenceWorkerError, match=r"the process on cuda:0 \(exit code 1\) failed.*rerun the same"):
        infer_on_devices(["cpu", "cuda:0"], checkpoint=str(tiny_run), data=str(processed_toy_world), out=str(out),
                         split="train", depth="gt", masks="gt", layout="pred", max_new_tokens=5)
    done = sorted(p.parent.name for p in out.glob("*/prediction.json"))
    uids = list(PackedReader(processed_toy_world).object_table("train")["uid"])
    assert done == sorted(uids[0::2]) and not (out / "summary.json").exists()  # the cpu shard's images, kept
