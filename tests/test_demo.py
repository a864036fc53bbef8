"""The demo's guard against stale runs, and its model-versus-baseline comparison."""

from __future__ import annotations

import json

from pixarmesh.demo import STAMP, _clear_stale_runs, compare_to_baseline, demo_stamp


def test_runs_made_with_other_settings_are_cleared_and_current_ones_kept(tmp_path):
    (tmp_path / "stage1" / "checkpoints").mkdir(parents=True)
    (tmp_path / "notes.txt").write_text("mine")
    _clear_stale_runs(tmp_path)  # no stamp: runs of unknown settings go
    assert not (tmp_path / "stage1").exists() and (tmp_path / "notes.txt").exists()

    (tmp_path / "stage2").mkdir()
    (tmp_path / STAMP).write_text(json.dumps(demo_stamp()))
    _clear_stale_runs(tmp_path)  # current stamp: kept
    assert (tmp_path / "stage2").exists()

    old = {**demo_stamp(), "stage1": "0" * 64}
    (tmp_path / STAMP).write_text(json.dumps(old))
    _clear_stale_runs(tmp_path)
    assert not (tmp_path / "stage2").exists()


def test_stamp_follows_the_world():
    import pixarmesh.demo as demo

    before = demo_stamp()
    saved = dict(demo.DEMO_WORLD)
    try:
        demo.DEMO_WORLD["scenes"] += 1
        assert demo_stamp() != before
    finally:
        demo.DEMO_WORLD.clear()
        demo.DEMO_WORLD.update(saved)
    assert demo_stamp() == before


def test_comparison_counts_lower_is_better_metrics_the_right_way():
    def run(method, cd, f):
        return {"method": method, "inputs": {"depth": "gt", "masks": "gt", "layout": "pred"},
                "object": {"cd": cd, "f_score": f}, "scene": {"cd": cd, "cd_s": cd, "f_score": f},
                "layout": {"box_iou": f / 100}}

    rows = compare_to_baseline({"runs": [run("pixarmesh", 0.1, 50.0), run("baseline", 0.2, 60.0)]})
    better = {name: b for _, name, _, _, b in rows}
    assert better == {"object.cd": True, "object.f_score": False, "scene.cd": True, "scene.cd_s": True,
                      "scene.f_score": False, "layout.box_iou": False}
