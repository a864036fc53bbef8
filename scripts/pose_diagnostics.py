"""Which pose tokens a checkpoint has learned, and which part of its boxes costs the most IoU.

Over the objects of a split (GT depth and masks, no augmentation), teacher-forced:
- the mean NLL and the mean arg-max bin error of every pose token, laid out per corner and axis
  (for BPT, per corner block and offset, and the "error" is only a distance between flattened ids);
and with greedy stage-1 decoding (`<bos> pose <sep>` only):
- the mean box IoU, and the IoU with the GT centre, size or yaw put in place of the predicted one.

    .venv/bin/python scripts/pose_diagnostics.py --checkpoint runs/demo/stage1 --data data/toy [--split test]

Prints the tables and writes `--out` (default: pose_diagnostics_SPLIT_STEP.json in the checkpoint's run dir,
STEP the folder of the weights that were loaded: step_00000600, last, ...).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pixarmesh.data.collate import collate_objects  # noqa: E402
from pixarmesh.data.dataset import ObjectDataset  # noqa: E402
from pixarmesh.eval.pose_diagnostics import iou_decomposition, pose_token_errors  # noqa: E402
from pixarmesh.infer.loading import load_inference_model, write_run_report  # noqa: E402
from pixarmesh.models.generate import SamplingConfig, generate_objects  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True, help="run dir, step folder or model.safetensors")
    p.add_argument("--data", required=True, help="dataset root")
    p.add_argument("--split", default="test")
    p.add_argument("--batch", type=int, default=16, help="objects per forward pass")
    p.add_argument("--out", default=None, help="JSON path (default: RUN/pose_diagnostics_SPLIT_STEP.json)")
    args = p.parse_args(argv)

    cfg, model, tok = load_inference_model(args.checkpoint, args.data)
    cfg.train.stage1_mesh_tokens = 0  # the pose prefix is all this reads
    ds = ObjectDataset(cfg, args.split, train=False, stage=1, tokenizer=tok)
    ds.set_epoch(0)
    device = next(model.parameters()).device
    nlls, errs, parts = [], [], []
    for start in range(0, len(ds), args.batch):
        samples = [ds[i] for i in range(start, min(start + args.batch, len(ds)))]
        batch = {k: (v.to(device) if hasattr(v, "to") else v) for k, v in collate_objects(samples, tok.pad_id).items()}
        nll, err = pose_token_errors(model, batch, tok.pose_length)
        nlls.append(nll.cpu().numpy())
        errs.append(err.cpu().numpy())
        gens = generate_objects(model, batch, tok, SamplingConfig(max_new_tokens=tok.pose_length + 2), stage1=True)
        parts += [iou_decomposition(s["corners"], g.corners, s["object_points"]) for s, g in zip(samples, gens, strict=True)]
    if not parts:
        print(f"error: no objects in split {args.split!r} of {args.data}", file=sys.stderr)
        return 2
    nll, err = np.concatenate(nlls), np.concatenate(errs).astype(np.float64)  # (N, P + 1), (N, P)
    iou = {k: float(np.mean([d[k] for d in parts])) for k in parts[0]}
    per_corner = tok.pose_length // 8  # tokens per corner (3 EdgeRunner, 2 BPT)
    result = {"checkpoint": str(args.checkpoint), "split": args.split, "objects": len(parts),
              "pose_nll": nll[:, : tok.pose_length].mean(0).reshape(8, per_corner).round(4).tolist(),
              "sep_nll": float(nll[:, -1].mean()), "bin_error": err.mean(0).reshape(8, per_corner).round(3).tolist(),
              "box_iou": iou}
    cols = ["x", "y", "z"] if per_corner == 3 else ["block", "offset"]
    unit = "bin error" if per_corner == 3 else "id distance, not bins"
    print(f"{len(parts)} objects of {args.split}; teacher-forced pose tokens (NLL | mean arg-max {unit}):")
    print("corner  " + "  ".join(f"{c:>6s}" for c in cols) + "  |  " + "  ".join(f"{c:>6s}" for c in cols))
    for c in range(8):
        print(f"{c:>6d}  " + "  ".join(f"{v:6.2f}" for v in result["pose_nll"][c]) + "  |  "
              + "  ".join(f"{v:6.2f}" for v in result["bin_error"][c]))
    names = {"iou": "as decoded", "grown": "grown to the observed points"}
    print("greedy boxes: " + ", ".join(f"IoU {names.get(k, 'with ' + k.replace('_', ' '))} {v:.3f}" for k, v in iou.items()))
    print(f"wrote {write_run_report(args.checkpoint, f'pose_diagnostics_{args.split}', result, args.out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
