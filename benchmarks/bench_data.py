"""Data pipeline speed: toy-world generation per scene, and one EdgeRunner-size sample on one core.

Generates a toy world at full size (484 x 648 by default) and at a test size (60 x 80), preprocesses
its meshes (light settings), then times `ObjectDataset.__getitem__` with 8,192 object points and
16,384 scene points (stage 2, EdgeRunner tokens), on one thread:

- `cold`: the first object of an image (decode the row, back-project every valid pixel, normalize,
  sample) — the image cache is cleared before each call;
- `warm`: another object of an image already decoded (what most samples cost: objects of one image
  share its decoded state);
- train (augmentation on) and test (off) variants. Mesh tokens are cached per model after the first use.

    .venv/bin/python benchmarks/bench_data.py [--scenes 6] [--repeats 20]

Prints a table and writes `benchmarks/results/bench_data.json`. Each sample row gives the median wall
time and the median process CPU time (one thread, so CPU time is the single-core cost even when the
machine is shared; wall times on a shared machine are pessimistic). The 20 ms target is checked on CPU time.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, before numpy loads its BLAS
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pixarmesh.data.dataset import ObjectDataset  # noqa: E402
from pixarmesh.data.toy import generate_toy_world  # noqa: E402
from pixarmesh.io import atomic_write_text  # noqa: E402
from pixarmesh.schema import Config  # noqa: E402

TARGET_MS = 20.0


def _time_samples(ds: ObjectDataset, repeats: int, cold: bool) -> tuple[list[float], list[float]]:
    """(wall ms, process CPU ms) per sample; CPU time is what one core spends, waiting for a CPU excluded."""
    wall, cpu = [], []
    for r in range(repeats):
        i = r % len(ds)
        if cold:
            ds._images.clear()
        else:
            ds[i]  # decode its image first
        t, c = time.perf_counter(), time.process_time()
        ds[i]
        wall.append((time.perf_counter() - t) * 1000)
        cpu.append((time.process_time() - c) * 1000)
    return wall, cpu


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=6)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "bench_data.json"))
    args = ap.parse_args()
    try:
        import cv2

        cv2.setNumThreads(1)
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    from pixarmesh.preprocess import run_preprocess

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        gen = {}
        for h, w in ((60, 80), (484, 648)):
            t = time.perf_counter()
            s = generate_toy_world(Path(tmp) / f"toy{h}", args.scenes, 0, h, w)
            gen[f"{h}x{w}"] = {"seconds_per_scene": s["seconds_per_scene"], "seconds_total": round(time.perf_counter() - t, 3),
                               "seconds_catalog": s["seconds_catalog"], "objects": s["objects"]}
            rows.append((f"toy world {h}x{w}: render + write, per scene", s["seconds_per_scene"] * 1000, float("nan"), ""))
        root = Path(tmp) / "toy484"
        run_preprocess(root / "meshes", root / "processed", workers=1, progress=False, qs=(512,), targets=(800,),
                       hausdorff_samples=2000)
        samples = {}
        for train in (True, False):
            cfg = Config()
            cfg.data.root = str(root)
            cfg.data.object_points, cfg.data.scene_points = 8192, 16384
            cfg.train.stage = 2
            ds = ObjectDataset(cfg, "train", train=train)
            model_ids = ds.reader.object_table("train")["model_ids"]
            for row, k in ds.items:  # warm the per-model token cache (tokenization is once per model)
                ds.mesh_tokens(model_ids[row][k])
            for cold in (True, False):
                ts, cs = _time_samples(ds, args.repeats, cold)
                name = f"sample 8192+16384, {'augment' if train else 'no augment'}, {'cold' if cold else 'warm'}"
                med, cpu = statistics.median(ts), statistics.median(cs)
                samples[name] = {"median_ms": round(med, 3), "min_ms": round(min(ts), 3), "max_ms": round(max(ts), 3),
                                 "median_cpu_ms": round(cpu, 3)}
                rows.append((name, med, cpu, "ok" if cpu <= TARGET_MS else f"over {TARGET_MS:.0f} ms"))
    width = max(len(r[0]) for r in rows)
    print(f"{'what':<{width}}  {'wall ms':>9}  {'cpu ms':>7}  target (cpu)")
    for name, ms, cpu, note in rows:
        print(f"{name:<{width}}  {ms:>9.2f}  {cpu:>7.2f}  {note}")
    result = {"target_ms": TARGET_MS, "generation": gen, "samples": samples, "scenes": args.scenes,
              "repeats": args.repeats, "python": platform.python_version(), "machine": platform.machine(),
              "cpus": os.cpu_count()}
    atomic_write_text(args.out, json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
