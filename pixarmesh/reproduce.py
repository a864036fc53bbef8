"""`pixarmesh reproduce table1`: the paper's Table 1 (and its layout, face-count and runtime tables) in one run.

    reproduce_table1(checkpoint, data, eval_data, out, cfg)

runs, on a checkpoint of ours (a run dir or any path `pixarmesh infer` takes) and the released
evaluation data (`pixarmesh.data.eval_data`), the paper's settings as the official `scripts/infer.py`
defines them:

- object level: GT layout, GT masks, the aligned Depth Pro depth, on `test_obj_sub_100`;
- scene level: predicted layout, Grounded-SAM masks, the aligned depth, on `test_scene`;
- scene level with GT depth (the layout table's "GT Depth" row);

each scored against the evaluation data (object level on the first, scene level on the others), and
writes `OUT/table1.md`, `OUT/table1.tex` and `OUT/metrics.json` with the paper's numbers beside ours
and the difference. Inference resumes image by image; an evaluation is reused when its predictions
and protocol are unchanged (`OUT/eval_*/stamp.json`). The protocol is `cfg` (the paper's by
default); a reduced one is stated in the tables. One process on one device.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

from pixarmesh.io import atomic_write_text
from pixarmesh.schema import EvalConfig

__all__ = ["PAPER", "SETTINGS", "reproduce_table1", "table1_rows"]

# The paper's reported numbers: Table 1 (tab:quantitative; CD x10^3, F-score %), the layout table
# (tab:layout; box IoU %, without and with GT depth), the face-count table (tab:face_count; per scene)
# and the runtime table (tab:runtime; 4.5 and 6.7 minutes per scene).
PAPER = {
    "edgerunner": {"scene_cd": 98.8, "scene_cd_s": 49.1, "scene_f": 33.55, "object_cd": 4.04, "object_f": 82.27,
                   "box_iou": 56.76, "box_iou_gt_depth": 70.37, "faces": 7110, "vertices": 4253,
                   "seconds": 270.0},
    "bpt": {"scene_cd": 98.4, "scene_cd_s": 47.6, "scene_f": 32.26, "object_cd": 4.57, "object_f": 80.30,
            "box_iou": 54.54, "box_iou_gt_depth": 65.01, "faces": 7506, "vertices": 4050, "seconds": 402.0},
}

# run name -> (subset file of the evaluation data, depth, masks, layout, level scored)
SETTINGS = {
    "object": ("test_obj_sub_100", "pred", "gt", "gt", "object"),
    "scene": ("test_scene", "pred", "pred", "pred", "scene"),
    "scene_gt_depth": ("test_scene", "gt", "pred", "pred", "scene"),
}

_COLUMNS = [  # (key, label, digits)
    ("scene_cd", "Scene CD (x10^3) ↓", 1), ("scene_cd_s", "Scene CD-S (x10^3) ↓", 1), ("scene_f", "Scene F-Score (%) ↑", 2),
    ("object_cd", "Object CD (x10^3) ↓", 2), ("object_f", "Object F-Score (%) ↑", 2), ("box_iou", "Box IoU (%) ↑", 2),
    ("box_iou_gt_depth", "Box IoU, GT depth (%) ↑", 2), ("faces", "|F| / scene", 0), ("vertices", "|V| / scene", 0),
    ("seconds", "s / scene", 1)]


def _predictions_digest(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.glob("*/prediction.json")):
        h.update(p.parent.name.encode() + hashlib.sha256(p.read_bytes()).digest())
    return h.hexdigest()


def _evaluate(pred: Path, data: str, eval_data: str, out: Path, cfg: EvalConfig, level: str, device) -> dict:
    """The eval summary of one inference run at one level, reused when predictions and protocol are unchanged."""
    from pixarmesh.eval.report import run_eval

    stamp = {"predictions": _predictions_digest(pred), "protocol": dataclasses.asdict(cfg),
             "eval_data": str(eval_data), "level": level}
    if (out / "stamp.json").is_file() and (out / "metrics.json").is_file():
        if json.loads((out / "stamp.json").read_text()) == stamp:
            return json.loads((out / "metrics.json").read_text())
    metrics = run_eval([pred], data, out, cfg, device=device, progress=False, eval_data=eval_data, levels=(level,))
    atomic_write_text(out / "stamp.json", json.dumps(stamp, indent=1))
    return {k: v for k, v in metrics.items() if k != "table"}


def _ours(runs: dict[str, dict]) -> dict:
    o, s, g = runs["object"], runs["scene"], runs["scene_gt_depth"]

    def scaled(x, k):
        return None if x is None else x * k

    return {"scene_cd": scaled(s["scene"]["cd"], 1e3), "scene_cd_s": scaled(s["scene"]["cd_s"], 1e3),
            "scene_f": s["scene"]["f_score"], "object_cd": scaled(o["object"]["cd"], 1e3),
            "object_f": o["object"]["f_score"], "box_iou": scaled(s["layout"]["box_iou"], 100),
            "box_iou_gt_depth": scaled(g["layout"]["box_iou"], 100), "faces": s["faces_per_scene"],
            "vertices": s["vertices_per_scene"], "seconds": s["seconds_per_scene"]}


def table1_rows(ours: dict, paper: dict, label: str) -> list[tuple[str, dict]]:
    """(row label, values by column key): ours, the paper's, and ours minus the paper's."""
    diff = {k: None if ours.get(k) is None else ours[k] - paper[k] for k in paper}
    return [(f"{label} (ours, this checkpoint)", ours), (f"{label} (paper)", paper), ("Difference (ours - paper)", diff)]


def _cell(x, digits: int) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def _markdown(rows: list[tuple[str, dict]], notes: list[str]) -> str:
    lines = ["| Row | " + " | ".join(c[1] for c in _COLUMNS) + " |", "|---" * (len(_COLUMNS) + 1) + "|"]
    lines += [f"| {name} | " + " | ".join(_cell(v.get(k), d) for k, _, d in _COLUMNS) + " |" for name, v in rows]
    return "\n".join(lines + [""] + [n + "\n" for n in notes])


def _latex(rows: list[tuple[str, dict]], notes: list[str]) -> str:
    keys = [c for c in _COLUMNS if c[0] in ("scene_cd", "scene_cd_s", "scene_f", "object_cd", "object_f")]
    body = [f"{name} & " + " & ".join(_cell(v.get(k), d) for k, _, d in keys) + r" \\" for name, v in rows]
    caption = " ".join(notes).replace("%", r"\%").replace("_", r"\_")
    return "\n".join([r"\begin{table*}[!ht]", r"\centering", r"\begin{tabular}{lccccc}", r"\toprule",
                      r"& \multicolumn{3}{c}{\textbf{Scene-level}} & \multicolumn{2}{c}{\textbf{Object-level}} \\",
                      r"\textbf{Method} & CD & CD-S & F-Score & CD & F-Score \\", r"\midrule", *body,
                      r"\bottomrule", r"\end{tabular}", rf"\caption{{{caption}}}", r"\end{table*}", ""])


def reproduce_table1(checkpoint: str, data: str, eval_data: str, out: str | Path, cfg: EvalConfig | None = None,
                     device: str | None = None, max_new_tokens: int | None = None, split: str = "test") -> dict:
    """Run the three inference settings and their evaluations; write the tables.

    Returns metrics.json's content plus `table` (table1.md's text). `cfg` None: the paper's protocol.
    """
    from pixarmesh.config import load_config
    from pixarmesh.eval.tables import protocol_line, run_label
    from pixarmesh.infer.commands import infer
    from pixarmesh.infer.loading import find_run_config

    out = Path(out)
    cfg = cfg or EvalConfig()
    tokenizer = load_config(find_run_config(checkpoint)).tokenizer.name
    runs = {}
    for name, (subset, depth, masks, layout, level) in SETTINGS.items():
        pred = out / f"infer_{name}"
        infer(checkpoint, data, str(pred), split, str(Path(eval_data) / f"{subset}.jsonl"), depth, masks, layout,
              max_new_tokens=max_new_tokens, device=device, eval_data=eval_data)
        runs[name] = _evaluate(pred, data, eval_data, out / f"eval_{name}", cfg, level, device)
    ours, paper = _ours(runs), PAPER[tokenizer]
    rows = table1_rows(ours, paper, f"PixARMesh-{'EdgeRunner' if tokenizer == 'edgerunner' else 'BPT'}")
    reduced = cfg != EvalConfig()
    notes = ["Runs: " + "; ".join(f"{n}: {run_label(runs[n])}" for n in runs) + ".",
             f"Object level: {protocol_line(runs['object']['protocol'])}",
             f"Scene level: {protocol_line(runs['scene']['protocol'])}"]
    if reduced:
        notes.append("A REDUCED protocol (not the paper's constants): the numbers are not comparable digit for digit.")
    metrics = {"checkpoint": str(checkpoint), "tokenizer": tokenizer, "gt_source": str(eval_data),
               "protocol": dataclasses.asdict(cfg), "reduced_protocol": reduced,
               "inputs": {n: runs[n]["inputs"] for n in runs}, "ours": ours, "paper": paper,
               "difference": rows[2][1], "runs": runs}
    table = _markdown(rows, notes)
    atomic_write_text(out / "table1.tex", _latex(rows, notes))
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=2))
    atomic_write_text(out / "table1.md", table)
    return {**metrics, "table": table}
