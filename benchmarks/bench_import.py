"""Importing a paper-size PixARMesh-EdgeRunner checkpoint: wall time and peak memory.

Writes a synthetic checkpoint in the official layout (tree (a) of tests/fixtures/official_keys.txt:
422 tensors, 767,345,032 values, random, bf16 on disk as released, with the post-LN OPT config.json),
then runs `pixarmesh import-weights edgerunner` on it in a fresh process and reports that process's
wall time and peak resident memory (ru_maxrss of the child), the file sizes, and the report's counts.

    .venv/bin/python benchmarks/bench_import.py [--keep DIR]

Prints a table and writes `benchmarks/results/bench_import.json`.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from safetensors.torch import save_file

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "models"))

from test_import_paper_size import OPT_CONFIG, official_tree  # noqa: E402

from pixarmesh.io import atomic_write_text  # noqa: E402


def write_checkpoint(folder: Path) -> int:
    """The synthetic bf16 checkpoint; returns its element count."""
    tree, _, elements = official_tree("a_pixarmesh_edgerunner(post-LN")
    g = torch.Generator().manual_seed(0)
    tensors = {}
    for name, shape in tree.items():
        t = torch.randn(shape, generator=g, dtype=torch.float32).mul_(0.02).to(torch.bfloat16)
        if name.endswith("point_embed.basis"):
            f = shape[1] // 3
            t = torch.zeros(shape)
            for a in range(3):
                t[a, a * f:(a + 1) * f] = (2.0 ** torch.arange(f)) * torch.pi
            t = t.to(torch.bfloat16)  # 2^k pi rounded as a bf16 file holds it (the report notes it)
        tensors[name] = t
    folder.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(folder / "model.safetensors"))
    (folder / "config.json").write_text(json.dumps(OPT_CONFIG))
    return elements


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", default=None, help="folder to write the checkpoint and the run dir in (default: a temp dir)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(dir=args.keep) as tmp:
        src, out = Path(tmp) / "src", Path(tmp) / "run"
        t0 = time.perf_counter()
        elements = write_checkpoint(src)
        write_s = time.perf_counter() - t0
        before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "pixarmesh", "import-weights", "edgerunner", str(src), "--out", str(out)],
                           capture_output=True, text=True, cwd=ROOT)
        import_s = time.perf_counter() - t0
        peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        if r.returncode != 0:
            raise SystemExit(f"import failed:\n{r.stderr}")
        report = json.loads((out / "import_report.json").read_text())
        row = {"elements": elements, "source_bytes": (src / "model.safetensors").stat().st_size,
               "imported_bytes": (out / "checkpoints/last/model.safetensors").stat().st_size,
               "write_synthetic_s": round(write_s, 1), "import_s": round(import_s, 1),
               "import_peak_rss_mb": round(peak_mb), "children_rss_before_mb": round(before / 1024),
               "counts": report["counts"], "summary": r.stdout.strip().splitlines()[0]}
    result = {"machine": platform.platform(), "cpu_threads": torch.get_num_threads(), "torch": torch.__version__,
              "import": row}
    print(f"{'elements':>12} {'source GB (bf16)':>17} {'imported GB (fp32)':>19} {'import s':>9} {'peak RSS GB':>12}")
    print(f"{elements:>12,} {row['source_bytes'] / 1e9:>17.2f} {row['imported_bytes'] / 1e9:>19.2f} "
          f"{import_s:>9.1f} {peak_mb / 1024:>12.2f}")
    print(row["summary"])
    path = ROOT / "benchmarks" / "results" / "bench_import.json"
    atomic_write_text(path, json.dumps(result, indent=1) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
