"""`pixarmesh reproduce table1`: the paper's Table 1 (and its layout, face-count and runtime tables) in one run.

    reproduce_table1(checkpoint, data, eval_data, out, cfg)

runs, on a checkpoint of ours (a run dir or any path `pixarmesh infer` takes) and the released
evaluation data (`pixarmesh.data.eval_data`), the paper's settings as the official `scripts/infer.py`
defines them:

- object level: GT layout, GT masks, the aligned Depth Pro depth, on `test_obj_sub_100`;
- scene level: predicted layout, Grounded-SAM masks, the aligned depth, on `test_scene`;
- layout: predicted layout, GT masks, the aligned depth, on `test_scene`, and once more with GT
  depth (the layout table's rows: the paper scores box IoU with GT instance masks, "to isolate
  layout estimation from segmentation errors", and takes its "GT Depth" row the same way);

each scored against the evaluation data (object level on the first, scene level on the others), and
writes `OUT/table1.md`, `OUT/table1.tex` and `OUT/metrics.json` with the paper's numbers beside ours
and the difference. Inference resumes image by image; an evaluation is reused while its predictions,
protocol, packed dataset, split and evaluation-data files are unchanged (`OUT/eval_*/stamp.json`).
The protocol is `cfg` (the paper's by default); a reduced one is stated in the tables.

Checkpoint. A run dir of ours (anything `pixarmesh infer --checkpoint` takes) is used as it is. A
released checkpoint (an official-format folder or file, or a hub id in the local huggingface_hub
cache) is imported first (`pixarmesh.models.convert.import_weights`) into `OUT/imported/`, which a
later run reuses while it holds an import of the same source and variant. The variant is `variant`,
or the one whose mapping module lists the source's `config.json` `model_type` (`MODEL_TYPES`).

Devices. Each inference run is split across `devices`, one process per device (default: every
visible GPU, else the CPU alone): process i predicts the i-th of every n images into the same
resumable folder, then one more pass on the first device finds every image done and writes the
run's summary (a folder whose summary counts every image done starts no processes); the
evaluations run once, on the first device. Images are predicted one at a time
with the same samples in any process, so greedy decoding gives the same per-image outputs on one
process or many.

Failed objects. The official scripts (`scripts/eval_obj.py`, `scripts/eval_scene.py`) leave an
object without a predicted mesh, and a scene whose GLB cannot be sampled, out of their averages;
the paper's numbers are theirs. Our rule scores them as failures (`eval.skip_failed=false`). The
tables give both: the row "ours" under the configured rule and, when that rule scores failures, a
row under the official rule from the same evaluation, each with its difference to the paper.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import multiprocessing
from pathlib import Path

from pixarmesh.errors import UserError
from pixarmesh.io import atomic_write_text
from pixarmesh.schema import EvalConfig

__all__ = ["PAPER", "SETTINGS", "IMPORTED", "reproduce_table1", "table1_rows", "resolve_checkpoint", "default_devices",
           "infer_on_devices", "InferenceWorkerError"]

IMPORTED = "imported"  # OUT/imported/: the run dir a released checkpoint is imported into


class InferenceWorkerError(UserError):
    """An inference process of a multi-device run failed (its images are redone when the command is rerun)."""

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
    "layout": ("test_scene", "pred", "gt", "pred", "scene"),
    "layout_gt_depth": ("test_scene", "gt", "gt", "pred", "scene"),
}

_COLUMNS = [  # (key, label, digits)
    ("scene_cd", "Scene CD (x10^3) ↓", 1), ("scene_cd_s", "Scene CD-S (x10^3) ↓", 1), ("scene_f", "Scene F-Score (%) ↑", 2),
    ("object_cd", "Object CD (x10^3) ↓", 2), ("object_f", "Object F-Score (%) ↑", 2), ("box_iou", "Box IoU (%) ↑", 2),
    ("box_iou_gt_depth", "Box IoU, GT depth (%) ↑", 2), ("faces", "|F| / scene", 0), ("vertices", "|V| / scene", 0),
    ("seconds", "s / scene", 1)]


def _is_our_run(checkpoint: str) -> bool:
    from pixarmesh.models.weights import WeightLoadError, find_run_config

    if not Path(checkpoint).exists():
        return False
    try:
        find_run_config(checkpoint)
    except (FileNotFoundError, WeightLoadError):
        return False
    return True


def _variant_of(checkpoint: str, source: Path, variant: str | None) -> str:
    """`variant`, or the variant whose mapping module lists the source's config.json model_type."""
    from pixarmesh.models.convert import VARIANTS
    from pixarmesh.models.weights import WeightLoadError

    if variant is not None:
        return variant
    folder = source if source.is_dir() else source.parent
    model_type = None
    if (folder / "config.json").is_file():
        try:
            model_type = json.loads((folder / "config.json").read_text()).get("model_type")
        except (ValueError, AttributeError) as e:
            raise WeightLoadError(f"{folder / 'config.json'}: not a JSON object ({e})") from None
    found = [name for name, module in VARIANTS.items() if model_type in getattr(module, "MODEL_TYPES", ())]
    if len(found) != 1:
        seen = f"model_type {model_type!r} in {folder / 'config.json'}" if model_type else f"no config.json model_type in {folder}"
        raise WeightLoadError(f"{checkpoint}: cannot tell which released model this is ({seen}); "
                              f"pass --variant, one of: {', '.join(VARIANTS)}")
    return found[0]


def resolve_checkpoint(checkpoint: str, out: str | Path, variant: str | None = None, config: str | Path | None = None,
                       overrides: list[str] | tuple[str, ...] = ()) -> str:
    """A run dir `infer` loads: `checkpoint` itself when it is one of ours, else its import `OUT/imported/`
    (see the module docstring), reused while it holds an import of the same source and variant.

    `config` + `overrides`: the import's base config (data, tokenizer, image encoder; default: the paper's).
    """
    from pixarmesh.models.convert import REPORT, import_weights
    from pixarmesh.models.convert.source import resolve_source_dir

    if _is_our_run(checkpoint):
        return str(checkpoint)
    source = resolve_source_dir(checkpoint)  # a local path or the cached hub snapshot; WeightLoadError names the fix
    variant = _variant_of(checkpoint, source, variant)
    run = Path(out) / IMPORTED
    report = run / REPORT
    if report.is_file() and (run / "config.yaml").is_file():
        try:
            done = json.loads(report.read_text())
            same = done["variant"] == variant and Path(done["sources"]["decoder"]).resolve() == source.resolve()
        except (ValueError, KeyError, TypeError):
            same = False
        if same:
            return str(run)
    import_weights(variant, source, run, config=config, overrides=[*overrides, f"train.run_dir={run}"])
    return str(run)


def default_devices() -> list[str]:
    """Every visible CUDA device, else the CPU."""
    import torch

    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    return [f"cuda:{i}" for i in range(count)] or ["cpu"]


def _infer_shard(kwargs: dict, device: str, shard: tuple[int, int], threads: int) -> None:
    from pixarmesh.infer.commands import infer

    infer(**kwargs, device=device, shard=shard, threads=threads)


def _finished(out: str | Path) -> bool:
    """Whether the folder's summary counts every selected image done: a rerun then starts no processes
    (its one pass re-reads the images, and predicts any it does not find, in this process)."""
    from pixarmesh.infer.runner import SUMMARY_FILE

    try:
        images = json.loads((Path(out) / SUMMARY_FILE).read_text())["images"]
        return images["failed"] == 0 and images["done"] + images["skipped"] == images["selected"]
    except (OSError, ValueError, KeyError, TypeError):
        return False


def infer_on_devices(devices: list[str], **kwargs) -> dict:
    """`pixarmesh.infer.commands.infer(**kwargs)` split across `devices`, one process each (module
    docstring); returns the whole run's summary. One device, or a finished folder: in this process."""
    import torch

    from pixarmesh.infer.commands import infer

    if len(devices) > 1 and not _finished(kwargs["out"]):
        ctx = multiprocessing.get_context("spawn")  # CUDA cannot be used in a forked process
        threads = max(1, torch.get_num_threads() // len(devices))  # the CPU cores shared among the processes
        procs = [ctx.Process(target=_infer_shard, args=(kwargs, d, (i, len(devices)), threads))
                 for i, d in enumerate(devices)]
        for p in procs:
            p.start()
        for p in procs:
            p.join()
        failed = [f"{d} (exit code {p.exitcode})" for d, p in zip(devices, procs, strict=True) if p.exitcode != 0]
        if failed:
            raise InferenceWorkerError(f"inference into {kwargs['out']}: the process on {', '.join(failed)} failed "
                                       f"(its error is printed above); rerun the same command to resume")
    return infer(**kwargs, device=devices[0])  # after the shards: every image done, the run's summary written


def _predictions_digest(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.glob("*/prediction.json")):
        h.update(p.parent.name.encode() + hashlib.sha256(p.read_bytes()).digest())
    return h.hexdigest()


def _files_digest(folder: Path) -> str:
    """Digest of every file's relative path, size and modification time under `folder` (no content read)."""
    h = hashlib.sha256()
    for p in sorted(q for q in folder.rglob("*") if q.is_file()):
        st = p.stat()
        h.update(f"{p.relative_to(folder)}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()


def _evaluate(pred: Path, data: str, eval_data: str, out: Path, cfg: EvalConfig, level: str, device,
              split: str = "test") -> dict:
    """The eval summary of one inference run at one level, reused while its inputs are unchanged: the
    predictions, the protocol, the packed dataset and split, and the evaluation-data files (a GT file
    added, replaced or removed makes it run again)."""
    from pixarmesh.eval.report import run_eval

    stamp = {"predictions": _predictions_digest(pred), "protocol": dataclasses.asdict(cfg), "data": str(data),
             "split": split, "eval_data": str(eval_data), "eval_data_files": _files_digest(Path(eval_data)),
             "level": level}
    if (out / "stamp.json").is_file() and (out / "metrics.json").is_file():
        if json.loads((out / "stamp.json").read_text()) == stamp:
            return json.loads((out / "metrics.json").read_text())
        (out / "stamp.json").unlink()  # stale: never left beside metrics it did not produce
    metrics = run_eval([pred], data, out, cfg, split=split, device=device, progress=False, eval_data=eval_data,
                       levels=(level,))
    atomic_write_text(out / "stamp.json", json.dumps(stamp, indent=1))
    return {k: v for k, v in metrics.items() if k != "table"}


def _ours(runs: dict[str, dict], rule: str = "configured") -> dict:
    """Our row: under the configured rule, or (`rule` "official") the official scripts' averages of
    the same evaluations (failed objects and scenes left out); faces, vertices and seconds are the same."""
    o, s, lay, g = runs["object"], runs["scene"], runs["layout"], runs["layout_gt_depth"]
    if rule == "official":
        o, s, lay, g = (r["official_rule"] for r in (o, s, lay, g))

    def scaled(x, k):
        return None if x is None else x * k

    sc = runs["scene"]
    return {"scene_cd": scaled(s["scene"]["cd"], 1e3), "scene_cd_s": scaled(s["scene"]["cd_s"], 1e3),
            "scene_f": s["scene"]["f_score"], "object_cd": scaled(o["object"]["cd"], 1e3),
            "object_f": o["object"]["f_score"], "box_iou": scaled(lay["layout"]["box_iou"], 100),
            "box_iou_gt_depth": scaled(g["layout"]["box_iou"], 100), "faces": sc["faces_per_scene"],
            "vertices": sc["vertices_per_scene"], "seconds": sc["seconds_per_scene"]}


def _difference(ours: dict, paper: dict) -> dict:
    return {k: None if ours.get(k) is None else ours[k] - paper[k] for k in paper}


def table1_rows(ours: dict, paper: dict, label: str, official: dict | None = None,
                rule: str = "failures scored") -> list[tuple[str, dict]]:
    """(row label, values by column key): ours under `rule`, ours under the official rule (when given),
    the paper's, and each of ours minus the paper's."""
    rows = [(f"{label} (ours, {rule})", ours)]
    if official is not None:
        rows.append((f"{label} (ours, official rule: failed dropped)", official))
    rows.append((f"{label} (paper)", paper))
    rows.append((f"Difference ({rule} - paper)", _difference(ours, paper)))
    if official is not None:
        rows.append(("Difference (official rule - paper)", _difference(official, paper)))
    return rows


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
                     devices: str | list[str] | None = None, max_new_tokens: int | None = None, split: str = "test",
                     variant: str | None = None, config: str | Path | None = None,
                     overrides: list[str] | tuple[str, ...] = ()) -> dict:
    """Run the four inference settings (`SETTINGS`) and their evaluations; write the tables.

    Returns metrics.json's content plus `table` (table1.md's text). `cfg` None: the paper's protocol.
    `checkpoint`: a run of ours, or a released checkpoint imported with `variant` / `config` +
    `overrides` (`resolve_checkpoint`); `devices`: one inference process each (default `default_devices()`).
    """
    from pixarmesh.config import load_config
    from pixarmesh.eval.tables import protocol_line, run_label
    from pixarmesh.infer.loading import find_run_config

    out = Path(out)
    cfg = cfg or EvalConfig()
    devices = [devices] if isinstance(devices, str) else list(devices or default_devices())
    run_dir = resolve_checkpoint(checkpoint, out, variant, config, overrides)
    tokenizer = load_config(find_run_config(run_dir)).tokenizer.name
    runs = {}
    for name, (subset, depth, masks, layout, level) in SETTINGS.items():
        pred = out / f"infer_{name}"
        infer_on_devices(devices, checkpoint=run_dir, data=data, out=str(pred), split=split,
                         subset=str(Path(eval_data) / f"{subset}.jsonl"), depth=depth, masks=masks, layout=layout,
                         max_new_tokens=max_new_tokens, eval_data=eval_data)
        runs[name] = _evaluate(pred, data, eval_data, out / f"eval_{name}", cfg, level, devices[0], split)
    ours, paper = _ours(runs), PAPER[tokenizer]
    official = None if cfg.skip_failed else _ours(runs, "official")
    rule = "failed dropped (eval.skip_failed)" if cfg.skip_failed else "failures scored"
    rows = table1_rows(ours, paper, f"PixARMesh-{'EdgeRunner' if tokenizer == 'edgerunner' else 'BPT'}", official, rule)
    reduced = cfg != EvalConfig()
    notes = ["Runs: " + "; ".join(f"{n}: {run_label(runs[n])}" for n in runs) + ".",
             f"Object level: {protocol_line(runs['object']['protocol'])}",
             f"Scene level: {protocol_line(runs['scene']['protocol'])}",
             "Rules: the paper's numbers come from the official scripts, which leave failed or missing predictions "
             "out of the averages (the official-rule row, from the same evaluations); the other row of ours "
             + ("drops them too (eval.skip_failed=true)." if cfg.skip_failed else
                "scores each as a failure (F-score 0, a collapsed prediction's CD).")]
    if reduced:
        notes.append("A REDUCED protocol (not the paper's constants): the numbers are not comparable digit for digit.")
    metrics = {"checkpoint": str(checkpoint), "run_dir": run_dir, "tokenizer": tokenizer, "gt_source": str(eval_data),
               "protocol": dataclasses.asdict(cfg), "reduced_protocol": reduced, "devices": devices,
               "inputs": {n: runs[n]["inputs"] for n in runs}, "rule": rule, "ours": ours,
               "ours_official_rule": official, "paper": paper, "difference": _difference(ours, paper),
               "difference_official_rule": None if official is None else _difference(official, paper), "runs": runs}
    table = _markdown(rows, notes)
    atomic_write_text(out / "table1.tex", _latex(rows, notes))
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=2))
    atomic_write_text(out / "table1.md", table)
    return {**metrics, "table": table}
