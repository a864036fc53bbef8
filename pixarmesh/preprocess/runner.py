"""Preprocess many meshes: discovery, a process pool with a progress bar, resume, summary.

For an input `ROOT/<rel>/<stem>.<ext>` the run writes `OUT/<rel>/<stem>.ply` (chosen mesh, canonical
frame) and then `OUT/<rel>/<stem>.json` (its record); a mesh rejected by `max_tokens` gets only
`OUT/<rel>/<stem>.rejected.json`. With `name_from="parent"` an output is named after the input's folder
instead: `ROOT/<rel>/<name>/<file>.<ext>` -> `OUT/<rel>/<name>.ply`, so 3D-FUTURE's
`<model_id>/raw_model.obj` becomes `OUT/<model_id>.ply`, the name the dataset looks up (with
`include="raw_model.obj"`: the folder's `normalized_model.obj` would claim the same name, and its
frame is not the one the scene's transforms expect). A mesh with either JSON is finished and skipped on a rerun. A bad
input (unreadable, empty, non-finite, no faces, or a crash while processing it) is logged and counted
in `OUT/summary.json` and writes nothing, so a rerun tries it again. All files are written atomically.
"""

from __future__ import annotations

import fnmatch
import json
import logging
import multiprocessing
import os
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pixarmesh.io import atomic_write_text
from pixarmesh.preprocess.mesh_io import MESH_SUFFIXES
from pixarmesh.progress import progress_bar

__all__ = ["run_preprocess", "discover_inputs", "Job", "NAME_FROM"]

log = logging.getLogger("pixarmesh.preprocess")
NAME_FROM = ("stem", "parent")  # what an output is named after: the input's file stem, or its folder


@dataclass(frozen=True)
class Job:
    source: str  # input mesh path
    ply: str  # OUT/<rel>/<stem>.ply
    record: str  # OUT/<rel>/<stem>.json
    rejected: str  # OUT/<rel>/<stem>.rejected.json


def discover_inputs(inputs, out: Path | None = None, include: str | None = None,
                    unreadable: list[dict] | None = None) -> tuple[Path, list[Path]]:
    """(root, mesh paths): a folder searched recursively, a list file (one path per line, blank lines
    and `#` comments skipped, relative paths from the list's folder), or a list of paths. Files under
    `out` are never inputs (an output folder inside the input folder); with `include` (a glob such as
    "raw_model.obj") only files whose name matches it are. An input folder that cannot be read raises
    PermissionError; each subfolder that cannot be read is appended to `unreadable` (source, reason)."""
    if isinstance(inputs, (list, tuple)):
        paths = [Path(p) for p in inputs]
        root = None
    else:
        src = Path(inputs)
        if src.is_dir():
            paths = _walk_meshes(src, unreadable if unreadable is not None else [])
            root = src
        elif src.is_file():
            lines = src.read_text().splitlines()
            paths = [Path(s.strip()) for s in lines if s.strip() and not s.strip().startswith("#")]
            paths = [p if p.is_absolute() else src.parent / p for p in paths]
            root = None
        else:
            raise FileNotFoundError(f"{src}: input is neither a folder nor a list file")
    paths = [p.resolve() for p in paths]
    if include is not None:
        paths = [p for p in paths if fnmatch.fnmatch(p.name, include)]
    if out is not None:
        out_abs = Path(out).resolve()
        paths = [p for p in paths if out_abs not in p.parents]
    if root is None:
        root = Path(os.path.commonpath([str(p.parent) for p in paths])) if paths else Path.cwd()
    return root.resolve(), paths


def _walk_meshes(src: Path, unreadable: list[dict]) -> list[Path]:
    """Mesh files under `src`, recursively; a subfolder that cannot be listed is recorded, never passed over."""
    errors: list[OSError] = []
    paths = []
    for folder, _, files in os.walk(src, onerror=errors.append):
        paths += [Path(folder) / f for f in files if Path(f).suffix.lower() in MESH_SUFFIXES]
    for e in errors:
        if Path(e.filename) == src:
            raise PermissionError(e.errno, f"input folder cannot be read ({e.strerror})", str(src))
        unreadable.append({"source": str(e.filename), "reason": f"{e.filename}: folder cannot be read ({e.strerror})"})
    return sorted(p for p in paths if p.is_file())


def _check_writable(out: Path) -> None:
    """Raise PermissionError naming `out` now, not after every mesh was processed, when nothing can be written there."""
    import tempfile

    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".write-test."):
            pass
    except OSError as e:
        raise PermissionError(e.errno, f"output folder cannot be written ({e.strerror})", str(out)) from None


def _output_name(root: Path, path: Path, name_from: str) -> Path:
    """The output path (relative to OUT, without suffix) of the input `path` under `root`."""
    rel = path.relative_to(root).with_suffix("")
    if name_from == "stem":
        return rel
    if name_from != "parent":
        raise ValueError(f"name_from must be one of {', '.join(NAME_FROM)}, got {name_from!r}")
    return rel.parent if rel.parent != Path(".") else Path(path.parent.name)


def _jobs(root: Path, paths: list[Path], out: Path, name_from: str = "stem") -> tuple[list[Job], list[dict]]:
    jobs, failures, seen = [], [], {}
    for p in paths:
        rel = _output_name(root, p, name_from)
        key = str(rel)
        if key in seen:
            failures.append({"source": str(p), "reason": f"output name {key} already used by {seen[key]}"})
            continue
        seen[key] = str(p)
        base = out / rel
        jobs.append(Job(str(p), f"{base}.ply", f"{base}.json", f"{base}.rejected.json"))
    return jobs, failures


def _process_job(job: Job, options: dict) -> dict:
    """Worker: one mesh file -> its outputs. Never raises for a bad mesh; returns the outcome."""
    from pixarmesh.preprocess.mesh_io import load_mesh, write_ply
    from pixarmesh.preprocess.pipeline import process_mesh

    try:
        vertices, faces = load_mesh(job.source)
        record, (v, f) = process_mesh(vertices, faces, **options)
        record = {"source": job.source, **record}
        if record["status"] == "ok":
            write_ply(job.ply, v, f)  # the mesh first: the record's existence marks it finished
            atomic_write_text(job.record, json.dumps(record, indent=1))
        else:
            atomic_write_text(job.rejected, json.dumps(record, indent=1))
    except Exception as e:  # bad input, a failing step or a failed write: count it, keep the run going
        reason = str(e) if isinstance(e, ValueError) else f"{type(e).__name__}: {e}"
        if not reason.startswith(job.source):
            reason = f"{job.source}: {reason}"
        return {"source": job.source, "status": "failed", "reason": reason}
    return {"source": job.source, "status": record["status"], "record": record}


def _finished(job: Job) -> dict | None:
    for path in (job.record, job.rejected):
        if os.path.exists(path):
            try:
                record = json.loads(Path(path).read_text())
            except (OSError, ValueError):
                return None  # unreadable record: process again
            return {"source": job.source, "status": record.get("status", "ok"), "record": record}
    return None


def _stats(values: list[float]) -> dict:
    if not values:
        return {"count": 0}
    a = np.asarray(values, np.float64)
    pct = np.percentile(a, [5, 25, 50, 75, 95])
    return {
        "count": int(a.size), "mean": float(a.mean()), "min": float(a.min()),
        **{f"p{k}": float(x) for k, x in zip((5, 25, 50, 75, 95), pct, strict=True)}, "max": float(a.max()),
    }


def _summary(outcomes: list[dict], failures: list[dict], skipped: int, elapsed: float, info: dict) -> dict:
    n_unassigned = len(failures)  # inputs that never became a job (unreadable folders, output name collisions)
    ok = [o["record"] for o in outcomes if o["status"] == "ok"]
    rejected = [o for o in outcomes if o["status"] == "rejected"]
    failures = failures + [{"source": o["source"], "reason": o["reason"]} for o in outcomes if o["status"] == "failed"]
    names = sorted({k for r in ok for k in r.get("tokens", {})})
    tokens = {k: _stats([r["tokens"][k] for r in ok if r["tokens"].get(k) is not None]) for k in names}
    return {
        **info,
        "total": len(outcomes) + n_unassigned,
        "ok": len(ok),
        "rejected": len(rejected),
        "failed": len(failures),
        "processed": len(outcomes) - skipped,
        "skipped": skipped,
        "failures": failures,
        "rejections": [{"source": o["source"], "reason": o["record"].get("reason")} for o in rejected],
        "faces": _stats([r["faces"] for r in ok]),
        "vertices": _stats([r["vertices"] for r in ok]),
        "hausdorff": _stats([r["hausdorff"] for r in ok]),
        "tokens": tokens,
        "token_errors": sum(bool(r.get("token_errors")) for r in ok),
        "chosen_q": {str(q): sum(r["q"] == q for r in ok) for q in sorted({r["q"] for r in ok})},
        "chosen_target": {str(t): sum(r["target_faces"] == t for r in ok) for t in sorted({r["target_faces"] for r in ok})},
        "elapsed_s": elapsed,
    }


def _run_pool(todo: list[Job], options: dict, workers: int, bar, work=None) -> list[dict]:
    """Outcomes of `todo` on `workers` processes, at most `workers` in flight. When a worker dies, every
    job in flight then is a suspect (the pool cannot tell whose worker died) and is retried alone in a
    fresh one-worker pool: only a mesh that kills its worker when alone is counted as failed, and a
    fresh pool takes the rest. `work` (default `_process_job`) must be importable by name in a child."""
    work = work or _process_job
    outcomes: list[dict] = []
    pending = list(reversed(todo))
    while pending:
        suspects = _drain(pending, workers, work, options, bar, outcomes)
        for job in suspects:
            if _drain([job], 1, work, options, bar, outcomes):
                outcomes.append({"source": job.source, "status": "failed",
                                 "reason": f"{job.source}: worker process died while processing it"})
                bar.update(1)
                _log_outcome(outcomes[-1])
    return outcomes


def _drain(stack: list[Job], workers: int, work, options: dict, bar, outcomes: list[dict]) -> list[Job]:
    """Run jobs popped from `stack` in one pool until it is empty or a worker dies; returns the jobs in flight then."""
    ctx = multiprocessing.get_context("spawn")  # no inherited threads or pymeshlab state
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_exit_with_parent,
                             initargs=(os.getpid(),)) as pool:
        running = {}
        while stack or running:
            while stack and len(running) < workers:
                job = stack.pop()
                running[pool.submit(work, job, options)] = job
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in done:
                try:
                    outcome = fut.result()
                except BrokenProcessPool:
                    return sorted(running.values(), key=lambda j: j.source)
                except Exception as e:  # e.g. a result that could not be sent back
                    outcome = {"source": running[fut].source, "status": "failed",
                               "reason": f"{running[fut].source}: {type(e).__name__}: {e}"}
                running.pop(fut)
                outcomes.append(outcome)
                bar.update(1)
                _log_outcome(outcome)
    return []


def _exit_with_parent(parent: int) -> None:
    """Worker initializer: exit once the run's process is gone (e.g. killed with kill -9), not idle forever."""
    import threading

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="exit-with-parent").start()


def _log_outcome(outcome: dict) -> None:
    if outcome["status"] == "failed":
        log.warning("skipped bad input: %s", outcome["reason"])
    elif outcome["status"] == "rejected":
        log.info("rejected %s: %s", outcome["source"], outcome["record"].get("reason"))


def run_preprocess(
    inputs, out, workers: int = 1, max_tokens: int | None = None, progress: bool = True, name_from: str = "stem",
    include: str | None = None, **options
) -> dict:
    """Preprocess every mesh of `inputs` (folder, list file or list of paths) into `out`; returns the
    summary (also written to `out/summary.json`). `name_from` ("stem" or "parent", see the module
    docstring) names the outputs; `include` keeps only inputs whose file name matches the glob; `options` go to `process_mesh` (qs, targets, tau, tokenizers,
    hausdorff_samples). Bad inputs are counted, never raised."""
    start = time.perf_counter()
    out = Path(out)
    unreadable: list[dict] = []
    root, paths = discover_inputs(inputs, out, include, unreadable)
    if not paths and not unreadable:
        from pixarmesh.errors import UserError

        raise UserError(f"{inputs}: no mesh files ({' '.join(sorted(MESH_SUFFIXES))})"
                        + (f" named {include}" if include else "") + " found; nothing to preprocess")
    _check_writable(out)
    jobs, failures = _jobs(root, paths, out, name_from)
    failures = unreadable + failures
    for f in failures:
        log.warning("skipped input: %s: %s", f["source"], f["reason"])
    options = {**options, "max_tokens": max_tokens}
    outcomes, todo = [], []
    for job in jobs:
        done = _finished(job)
        (outcomes.append(done) if done else todo.append(job))
    skipped = len(outcomes)
    with progress_bar(len(todo), "preprocess", "mesh", disable=not progress) as bar:
        if workers <= 1:
            for job in todo:
                outcomes.append(_process_job(job, options))
                bar.update(1)
                _log_outcome(outcomes[-1])
        else:
            outcomes += _run_pool(todo, options, workers, bar)
    info = {"input": str(inputs if not isinstance(inputs, (list, tuple)) else root), "out": str(out),
            "max_tokens": max_tokens, "workers": workers, "name_from": name_from, "include": include,
            "options": {k: (list(v) if isinstance(v, tuple) else v) for k, v in options.items()}}
    summary = _summary(outcomes, failures, skipped, time.perf_counter() - start, info)
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1))
    return summary
