"""Load a trained model for inference: weights from a run / checkpoint path, its resolved config beside them.

`RUN_OR_CKPT` may be a run dir, its `checkpoints/` folder, a step folder (or `last` / `best`) or a
`model.safetensors` file (`train.checkpoint.resolve_weights_path`); the run's `config.yaml` is found
by walking up from the weights (a step folder's run dir is two levels up). Data options of the
inference run (root, depth / masks inputs) override the training config; augmentation is off.
"""

from __future__ import annotations

from pathlib import Path

from pixarmesh.config import load_config
from pixarmesh.models.weights import RUN_CONFIG, find_run_config

__all__ = ["find_run_config", "load_inference_model", "inference_config", "write_run_report", "RUN_CONFIG"]


def write_run_report(checkpoint: str | Path, name: str, result: dict, out: str | Path | None = None) -> Path:
    """Write a diagnostics `result` (JSON) to `out`, by default RUN/{name}_{weights folder}.json; returns the path.

    The weights folder (step_00000400, last, ...) keeps reports of different checkpoints of a run apart.
    """
    import json

    from pixarmesh.io import atomic_write_text
    from pixarmesh.train.checkpoint import resolve_weights_path

    weights = resolve_weights_path(checkpoint)
    path = Path(out) if out else find_run_config(checkpoint).parent / f"{name}_{weights.parent.name}.json"
    atomic_write_text(path, json.dumps({**result, "weights": str(weights)}, indent=1) + "\n")
    return path


def inference_config(config_path: str | Path | None, data_root: str | Path, depth: str, masks: str,
                     overrides: list[str] | tuple[str, ...] = ()):
    """The config of an inference run: the training config (or the defaults) with the run's data inputs."""
    return load_config(config_path, [f"data.root={data_root}", f"data.depth={depth}", f"data.masks={masks}",
                                     "data.augment=false", *overrides])


def load_inference_model(checkpoint: str | Path, data_root: str | Path, depth: str = "gt", masks: str = "gt",
                         device: str | None = None, overrides: list[str] | tuple[str, ...] = ()):
    """(cfg, model in eval mode on `device`, tokenizer) of a checkpoint (`from_pretrained`, weights loaded strictly)."""
    import torch

    from pixarmesh.models.pretrained import from_pretrained

    dev = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    model = from_pretrained(checkpoint, device=dev, overrides=[
        f"data.root={data_root}", f"data.depth={depth}", f"data.masks={masks}", "data.augment=false", *overrides])
    return model.full_config, model, model.tokenizer
