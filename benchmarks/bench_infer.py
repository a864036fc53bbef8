"""Inference speed per image: the baseline, the tiny model (random weights, fixed token cap), export and preview.

Generates a toy world at full size (484 x 648 by default), preprocesses its meshes (light settings) and
runs over its test split:

- `baseline`: `pixarmesh baseline` (fit on train excluded): reconstruction seconds per image (the
  `seconds` of prediction.json) and the whole per-image wall time including PLY / GLB / preview writing;
- `tiny model`: `pixarmesh infer` with the tiny config's random weights and `--max-new-tokens CAP`, so
  every object runs to the cap (all objects of an image in one batched call): seconds per image and
  generated tokens per second;
- `preview render`: the ray-cast render of one reconstructed scene at full size, on its own.

    .venv/bin/python benchmarks/bench_infer.py [--height 484 --width 648] [--cap 256]

Prints a table and writes `benchmarks/results/bench_infer.json`. On a shared machine the wall times
are pessimistic.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pixarmesh.config import load_config, save_config  # noqa: E402
from pixarmesh.data.toy import generate_toy_world  # noqa: E402
from pixarmesh.infer.commands import baseline, infer  # noqa: E402
from pixarmesh.infer.prediction import read_prediction  # noqa: E402
from pixarmesh.io import atomic_write_text  # noqa: E402


def _random_run(run: Path, root: Path) -> None:
    """A run dir holding the tiny config and freshly initialized (seeded) weights."""
    import torch

    from pixarmesh.models.pixarmesh import build_model
    from pixarmesh.train.checkpoint import save_weights

    cfg = load_config(ROOT / "configs/toy/tiny.yaml", [f"data.root={root}"])
    torch.manual_seed(0)
    model = build_model(cfg)
    save_config(cfg, run / "config.yaml")
    save_weights(model.state_dict(), run / "checkpoints" / "last" / "model.safetensors")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=6)
    ap.add_argument("--height", type=int, default=484)
    ap.add_argument("--width", type=int, default=648)
    ap.add_argument("--cap", type=int, default=256, help="token cap per object for the random tiny model")
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/bench_infer.json"))
    args = ap.parse_args()
    from pixarmesh.preprocess import run_preprocess

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        root = tmp / "world"
        generate_toy_world(root, args.scenes, 0, args.height, args.width)
        run_preprocess(root / "meshes", root / "processed", workers=1, progress=False, qs=(512,), targets=(800,),
                       hausdorff_samples=2000)

        t = time.perf_counter()
        b = baseline(str(root), str(tmp / "baseline"))
        wall = time.perf_counter() - t  # includes fitting the class statistics on train
        n = b["images"]["done"]
        rows.append({"what": "baseline", "images": n, "objects": b["objects"]["total"],
                     "seconds_per_image": b["seconds_per_image"], "wall_s_incl_fit_and_export": wall})

        run = tmp / "run"
        _random_run(run, root)
        t = time.perf_counter()
        m = infer(str(run), str(root), str(tmp / "model"), max_new_tokens=args.cap, device="cpu")
        wall = time.perf_counter() - t
        preds = [read_prediction(p.parent) for p in (tmp / "model").glob("*/prediction.json")]
        tokens = sum(o.tokens for p in preds for o in p.objects)
        seconds = sum(p.seconds for p in preds)
        rows.append({"what": f"tiny model, cap {args.cap}", "images": m["images"]["done"], "objects": m["objects"]["total"],
                     "seconds_per_image": m["seconds_per_image"], "tokens_per_s": tokens / seconds,
                     "wall_s_incl_load_and_export": wall})

        from pixarmesh.data.front3d import PackedReader, read_ply
        from pixarmesh.geometry.boxes import transform_points
        from pixarmesh.infer.preview import render_reconstruction

        pred = read_prediction(next((tmp / "baseline").glob("*/prediction.json")).parent)
        rec = PackedReader(root).record("test", 0)
        import numpy as np

        from pixarmesh.data.augment import SceneTransform

        st = SceneTransform(np.array(pred.normalization["centre"]), pred.normalization["scale"], 0.0)
        items = []
        for o in pred.objects:
            v, f = read_ply(tmp / "baseline" / pred.uid / o.mesh)
            items.append((st.inverse_points(transform_points(np.array(o.transform), v)), f, o.class_id))
        t = time.perf_counter()
        render_reconstruction(items, rec.K, rec.wrd2cam_rect, rec.rect_inv, *rec.image.shape[:2])
        rows.append({"what": f"preview render {args.height}x{args.width}", "images": 1, "objects": len(items),
                     "seconds_per_image": time.perf_counter() - t})

    print(f"{'what':<28} {'images':>6} {'objects':>7} {'s/image':>9} {'tokens/s':>9}")
    for r in rows:
        tps = f"{r['tokens_per_s']:.0f}" if "tokens_per_s" in r else "-"
        print(f"{r['what']:<28} {r['images']:>6} {r['objects']:>7} {r['seconds_per_image']:>9.3f} {tps:>9}")
    result = {"machine": platform.platform(), "processor": platform.processor(), "size": [args.height, args.width],
              "rows": rows, "note": "wall times on a shared machine are pessimistic"}
    atomic_write_text(args.out, json.dumps(result, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
