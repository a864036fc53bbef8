"""Training throughput: tokens/s, padding fraction and (on GPU) model FLOPs utilization.

    .venv/bin/python benchmarks/bench_train.py            # CPU: tiny model through the real trainer
    .venv/bin/python benchmarks/bench_train.py --gpu      # + both paper presets in bf16 (needs CUDA)

CPU: the tiny preset trained by `pixarmesh.train.trainer.train` on synthetic objects whose mesh
lengths vary like a real set, with and without length-aware batching (padding fraction and tokens/s).
GPU: forward + backward + AdamW steps of the paper-scale EdgeRunner and BPT models on synthetic batches
of the paper's sequence length (~7,000 mesh tokens); FLOPs are counted once with torch's
FlopCounterMode (matmuls and attention, x3 for the backward) and divided by the device's dense bf16
peak. Prints a table and writes benchmarks/results/bench_train.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pixarmesh.config import load_config  # noqa: E402
from pixarmesh.tokenizers import tokenizer_from_config  # noqa: E402
from pixarmesh.train.synthetic import SyntheticObjects  # noqa: E402

PEAK_BF16 = {"H100": 989e12, "H200": 989e12, "A100": 312e12, "L40S": 362e12}  # dense tensor-core FLOP/s


def varied_lengths(tokenizer, count: int, seed: int = 0, mean_tokens: int = 300) -> SyntheticObjects:
    """Synthetic objects whose mesh lengths follow a long-tailed distribution (like real sets)."""
    data = SyntheticObjects(tokenizer, count=count, seed=seed, points=256)
    rng = np.random.default_rng(seed)
    lengths = np.clip(rng.lognormal(np.log(mean_tokens), 0.6, size=count).astype(int), 16, 1500)
    data._seqs = [SyntheticObjects(tokenizer, count=1, seed=seed + i, mesh_tokens=int(n))._seqs[0]
                  for i, n in enumerate(lengths)]
    data.lengths = np.array([len(s[0][0]) for s in data._seqs])
    return data


def bench_cpu(steps: int) -> list[dict]:
    os.environ["PIXARMESH_NO_PROGRESS"] = "1"
    from pixarmesh.train.trainer import train

    rows = []
    for window in (0, 50):
        with tempfile.TemporaryDirectory() as tmp:
            cfg = load_config(REPO / "configs/toy/tiny.yaml", [
                f"train.run_dir={tmp}", f"train.max_steps={steps}", "train.global_batch_size=8",
                "train.micro_batch_size=8", "train.val_every=0", "train.save_every=100000", "train.log_every=1",
                f"train.bucket_window={window}", "data.num_workers=0", "model.max_seq_len=2048"])
            tok = tokenizer_from_config(cfg.tokenizer)
            data = varied_lengths(tok, count=256)
            t0 = time.perf_counter()
            res = train(cfg, data, tokenizer=tok)
            wall = time.perf_counter() - t0
            logged = [h for h in res.history if "tokens_per_s" in h]
            rows.append({"setting": f"cpu tiny, bucket_window={window}",
                         "tokens_per_s": float(np.median([h["tokens_per_s"] for h in logged])),
                         "padding_fraction": float(np.mean([h["padding_fraction"] for h in logged])),
                         "steps": steps, "wall_s": wall})
    return rows


def bench_gpu(preset: str, micro: int, mesh_tokens: int, steps: int) -> dict:
    from torch.utils.flop_counter import FlopCounterMode

    from pixarmesh.models.pixarmesh import build_model
    from pixarmesh.train.optim import build_optimizer

    cfg = load_config(REPO / f"configs/front3d/{preset}/stage2.yaml", ["model.image_encoder=random"])
    tok = tokenizer_from_config(cfg.tokenizer)
    device = torch.device("cuda")
    model = build_model(cfg, tok).to(device)
    opt = build_optimizer(model, cfg.train)
    data = SyntheticObjects(tok, count=micro, points=cfg.data.object_points, image_hw=(484, 648),
                            mesh_tokens=mesh_tokens)
    batch = data.collate([data.sample(i, 0) for i in range(micro)])
    batch["scene_points"] = torch.rand(micro, cfg.data.scene_points, 3) * 2 - 1
    batch["scene_uv"] = torch.rand(micro, cfg.data.scene_points, 2) * 2 - 1
    if cfg.data.point_normals:
        batch["object_normals"] = torch.nn.functional.normalize(torch.randn_like(batch["object_points"]), dim=-1)
        batch["scene_normals"] = torch.nn.functional.normalize(torch.randn_like(batch["scene_points"]), dim=-1)
    batch = {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
    tokens = int((batch["types"] != 0).sum())

    def step():
        with torch.autocast("cuda", dtype=torch.bfloat16):
            loss = model(batch)["loss"]
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        opt.zero_grad(set_to_none=True)

    with FlopCounterMode(display=False) as counter:
        with torch.autocast("cuda", dtype=torch.bfloat16):
            model(batch)["loss"].backward()
    opt.zero_grad(set_to_none=True)
    flops = counter.get_total_flops()  # forward + backward, as traced
    step()
    torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    torch.cuda.synchronize()
    dt = (time.perf_counter() - t0) / steps
    name = torch.cuda.get_device_name()
    peak = next((v for k, v in PEAK_BF16.items() if k in name), None)
    return {"setting": f"{preset} bf16 micro {micro} x {mesh_tokens} mesh tokens", "device": name,
            "tokens_per_s": tokens / dt, "step_s": dt, "tflops": flops / dt / 1e12,
            "mfu": flops / dt / peak if peak else None,
            "max_memory_gb": torch.cuda.max_memory_allocated() / 2**30}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=8, help="optimizer steps per CPU setting")
    ap.add_argument("--gpu", action="store_true", help="also run the paper presets (needs CUDA)")
    ap.add_argument("--gpu-steps", type=int, default=5)
    ap.add_argument("--mesh-tokens", type=int, default=7000)
    ap.add_argument("--out", default=str(REPO / "benchmarks/results/bench_train.json"))
    args = ap.parse_args()
    rows = bench_cpu(args.steps)
    if args.gpu:
        if not torch.cuda.is_available():
            rows.append({"setting": "paper presets", "note": "no GPU: skipped"})
        else:
            for preset, micro in (("edgerunner", 1), ("bpt", 2)):
                rows.append(bench_gpu(preset, micro, args.mesh_tokens, args.gpu_steps))
    print(f"{'setting':58s} {'tokens/s':>10s} {'padding':>8s} {'MFU':>6s}")
    for r in rows:
        pad = f"{r['padding_fraction']:.3f}" if "padding_fraction" in r else "-"
        mfu = f"{r['mfu']:.1%}" if r.get("mfu") else "-"
        tps = f"{r['tokens_per_s']:.0f}" if "tokens_per_s" in r else r.get("note", "-")
        print(f"{r['setting']:58s} {tps:>10s} {pad:>8s} {mfu:>6s}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    from pixarmesh.io import atomic_write_text

    atomic_write_text(out, json.dumps({"rows": rows, "torch": torch.__version__}, indent=2))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
