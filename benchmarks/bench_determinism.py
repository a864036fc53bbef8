"""Is CPU training bit-reproducible? Trains the demo's model for a few steps and prints its weights' hash.

    .venv/bin/python benchmarks/bench_determinism.py --threads 1
    .venv/bin/python benchmarks/bench_determinism.py --threads 2 [--no-mkldnn]
    ATEN_CPU_CAPABILITY=default .venv/bin/python benchmarks/bench_determinism.py --threads 2

`configs/toy/demo.yaml` through the real trainer on `SyntheticObjects` (25 steps at batch 8 by
default), then the SHA-256 of the saved `model.safetensors`: equal hashes mean bit-identical
training. Compare runs that differ in one setting (torch threads, oneDNN, the ATen kernel level).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pixarmesh.config import load_config  # noqa: E402
from pixarmesh.tokenizers import tokenizer_from_config  # noqa: E402
from pixarmesh.train.checkpoint import weights_sha256  # noqa: E402
from pixarmesh.train.synthetic import SyntheticObjects  # noqa: E402
from pixarmesh.train.trainer import train  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=torch.get_num_threads(), help="torch intra-op threads")
    ap.add_argument("--no-mkldnn", action="store_true", help="disable oneDNN (MKL-DNN) kernels")
    ap.add_argument("--steps", type=int, default=25, help="optimizer steps")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.backends.mkldnn.enabled = not args.no_mkldnn
    os.environ["PIXARMESH_NO_PROGRESS"] = "1"
    with tempfile.TemporaryDirectory() as run:
        cfg = load_config(REPO / "configs/toy/demo.yaml", [
            f"train.run_dir={run}", f"train.max_steps={args.steps}", "train.global_batch_size=8",
            "train.micro_batch_size=8", "train.warmup_steps=5", "train.val_every=0", "train.save_every=1000",
            f"train.log_every={args.steps}", "data.num_workers=0"])
        tok = tokenizer_from_config(cfg.tokenizer)
        data = SyntheticObjects(tok, count=32, points=cfg.data.object_points, image_hw=(48, 64), seed=0)
        t0 = time.perf_counter()
        result = train(cfg, data, tokenizer=tok)
        print(f"threads={args.threads} mkldnn={not args.no_mkldnn} "
              f"aten={os.environ.get('ATEN_CPU_CAPABILITY', torch.backends.cpu.get_cpu_capability())} "
              f"loss={result.history[-1]['loss']!r} weights_sha256={weights_sha256(run)[:16]} "
              f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
