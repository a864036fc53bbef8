"""Preprocessing speed: meshes per minute per core on ~100k-face inputs (marching-cubes SDF shapes).

Each shape (sphere, rounded box, torus) is extracted at the smallest grid resolution that gives at
least `--faces` faces, then `process_mesh` runs with the paper's settings (q in {128, 256, 512, 1024},
targets 800 / 2000 / 4000, tau = 0.01, both tokenizers) on one thread, `--repeats` times. The time is
split by stage (merge, planar, bulk fast-simplification, pymeshlab quadric, Hausdorff, tokens).

    .venv/bin/python benchmarks/bench_preprocess.py [--faces 100000] [--repeats 2]

Prints a table and writes `benchmarks/results/bench_preprocess.json`. Timings on a shared machine are
pessimistic.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, before numpy loads its BLAS
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import functools  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections import defaultdict  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pixarmesh.io import atomic_write_text  # noqa: E402
from pixarmesh.preprocess import pipeline  # noqa: E402
from pixarmesh.preprocess.sdf_shapes import SDF_SHAPES, sdf_mesh  # noqa: E402

STAGES = {
    "merge": "merge_close_vertices",
    "planar": "planar_decimate",
    "bulk": "bulk_reduce",
    "quadric": "quadric_decimate",
    "hausdorff": "hausdorff_distance",
    "tokens": "token_counts",
}


def _instrument(clock: dict) -> None:
    """Wrap the pipeline's stage functions so each call adds its time to `clock[stage]`."""
    for stage, name in STAGES.items():
        fn = getattr(pipeline, name)

        @functools.wraps(fn)
        def timed(*a, _fn=fn, _stage=stage, **k):
            t = time.perf_counter()
            try:
                return _fn(*a, **k)
            finally:
                clock[_stage] += time.perf_counter() - t

        setattr(pipeline, name, timed)


def _shape(name: str, min_faces: int):
    res = 64
    while True:
        v, f = sdf_mesh(name, res)
        if len(f) >= min_faces:
            return v, f, res
        res = int(res * (min_faces / len(f)) ** 0.5) + 2  # faces grow with res^2


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, default=100_000, help="minimum input faces per shape")
    ap.add_argument("--repeats", type=int, default=2, help="runs per shape")
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/bench_preprocess.json"))
    args = ap.parse_args()

    clock: dict = defaultdict(float)
    _instrument(clock)
    # warm-up: tokenizer construction and numba-compiled traversal are one-off costs per process
    v, f = sdf_mesh("sphere", 24)
    pipeline.process_mesh(v, f)

    rows = []
    for name in SDF_SHAPES:
        v, f, res = _shape(name, args.faces)
        times, stages = [], defaultdict(float)
        for _ in range(args.repeats):
            clock.clear()
            t = time.perf_counter()
            record, _ = pipeline.process_mesh(v, f)
            times.append(time.perf_counter() - t)
            for k, x in clock.items():
                stages[k] += x / args.repeats
        sec = statistics.median(times)
        rows.append({
            "shape": name, "grid": res, "input_faces": len(f), "seconds": sec, "meshes_per_min_per_core": 60.0 / sec,
            "chosen": {k: record[k] for k in ("q", "target_faces", "faces", "hausdorff", "tokens")},
            "stage_seconds": dict(stages),
        })

    mean_sec = statistics.mean(r["seconds"] for r in rows)
    print(f"{'shape':<12} {'faces in':>9} {'s/mesh':>7} {'mesh/min/core':>13}  {'chosen (q, target, faces, H)':<32} stages (s)")
    for r in rows:
        c = r["chosen"]
        st = " ".join(f"{k}={x:.2f}" for k, x in r["stage_seconds"].items())
        chosen = f"{c['q']}, {c['target_faces']}, {c['faces']}, {c['hausdorff']:.4f}"
        print(f"{r['shape']:<12} {r['input_faces']:>9} {r['seconds']:>7.2f} {r['meshes_per_min_per_core']:>13.1f}  {chosen:<32} {st}")
    print(f"{'mean':<12} {'':>9} {mean_sec:>7.2f} {60.0 / mean_sec:>13.1f}")
    result = {
        "benchmark": "preprocess", "rows": rows, "mean_seconds": mean_sec, "meshes_per_min_per_core": 60.0 / mean_sec,
        "settings": {"qs": list(pipeline.QS), "targets": list(pipeline.TARGETS), "tau": 0.01, "tokenizers": ["edgerunner", "bpt"]},
        "machine": {"python": platform.python_version(), "cpu_count": os.cpu_count(), "note": "shared machine: pessimistic"},
    }
    atomic_write_text(args.out, json.dumps(result, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
