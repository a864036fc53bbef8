"""The demo's guard against stale runs, and its comparison of the model with the same-information baseline."""

from __future__ import annotations

import json

from pixarmesh.demo import STAMP, _clear_stale_runs, compare_to_baseline, demo_stamp, verdict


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


def run(method, cd, f, inputs="gt"):
    """A metrics.json run with one CD and one F-score for every compared row."""
    return {"method": method, "inputs": {"depth": inputs, "masks": inputs, "layout": "pred"},
            "object": {"cd": cd, "f_score": f}, "scene": {"cd": cd, "cd_s": cd, "f_score": f},
            "layout": {"box_iou": f / 100}}


def test_comparison_counts_lower_is_better_metrics_the_right_way():
    rows = compare_to_baseline({"runs": [run("pixarmesh", 0.1, 50.0), run("baseline_no_classes", 0.2, 60.0)]})
    better = {name: b for _, name, _, _, b in rows}
    assert better == {"object.cd": True, "object.f_score": False, "scene.cd": True, "scene.cd_s": True,
                      "scene.f_score": False, "layout.box_iou": False}


def test_the_verdict_judges_the_model_against_the_same_information_baseline_on_both_inputs():
    # on both inputs the model beats the no-classes baseline on every row and the oracle on none; the
    # runs of the other inputs are decoys that would flip the verdict if the inputs were mixed up
    metrics = {"runs": [run("pixarmesh", 0.2, 50.0, "pred"), run("pixarmesh", 0.1, 70.0, "gt"),
                        run("baseline", 0.15, 60.0, "pred"), run("baseline", 0.05, 80.0, "gt"),
                        run("baseline_no_classes", 0.3, 40.0, "pred"), run("baseline_no_classes", 0.15, 60.0, "gt")]}
    fair = compare_to_baseline(metrics)
    assert [(inputs, b) for inputs, _, _, b, _ in fair] == [("pred depth, pred masks", 0.3), ("pred depth, pred masks", 40.0)] \
        + [("pred depth, pred masks", x) for x in (0.3, 0.3, 40.0, 0.4)] \
        + [("gt depth, gt masks", x) for x in (0.15, 60.0, 0.15, 0.15, 60.0, 0.6)]
    assert all(better for *_, better in fair)
    assert not any(better for *_, better in compare_to_baseline(metrics, "baseline"))
    lines = verdict(metrics)
    assert lines[-1] == ("The model beats the same-information baseline on 12 of 12 comparisons, "
                         "and the oracle baseline (GT classes) on 0 of 12.")
    assert sum("[better]" in line for line in lines) == 12 and not any("NOT better" in line for line in lines)


def test_the_verdict_counts_a_loss_to_the_same_information_baseline():
    metrics = {"runs": [run("pixarmesh", 0.1, 50.0), run("baseline_no_classes", 0.2, 60.0), run("baseline", 0.3, 40.0)]}
    lines = verdict(metrics)
    assert lines[-1].startswith("The model beats the same-information baseline on 3 of 6 comparisons")
    assert lines[-1].endswith("the oracle baseline (GT classes) on 6 of 6.")
    assert [line.split()[6] for line in lines[1:-1] if "NOT better" in line] == \
        ["object.f_score", "scene.f_score", "layout.box_iou"]
