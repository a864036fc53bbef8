"""Generation speed: KV cache vs recomputing, batch cost, and bf16 decode rates of the paper presets.

CPU part (the tiny preset, `configs/models/tiny.yaml`, float32):
- ``cache_speedup``: seconds to generate N tokens (default 1,024) recomputing the whole prefix every
  step, divided by the seconds with the KV cache (target >= 10);
- ``batch8_over_batch1``: seconds for 8 objects in one batch / seconds for one object, N tokens each,
  with the cache (target <= 2).
GPU part (only when CUDA is available; otherwise the table says "no GPU"): random-weight decoders of
the two paper presets (`configs/models/edgerunner.yaml`, `configs/models/bpt.yaml`) in bf16: decode
tokens/s at batch 1 and 8 (after the prefill), and the seconds to decode a scene of 8 objects x 7,000
tokens (paper, A100: 4.5 minutes per scene, encoder included).

Timed rows use `generate_tokens` without a grammar and with no stop token, so every row decodes
exactly N tokens (a random-weight model under the grammar would stop at random places); the grammar
costs one (B, V) gather per step on top. Each timing is the best of `--repeats` runs after a warm-up.

    .venv/bin/python benchmarks/bench_generate.py [--tokens 1024] [--repeats 3] [--scene-tokens 7000]

Prints a table and writes `benchmarks/results/bench_generate.json`.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pixarmesh.config import load_config  # noqa: E402
from pixarmesh.io import atomic_write_text  # noqa: E402
from pixarmesh.models.generate import SamplingConfig, generate_tokens  # noqa: E402
from pixarmesh.models.pixarmesh import build_model  # noqa: E402


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_decode(decoder, cond, tokens: int, use_cache: bool, repeats: int) -> float:
    """Best wall-clock seconds to decode `tokens` tokens for every row of `cond` (after one warm-up)."""
    s = SamplingConfig(max_new_tokens=tokens, use_cache=use_cache)
    warm = SamplingConfig(max_new_tokens=min(tokens, 16), use_cache=use_cache)
    generate_tokens(decoder, cond, 1, None, warm)
    best = float("inf")
    for _ in range(repeats):
        _sync(cond.device)
        t0 = time.perf_counter()
        rows = generate_tokens(decoder, cond, 1, None, s)
        _sync(cond.device)
        best = min(best, time.perf_counter() - t0)
        assert all(len(r["tokens"]) == tokens + 1 for r in rows)
    return best


def decode_step_rate(decoder, cond, tokens: int, repeats: int) -> float:
    """Decode tokens/s over all rows, prefill excluded: (t(N) - t(1)) measured with the cache."""
    t_full = time_decode(decoder, cond, tokens, True, repeats)
    t_one = time_decode(decoder, cond, 1, True, repeats)
    return cond.shape[0] * (tokens - 1) / max(t_full - t_one, 1e-9)


def cpu_part(args) -> dict:
    torch.set_num_threads(args.threads)
    cfg = load_config(ROOT / "configs/models/tiny.yaml")
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    dec = model.decoder
    n = args.tokens
    cond1 = torch.randn(1, cfg.model.num_latents, cfg.model.latent_dim)
    cond8 = torch.randn(8, cfg.model.num_latents, cfg.model.latent_dim)
    # interleave the batch-1 and batch-8 runs so a load change on a shared machine hits both alike
    t_cache = t_batch8 = float("inf")
    for _ in range(args.repeats):
        t_cache = min(t_cache, time_decode(dec, cond1, n, True, 1))
        t_batch8 = min(t_batch8, time_decode(dec, cond8, n, True, 1))
    t_nocache = time_decode(dec, cond1, n, False, max(1, args.repeats - 2))
    return {
        "model": f"tiny (configs/models/tiny.yaml), float32, CPU threads={torch.get_num_threads()}",
        "tokens": n,
        "seconds_cached_b1": t_cache,
        "seconds_uncached_b1": t_nocache,
        "cache_speedup": t_nocache / t_cache,
        "seconds_cached_b8": t_batch8,
        "batch8_over_batch1": t_batch8 / t_cache,
    }


def gpu_part(args, device: torch.device | None = None) -> dict:
    """The paper-preset rows; `device` defaults to CUDA (another device only to check the code path)."""
    if device is None:
        if not torch.cuda.is_available():
            return {"status": "no GPU"}
        device = torch.device("cuda")
    cuda = device.type == "cuda"
    out = {"status": "ok", "device": torch.cuda.get_device_name(device) if cuda else str(device)}
    for preset in ("edgerunner", "bpt"):
        cfg = load_config(ROOT / f"configs/models/{preset}.yaml",
                          ["model.image_features=false", *getattr(args, "override", [])])
        torch.manual_seed(0)
        with torch.device(device):
            model = build_model(cfg)
        dec = model.decoder.to(torch.bfloat16).eval()
        del model
        m = cfg.model
        row = {}
        for b in (1, 8):
            cond = torch.randn(b, m.num_latents, m.latent_dim, device=device, dtype=torch.bfloat16)
            row[f"tokens_per_s_b{b}"] = decode_step_rate(dec, cond, args.rate_tokens, 1)
        cond = torch.randn(8, m.num_latents, m.latent_dim, device=device, dtype=torch.bfloat16)
        if args.scene_tokens > 0:
            row[f"scene_8x{args.scene_tokens}_seconds"] = time_decode(dec, cond, args.scene_tokens, True, 1)
        if cuda:
            row["peak_memory_gib"] = torch.cuda.max_memory_allocated(device) / 2**30
        out[preset] = row
        print(f"  {preset}: {row}", flush=True)
        del dec
        if cuda:
            torch.cuda.empty_cache()
            torch.cuda.reset_peak_memory_stats(device)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tokens", type=int, default=1024, help="generated tokens for the CPU rows")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per row (best is kept)")
    ap.add_argument("--rate-tokens", type=int, default=256, help="GPU: tokens decoded for the tokens/s rows")
    ap.add_argument("--scene-tokens", type=int, default=7000, help="GPU: tokens per object of the 8-object scene (0 skips)")
    ap.add_argument("--threads", type=int, default=1,
                    help="CPU threads for the CPU part (1: stable numbers on a shared machine)")
    ap.add_argument("--override", action="append", default=[],
                    help="GPU part: a config override for both presets (e.g. a smaller model to check the code)")
    ap.add_argument("--skip-cpu", action="store_true", help="only the GPU part")
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/bench_generate.json"), help="JSON output")
    args = ap.parse_args(argv)

    result = {"platform": platform.platform(), "torch": torch.__version__}
    if not args.skip_cpu:
        result["cpu"] = cpu_part(args)
        c = result["cpu"]
        print(f"CPU  {c['model']}, {c['tokens']} generated tokens")
        print(f"  {'row':<34}{'value':>12}  target")
        print(f"  {'uncached b1 (s)':<34}{c['seconds_uncached_b1']:>12.3f}")
        print(f"  {'cached b1 (s)':<34}{c['seconds_cached_b1']:>12.3f}")
        print(f"  {'cache speed-up (x)':<34}{c['cache_speedup']:>12.1f}  >= 10")
        print(f"  {'cached b8 (s)':<34}{c['seconds_cached_b8']:>12.3f}")
        print(f"  {'batch 8 / batch 1 (x)':<34}{c['batch8_over_batch1']:>12.2f}  <= 2")
    result["gpu"] = gpu_part(args)
    g = result["gpu"]
    if g["status"] != "ok":
        print(f"GPU  {g['status']}")
    else:
        print(f"GPU  {g['device']}, bf16, random weights")
        for preset in ("edgerunner", "bpt"):
            for k, v in g[preset].items():
                print(f"  {preset + ' ' + k:<44}{v:>12.1f}")
    atomic_write_text(Path(args.out), json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
