"""Preprocessing speed: meshes per minute per core on ~100k-face inputs (marching-cubes SDF shapes).

Each shape (sphere, rounded box, torus) is extracted at the smallest grid resolution that gives at
least `--faces` faces, then `process_mesh` runs with the paper's settings (q in {128, 256, 512, 1024},
targets 800 / 2000 / 4000, tau = 0.01, both tokenizers) on one thread, `--repeats` times. The time is
split by stage (merge, planar, bulk fast-simplification, pymeshlab quadric, Hausdorff, tokens).
A second table compares pymeshlab's quadric collapse alone with the bulk fast-simplification
reduction followed by pymeshlab (what the pipeline does) on each target: time and Hausdorff distance.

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
    "tokens": "token_counts",
}


def _timed(fn, stage: str, clock: dict):
    """`fn`, adding the seconds of each call to `clock[stage]`."""

    @functools.wraps(fn)
    def timed(*a, **k):
        t = time.perf_counter()
        try:
            return fn(*a, **k)
        finally:
            clock[stage] += time.perf_counter() - t

    return timed


def _instrument(clock: dict) -> None:
    """Wrap the pipeline's stage functions (and the Hausdorff reference's set-up and queries) to time them."""
    reference = pipeline.HausdorffReference
    reference.__init__ = _timed(reference.__init__, "hausdorff", clock)
    reference.to = _timed(reference.to, "hausdorff", clock)
    for stage, name in STAGES.items():
        setattr(pipeline, name, _timed(getattr(pipeline, name), stage, clock))


def _shape(name: str, min_faces: int):
    res = 64
    while True:
        v, f = sdf_mesh(name, res)
        if len(f) >= min_faces:
            return v, f, res
        res = int(res * (min_faces / len(f)) ** 0.5) + 2  # faces grow with res^2


def _compare_bulk(shapes: dict) -> list[dict]:
    """pymeshlab's quadric collapse alone vs fast-simplification bulk reduction + pymeshlab, per target."""
    import pymeshlab

    from pixarmesh.geometry.distance import hausdorff_distance
    from pixarmesh.geometry.mesh import normalize_to_unit_cube
    from pixarmesh.preprocess.meshlab import bulk_reduce, quadric_decimate

    rows = []
    for name, (v, f) in shapes.items():
        v, _, _ = normalize_to_unit_cube(v)
        for target in pipeline.TARGETS:
            t = time.perf_counter()
            ms = pymeshlab.MeshSet()
            ms.add_mesh(pymeshlab.Mesh(v, f))
            ms.meshing_decimation_quadric_edge_collapse(
                targetfacenum=target, qualitythr=0.3, preserveboundary=True, preservenormal=True,
                optimalplacement=True, planarquadric=True, autoclean=True,
            )
            alone_s = time.perf_counter() - t
            m = ms.current_mesh()
            alone_h = hausdorff_distance(m.vertex_matrix(), m.face_matrix(), v, f)
            t = time.perf_counter()
            bv, bf = quadric_decimate(*bulk_reduce(v, f, target), target)
            bulk_s = time.perf_counter() - t
            rows.append({"shape": name, "target": target, "pymeshlab_s": alone_s, "pymeshlab_hausdorff": alone_h,
                         "bulk_s": bulk_s, "bulk_hausdorff": hausdorff_distance(bv, bf, v, f)})
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, default=100_000, help="minimum input faces per shape")
    ap.add_argument("--repeats", type=int, default=2, help="runs per shape")
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/bench_preprocess.json"))
    ap.add_argument("--no-compare", action="store_true", help="skip the pymeshlab-alone vs bulk comparison")
    args = ap.parse_args()

    clock: dict = defaultdict(float)
    _instrument(clock)
    # warm-up: tokenizer construction and numba-compiled traversal are one-off costs per process
    v, f = sdf_mesh("sphere", 24)
    pipeline.process_mesh(v, f)

    rows, shapes = [], {}
    for name in SDF_SHAPES:
        v, f, res = _shape(name, args.faces)
        shapes[name] = (v, f)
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
    compare = [] if args.no_compare else _compare_bulk(shapes)
    if compare:
        print(f"\n{'shape':<12} {'target':>6} {'pymeshlab s':>11} {'H':>8} {'bulk+pml s':>10} {'H':>8}")
        for r in compare:
            print(f"{r['shape']:<12} {r['target']:>6} {r['pymeshlab_s']:>11.2f} {r['pymeshlab_hausdorff']:>8.4f} "
                  f"{r['bulk_s']:>10.2f} {r['bulk_hausdorff']:>8.4f}")
    result = {
        "benchmark": "preprocess", "rows": rows, "bulk_vs_pymeshlab": compare, "mean_seconds": mean_sec, "meshes_per_min_per_core": 60.0 / mean_sec,
        "settings": {"qs": list(pipeline.QS), "targets": list(pipeline.TARGETS), "tau": 0.01, "tokenizers": ["edgerunner", "bpt"]},
        "machine": {"python": platform.python_version(), "cpu_count": os.cpu_count(), "note": "shared machine: pessimistic"},
    }
    atomic_write_text(args.out, json.dumps(result, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
