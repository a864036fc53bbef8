"""The paper's tables from evaluation results: markdown for the terminal and README, LaTeX for papers.

Table 1 (main): scene CD, CD-S, F-score and object CD, F-score, CD shown x10^3. Beside it the
layout (box IoU %), face-count (|F|, |V| per scene), runtime (seconds per scene) and, when runs with
different GT inputs are given, the error-analysis rows (which inputs were ground truth). The protocol
line under each table says which settings produced the numbers (a CPU run may use fewer points and
restarts than the paper's), whether failed objects were dropped from the averages, which GT was used
(the packed dataset's or the released evaluation data) and which GT files were missing.
"""

from __future__ import annotations

__all__ = ["run_label", "markdown_tables", "latex_main_table", "protocol_line"]


def _f(value, scale: float = 1.0, digits: int = 2) -> str:
    return "—" if value is None else f"{value * scale:.{digits}f}"


def run_label(run: dict) -> str:
    """e.g. "PixARMesh (pred depth, pred masks)"."""
    name = {"pixarmesh": "PixARMesh", "baseline": "Baseline, oracle (GT classes)",  # handed each object's GT class
            "baseline_no_classes": "Baseline (no classes)"}.get(run.get("method"), run.get("method", "?"))
    inputs = run.get("inputs") or {}
    released = {"depth": "aligned Depth Pro depth", "masks": "Grounded-SAM masks"}  # infer --eval-data
    parts = [f"GT {k}" if inputs.get(k) == "gt" else released[k] if inputs.get("source") == "eval-data" else f"pred {k}"
             for k in ("depth", "masks") if k in inputs]
    if inputs.get("layout") == "gt":
        parts.append("GT layout")
    if run.get("grow_boxes") is not None:
        parts.append("boxes grown to points")
    return f"{name} ({', '.join(parts)})" if parts else name


def protocol_line(protocol: dict) -> str:
    p = protocol
    skip = "failed objects DROPPED from the averages (reference rule)" if p.get("skip_failed") else \
        "failed objects scored, not dropped"
    subsets = " / ".join(p.get(k) or "the whole split" for k in ("object_subset", "scene_subset"))
    n_bad = p.get("gt_unreadable_images") or 0
    unreadable = f"; {n_bad} with GT the reader rejects, NOT scored" if n_bad else ""
    n_pred = p.get("pred_unreadable_images") or 0
    if n_pred:
        unreadable += f"; {n_pred} prediction file(s) unreadable, their objects scored as failed (see metrics.json)"
    levels = p.get("levels") or ["object", "scene"]
    scored = f"levels scored: {' and '.join(levels)}; " if len(levels) < 2 else ""
    small = (f"objects with masks under {p['min_mask_area']} px not scored" if p.get("min_mask_area")
             else "every visible object scored")
    return (f"Protocol: {p['points_per_mesh']} points per mesh, alignment {p['restarts']} restarts x "
            f"{p['object_steps']}/{p['scene_steps']} steps (object/scene) on {p['fit_points']} points, F-score at "
            f"{p['f_threshold']} (squared distance); {scored}{p['object_images']} object / {p['scene_images']} scene images "
            f"({subsets}{unreadable}); {small}; {skip}; {_gt_text(p)}.")


def _gt_text(p: dict) -> str:
    """Which GT was scored against, the box IoU rule, and the GT files missing (their items not scored)."""
    source = p.get("gt_source", "packed")
    gt = ("GT: the packed dataset's meshes" if source == "packed" else
          f"GT: the evaluation data {source} (undecimated meshes, scene points, boxes)")
    rule = ("box IoU of the aligned meshes' boxes (official rule)" if p.get("box_iou") == "aligned"
            else "box IoU of the placed boxes in metres")
    missing = p.get("gt_missing") or {}
    lost = "; NOT scored for " + ", ".join(f"{n} x {why}" for why, n in sorted(missing.items())) if missing else ""
    return f"{gt}, {rule}{lost}"


def _tables_protocol(runs: list[dict]) -> dict:
    """The first run's protocol, counting the unreadable prediction files of every run in the table."""
    return {**runs[0]["protocol"],
            "pred_unreadable_images": sum(r["protocol"].get("pred_unreadable_images") or 0 for r in runs)}


def markdown_tables(runs: list[dict]) -> str:
    lines = ["| Method | Scene CD (x10^3) ↓ | Scene CD-S (x10^3) ↓ | Scene F-Score (%) ↑ | Object CD (x10^3) ↓ | "
             "Object F-Score (%) ↑ | Box IoU (%) ↑ | Coverage (%) | |F| / scene | |V| / scene | s / scene |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        s, o = r["scene"], r["object"]
        lines.append(
            f"| {run_label(r)} | {_f(s['cd'], 1e3)} | {_f(s['cd_s'], 1e3)} | {_f(s['f_score'])} | {_f(o['cd'], 1e3)} | "
            f"{_f(o['f_score'])} | {_f(r['layout']['box_iou'], 100)} | {_f(r['coverage'], 100, 1)} | "
            f"{_f(r['faces_per_scene'], 1, 0)} | {_f(r['vertices_per_scene'], 1, 0)} | {_f(r['seconds_per_scene'], 1, 1)} |")
    if runs:
        lines += ["", protocol_line(_tables_protocol(runs))]
    return "\n".join(lines) + "\n"


def latex_main_table(runs: list[dict]) -> str:
    """Table 1 of the paper: scene-level CD, CD-S, F-Score | object-level CD, F-Score (CD x10^3)."""
    rows = []
    for r in runs:
        s, o = r["scene"], r["object"]
        label = run_label(r).replace("%", r"\%")
        rows.append(f"{label} & {_f(s['cd'], 1e3, 1)} & {_f(s['cd_s'], 1e3, 1)} & {_f(s['f_score'])} & "
                    f"{_f(o['cd'], 1e3)} & {_f(o['f_score'])} \\\\")
    protocol = protocol_line(_tables_protocol(runs)) if runs else ""
    return "\n".join([
        r"\begin{table*}[!ht]", r"\centering", r"\begin{tabular}{lccccc}", r"\toprule",
        r"\multirow{2}{*}{\textbf{Method}} & \multicolumn{3}{c}{\textbf{Scene-level}} & "
        r"\multicolumn{2}{c}{\textbf{Object-level}} \\",
        r"\cmidrule(lr){2-4} \cmidrule(lr){5-6}",
        r"& \textbf{CD ($\times 10^{-3}$, $\downarrow$)} & \textbf{CD-S ($\times 10^{-3}$, $\downarrow$)} & "
        r"\textbf{F-Score ($\%$, $\uparrow$)} & \textbf{CD ($\times 10^{-3}$, $\downarrow$)} & "
        r"\textbf{F-Score ($\%$, $\uparrow$)} \\",
        r"\midrule", *rows, r"\bottomrule", r"\end{tabular}",
        rf"\caption{{{protocol}}}", r"\label{tab:quantitative}", r"\end{table*}", ""])
