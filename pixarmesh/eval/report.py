"""`pixarmesh eval`: score prediction folders and write metrics.json, a markdown and a LaTeX table.

`metrics.json` holds, at the top level, the metrics of the first prediction folder (`object`, `scene`,
`layout`, `coverage`, `faces_per_scene`, `vertices_per_scene`, `seconds_per_scene`, `inputs`,
`grow_boxes`, `protocol`: with `gt_source` (the packed dataset or the evaluation-data folder),
`gt_missing`, `box_iou` and `pred_layout`), under `baseline` those of the baseline folder with the same
inputs (if any; the class baseline when there are several), under `baseline_no_classes` those of the
same-inputs `baseline --no-classes` folder (if any, with the same keys as `baseline`), and under `runs`
every folder's metrics; per-object and per-scene rows go to `details.json`.
"""

from __future__ import annotations

import json
from pathlib import Path

from pixarmesh.data.front3d import DataError
from pixarmesh.eval.evaluate import evaluate_predictions
from pixarmesh.eval.official import read_official
from pixarmesh.eval.tables import latex_main_table, markdown_tables
from pixarmesh.io import atomic_write_text
from pixarmesh.schema import EvalConfig

__all__ = ["run_eval", "summary_of"]

_DETAIL_KEYS = ("per_object", "per_scene")


def summary_of(run: dict) -> dict:
    return {k: v for k, v in run.items() if k not in _DETAIL_KEYS}


def run_eval(pred_dirs: list[str | Path], data_root: str | Path, out: str | Path, cfg: EvalConfig,
             baseline_dirs: list[str | Path] = (), split: str = "test", device=None, progress: bool = True,
             eval_data: str | Path | None = None, pred_layout: str = "ours",
             levels: tuple[str, ...] = ("object", "scene")) -> dict:
    """Evaluate every folder, write the reports under `out`, return the metrics.json content.

    `eval_data`: score against the released evaluation data instead of the packed dataset's GT;
    `pred_layout` "official": the `--pred` folders are in the official output layout (`eval.official`).
    """
    if not pred_dirs:
        raise ValueError("need at least one prediction folder")
    if pred_layout not in ("ours", "official"):
        raise ValueError(f"pred_layout must be 'ours' or 'official', got {pred_layout!r}")
    out = Path(out)
    preds = [read_official(d) if pred_layout == "official" else d for d in pred_dirs]
    for p in preds:
        if pred_layout == "official" and not p.images and not p.unreadable:
            raise DataError(f"{p.root}: no {{uid}}_{{obj}}.ply or {{uid}}.glb file, so nothing to score (pass a "
                            f"folder in the official output layout, or --pred-layout ours)")
    runs = [evaluate_predictions(d, data_root, cfg, split=split, device=device, progress=progress, eval_data=eval_data,
                                 levels=levels) for d in [*preds, *baseline_dirs]]
    main = summary_of(runs[0])
    baselines = [summary_of(r) for r in runs[len(pred_dirs):]]
    same = [b for b in baselines if b["inputs"] == main["inputs"]] or baselines
    same.sort(key=lambda b: b.get("method") != "baseline")  # the class baseline first, when there are several
    no_classes = [b for b in same if b.get("method") == "baseline_no_classes"]
    metrics = {**main, **({"baseline": same[0]} if same else {}),
               **({"baseline_no_classes": no_classes[0]} if no_classes else {}), "runs": [summary_of(r) for r in runs]}
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=2))
    atomic_write_text(out / "details.json", json.dumps(
        [{"predictions": r["predictions"], **{k: r[k] for k in _DETAIL_KEYS}} for r in runs], indent=1))
    table = markdown_tables([summary_of(r) for r in runs])
    atomic_write_text(out / "table.md", table)
    atomic_write_text(out / "table.tex", latex_main_table([summary_of(r) for r in runs]))
    return {**metrics, "table": table}
