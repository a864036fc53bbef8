"""What `pixarmesh infer` and `pixarmesh baseline` do, as plain functions (the CLI only parses arguments)."""

from __future__ import annotations

from pathlib import Path

from pixarmesh.infer.runner import check_resumable, read_subset, run_inference, run_inputs, run_settings

__all__ = ["infer", "baseline"]


def infer(checkpoint: str, data: str, out: str, split: str = "test", subset: str | None = None, depth: str = "gt",
          masks: str = "gt", layout: str = "pred", temperature: float = 0.0, top_k: int = 0, top_p: float = 1.0,
          seed: int = 0, max_new_tokens: int | None = None, device: str | None = None,
          gt_face_counts: bool = False, grow_boxes: float | None = None, eval_data: str | None = None,
          shard: tuple[int, int] | None = None, threads: int | None = None) -> dict:
    """Model inference over a split; returns the summary (also in `out/summary.json`).

    `eval_data`: predicted depth and masks from this evaluation-data folder (aligned Depth Pro, Grounded-SAM).
    `shard` (i, n): this process's share of the images (`run_inference`); `threads`: torch CPU threads.
    """
    if threads is not None:
        import torch

        torch.set_num_threads(threads)
    from pixarmesh.infer.loading import load_inference_model
    from pixarmesh.infer.scene import ModelPredictor
    from pixarmesh.models.generate import SamplingConfig
    from pixarmesh.train.checkpoint import weights_sha256

    cfg, model, tok = load_inference_model(checkpoint, data, depth, masks, device)
    cap = max_new_tokens if max_new_tokens is not None else cfg.model.max_seq_len - 1
    if cap < 1:
        raise ValueError(f"--max-new-tokens must be >= 1, got {cap}")
    sampling = SamplingConfig(temperature=temperature, top_k=top_k, top_p=top_p, max_new_tokens=cap, seed=seed)
    device_of = next(model.parameters()).device
    predictor = ModelPredictor(model, tok, sampling, device_of, str(checkpoint), layout, gt_face_counts, grow_boxes,
                               weights_sha256(checkpoint), precision=cfg.train.precision)
    ids = read_subset(subset, data) if subset else None
    return run_inference(predictor, cfg, split, out, ids, layout=layout, eval_data=eval_data, shard=shard)


def baseline(data: str, out: str, split: str = "test", subset: str | None = None, depth: str = "gt",
             masks: str = "gt", train_split: str | None = None, max_candidates: int = 32, points: int = 2000,
             seed: int = 0, use_classes: bool = True, eval_data: str | None = None) -> dict:
    """Fit the baseline on the train split, run it over `split`; returns the summary.

    `use_classes=False`: the all-classes statistics for every object (see `BaselinePredictor`).
    """
    from pixarmesh.data.front3d import PackedReader
    from pixarmesh.infer.baseline import BaselinePredictor, fit_baseline, write_stats
    from pixarmesh.infer.loading import inference_config

    cfg = inference_config(None, data, depth, masks, ["data.object_points=64", "data.scene_points=64"])
    train_split = train_split or cfg.data.train_split
    predictor = BaselinePredictor(None, f"baseline fitted on split {train_split!r} of {data}", use_classes,
                                  {"train_split": train_split, "max_candidates": max_candidates, "points": points, "seed": seed})
    check_resumable(out, run_settings(predictor, run_inputs(cfg, "pred", eval_data)))  # before the (slow) fit and its file
    ids = read_subset(subset, data) if subset else None  # a bad subset file fails before the fit
    reader = PackedReader(data)
    predictor.stats = fit_baseline(reader, reader.root / cfg.data.processed_dir, train_split, max_candidates, points, seed)
    Path(out).mkdir(parents=True, exist_ok=True)
    write_stats(Path(out) / "baseline_stats.json", predictor.stats, train_split)
    return run_inference(predictor, cfg, split, out, ids, layout="pred", eval_data=eval_data)

