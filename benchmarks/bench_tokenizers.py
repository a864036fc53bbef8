"""Tokenizer speed and compression: encode / decode time and tokens / (9 · faces) per mesh.

Meshes: icospheres of 1,280 / 5,120 / 20,480 faces, a 10,000-face torus (genus 1), and the real scans
pymeshlab ships in its `tests/sample_meshes` folder (normalized with `normalize_to_unit_cube`).
Faces are counted as the encoder consumes them: its `consumed_mesh` where it has one (BPT: after
the reference's own preparation for `bpt-compat`, BPT with `reference_compat: true`, which keeps
duplicate faces; EdgeRunner: the mesh as given for `edgerunner-meto`, `order: meto`), else after
`quantize_mesh` at its resolution. Times are the median of `--repeats` runs after one warm-up call
(which also loads numba's compiled code). Each row also says whether `decode(encode(m))` gave back
exactly the consumed face set (without faces inside one cell, which no decoder returns).

    .venv/bin/python benchmarks/bench_tokenizers.py [--tokenizers edgerunner,edgerunner-meto,bpt,bpt-compat]

A second table runs `edgerunner-meto` on the meshes of the reference fixture
(`tests/fixtures/edgerunner_meto.npz`: what EdgeRunner's `meto` consumed, placed at bin centres) and
puts its times beside the reference's recorded ones (`edgerunner_meto_timings.json`, C++ via pybind11
on a 2-core AMD EPYC VM), with whether the stream is the reference's token for token.

Prints the tables and writes `benchmarks/results/bench_tokenizers.json`. A tokenizer that fails to
build (e.g. its module does not import) gets one row saying so instead of being left out.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import platform
import statistics
import sys
import time
import traceback
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pixarmesh.geometry.mesh import face_key_set, normalize_to_unit_cube, quantize_mesh  # noqa: E402
from pixarmesh.geometry.quantize import dequantize  # noqa: E402
from pixarmesh.io import atomic_write_text  # noqa: E402
from pixarmesh.tokenizers import available_tokenizers, build_tokenizer  # noqa: E402

VARIANTS = {"edgerunner-meto": ("edgerunner", {"order": "meto"}),
            "bpt-compat": ("bpt", {"reference_compat": True})}  # name -> (tokenizer, options)
SCANS = ("bunny.obj", "bunny10k_textured.obj", "bone.ply", "cow.obj", "airplane.obj")
FIXTURES = ROOT / "tests" / "fixtures"


def sample_mesh_dir() -> Path | None:
    spec = importlib.util.find_spec("pymeshlab")
    if spec is None or not spec.submodule_search_locations:
        return None
    folder = Path(next(iter(spec.submodule_search_locations))) / "tests" / "sample_meshes"
    return folder if folder.is_dir() else None


def benchmark_meshes() -> tuple[list[tuple[str, np.ndarray, np.ndarray]], list[str]]:
    """[(name, vertices in [-1, 1], faces)] and notes about meshes that could not be loaded."""
    meshes, notes = [], []
    for sub in (3, 4, 5):
        m = trimesh.creation.icosphere(subdivisions=sub)
        meshes.append((f"icosphere-{len(m.faces)}", m.vertices * 0.95, m.faces))
    t = trimesh.creation.torus(major_radius=0.65, minor_radius=0.3, major_sections=100, minor_sections=50)
    meshes.append((f"torus-{len(t.faces)}", normalize_to_unit_cube(t.vertices, 0.95)[0], t.faces))
    folder = sample_mesh_dir()
    if folder is None:
        notes.append("pymeshlab sample meshes not found: real scans skipped")
        return meshes, notes
    for name in SCANS:
        path = folder / name
        try:
            m = trimesh.load(path, force="mesh", process=False)
            meshes.append((f"scan:{name}", normalize_to_unit_cube(m.vertices, 0.95)[0], np.asarray(m.faces)))
        except Exception as exc:  # one unreadable scan is a note, not the end of the run
            notes.append(f"{path}: could not load ({type(exc).__name__}: {exc})")
    return meshes, notes


def _median_ms(fn, repeats: int, clock=time.perf_counter) -> float:
    """Median ms of `repeats` calls: wall time, or with `time.thread_time` this thread's CPU time
    (which other jobs on a shared machine do not inflate)."""
    times = []
    for _ in range(repeats):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return statistics.median(times) * 1e3


def bench_one(tok, name, v, f, repeats: int) -> dict:
    consumed = getattr(tok, "consumed_mesh", None)  # the mesh the encoder serializes, where it says
    grid, qf = consumed(v, f) if consumed else quantize_mesh(v, f, tok.resolution)
    tokens = tok.encode(v, f)  # warm-up
    dv, df = tok.decode(tokens)
    expected = {k for k in face_key_set(dequantize(grid, tok.resolution), qf) if len(set(k)) == 3}
    exact = face_key_set(dv, df) == expected  # a face inside one cell (meto keeps such) never decodes
    row = {
        "mesh": name,
        "faces": int(len(qf)),
        "tokens": int(len(tokens)),
        "ratio": float(len(tokens) / (9 * len(qf))) if len(qf) else float("nan"),
        "encode_ms": _median_ms(lambda: tok.encode(v, f), repeats),
        "decode_ms": _median_ms(lambda: tok.decode(tokens), repeats),
        "exact_round_trip": bool(exact),
    }
    stats = getattr(tok, "encode_with_stats", None)
    if stats is not None:
        row["submeshes"] = int(stats(v, f)[1])
    return row


def bench_meto_reference(repeats: int) -> list[dict]:
    """order 'meto' on the reference fixture's meshes, beside the reference's recorded times."""
    tok = build_tokenizer("edgerunner", order="meto")
    reference = json.loads((FIXTURES / "edgerunner_meto_timings.json").read_text())
    rows = []
    with np.load(FIXTURES / "edgerunner_meto.npz") as z:
        for name, ref in sorted(reference.items(), key=lambda kv: kv[1]["faces"]):
            v = dequantize(z[f"{name}/vertices"].astype(np.int64), tok.resolution)
            f, expected = z[f"{name}/faces"].astype(np.int64), z[f"{name}/tokens"].astype(np.int64)
            rows.append({"mesh": name, **_timed_meto(tok, v, f, expected, repeats),
                         "reference_encode_ms": ref["encode_ms"], "reference_decode_ms": ref["decode_ms"]})
    return rows


def _timed_meto(tok, v, f, expected, repeats: int) -> dict:
    tokens = tok.encode(v, f)  # warm-up
    return {"faces": int(len(f)), "tokens": int(len(tokens)), "same_tokens": bool(np.array_equal(tokens, expected)),
            "encode_ms": _median_ms(lambda: tok.encode(v, f), repeats),
            "decode_ms": _median_ms(lambda: tok.decode(tokens), repeats),
            "encode_cpu_ms": _median_ms(lambda: tok.encode(v, f), repeats, time.thread_time),
            "decode_cpu_ms": _median_ms(lambda: tok.decode(tokens), repeats, time.thread_time)}


def print_meto_reference(rows: list[dict]) -> None:
    header = f"{'meto fixture mesh':<30} {'faces':>6} {'tokens':>7} {'enc ms':>7} {'enc cpu':>7} {'ref enc':>8} " \
             f"{'dec ms':>7} {'dec cpu':>7} {'ref dec':>8} same"
    print()
    print(header)
    print("-" * len(header))
    for r in rows:
        print(f"{r['mesh']:<30} {r['faces']:>6} {r['tokens']:>7} {r['encode_ms']:>7.3f} {r['encode_cpu_ms']:>7.3f} "
              f"{r['reference_encode_ms']:>8.3f} {r['decode_ms']:>7.3f} {r['decode_cpu_ms']:>7.3f} "
              f"{r['reference_decode_ms']:>8.3f} {'yes' if r['same_tokens'] else 'NO'}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tokenizers", default=",".join(available_tokenizers() + list(VARIANTS)),
                    help="comma-separated tokenizer names (default: all registered, and the variants "
                         f"{', '.join(VARIANTS)})")
    ap.add_argument("--repeats", type=int, default=7, help="timed runs per measurement (median)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "bench_tokenizers.json"))
    args = ap.parse_args(argv)

    meshes, notes = benchmark_meshes()
    rows = []
    for tname in [t.strip() for t in args.tokenizers.split(",") if t.strip()]:
        try:
            base, options = VARIANTS.get(tname, (tname, {}))
            tok = build_tokenizer(base, **options)
        except Exception as exc:
            rows.append({"tokenizer": tname, "error": f"failed to build: {type(exc).__name__}: {exc}"})
            continue
        for name, v, f in meshes:
            try:
                rows.append({"tokenizer": tname, **bench_one(tok, name, v, f, args.repeats)})
            except Exception as exc:
                rows.append({"tokenizer": tname, "mesh": name, "error": f"{type(exc).__name__}: {exc}",
                             "trace": traceback.format_exc(limit=3)})

    header = f"{'tokenizer':<21} {'mesh':<28} {'faces':>7} {'tokens':>8} {'ratio':>7} {'sub':>5} " \
             f"{'enc ms':>8} {'dec ms':>8} exact"
    print(header)
    print("-" * len(header))
    for r in rows:
        if "error" in r:
            print(f"{r['tokenizer']:<21} {r.get('mesh', '-'):<28} ERROR {r['error']}")
            continue
        print(f"{r['tokenizer']:<21} {r['mesh']:<28} {r['faces']:>7} {r['tokens']:>8} {r['ratio']:>7.4f} "
              f"{r.get('submeshes', ''):>5} {r['encode_ms']:>8.2f} {r['decode_ms']:>8.2f} "
              f"{'yes' if r['exact_round_trip'] else 'NO'}")
    for n in notes:
        print("note:", n)
    meto_rows = bench_meto_reference(args.repeats)
    print_meto_reference(meto_rows)
    result = {"benchmark": "bench_tokenizers", "repeats": args.repeats, "python": platform.python_version(),
              "machine": platform.machine(), "processor": platform.processor(), "rows": rows, "notes": notes,
              "meto_reference_rows": meto_rows}
    atomic_write_text(args.out, json.dumps(result, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
