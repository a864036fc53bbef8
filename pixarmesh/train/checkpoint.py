"""Checkpoints: safetensors weights plus training state, written atomically, resumed safely.

Layout under `RUN_DIR/checkpoints/`:

    step_00001000/model.safetensors     weights (the frozen image encoder is never in the state dict)
    step_00001000/training_state.pt     optimizer, step, world size, config (the RNG is reseeded per
                                        micro-batch and the data order is a function of the step)
    step_00001000/meta.json             step, metrics, file sizes and SHA-256 checksums (written last:
                                        marks completeness)
    last -> step_00001000               symlink to the newest checkpoint
    best -> step_00000800               symlink to the best validation checkpoint

A step folder is built under a temporary name and renamed into place, and the symlinks are swapped
atomically, so a crash leaves either the old or the new checkpoint, never half of one. Resuming walks
the step folders from the newest down and takes the first that is complete, readable and matches
the checksums in its meta.json (a same-size corruption is caught too), warning about each one it
skips. Reading weights for inference checks them against the meta.json beside them, when there is one. Loading weights into a model reports every missing, unexpected and
shape-mismatched key and fails unless each kind is explicitly allowed: nothing is silently
re-initialized. The weight-file helpers live with the model (`pixarmesh.models.weights`) and are
re-exported here.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors.torch import load_file

from pixarmesh.io import atomic_dir, atomic_write_text
from pixarmesh.models.weights import (
    META,
    WEIGHTS,
    LoadReport,
    WeightLoadError,
    check_files,
    file_sha256,
    load_report,
    load_state_into,
    read_weights,
    resolve_weights_path,
    save_weights,
    weights_sha256,
)

__all__ = [
    "CheckpointManager",
    "LoadedCheckpoint",
    "LoadReport",
    "WeightLoadError",
    "load_report",
    "load_state_into",
    "read_weights",
    "resolve_weights_path",
    "weights_sha256",
    "save_weights",
]

STATE = "training_state.pt"
_STEP_RE = re.compile(r"^step_(\d+)$")


@dataclass
class LoadedCheckpoint:
    path: Path  # the step folder
    step: int
    weights: dict[str, torch.Tensor]
    training_state: dict
    meta: dict


class CheckpointManager:
    """Saves step checkpoints under `run_dir/checkpoints`, keeps the last K and the best, resumes."""

    def __init__(self, run_dir: str | Path, keep_last: int = 3):
        self.dir = Path(run_dir) / "checkpoints"
        self.keep_last = max(1, keep_last)

    def step_dirs(self) -> list[tuple[int, Path]]:
        """Complete-looking step folders, oldest first."""
        if not self.dir.is_dir():
            return []
        out = []
        for p in self.dir.iterdir():
            m = _STEP_RE.match(p.name)
            if m and p.is_dir() and not p.is_symlink():
                out.append((int(m.group(1)), p))
        return sorted(out)

    def save(self, step: int, weights: dict[str, torch.Tensor], training_state: dict,
             metrics: dict | None = None, is_best: bool = False) -> Path:
        """Write checkpoint `step` atomically, point `last` (and `best`) at it, prune old ones."""
        target = self.dir / f"step_{step:08d}"
        with atomic_dir(target) as tmp:
            save_weights(weights, tmp / WEIGHTS)
            torch.save(training_state, tmp / STATE)
            meta = {"step": step, "metrics": metrics or {},
                    "sizes": {name: (tmp / name).stat().st_size for name in (WEIGHTS, STATE)},
                    "sha256": {name: file_sha256(tmp / name) for name in (WEIGHTS, STATE)}}
            atomic_write_text(tmp / META, json.dumps(meta, indent=2))
        self._point("last", target)
        if is_best:
            self._point("best", target)
        self.prune()
        return target

    def _point(self, name: str, target: Path) -> None:
        link = self.dir / name
        tmp = self.dir / f".{name}.tmp"
        tmp.unlink(missing_ok=True)
        os.symlink(target.name, tmp)
        os.replace(tmp, link)

    def _target(self, name: str) -> Path | None:
        link = self.dir / name
        return link.resolve() if link.is_symlink() and link.exists() else None

    def prune(self) -> None:
        """Delete step folders beyond the newest `keep_last`, never the ones `last` or `best` name."""
        keep = {self._target("last"), self._target("best")}
        steps = self.step_dirs()
        for _, path in steps[: max(0, len(steps) - self.keep_last)]:
            if path.resolve() not in keep:
                shutil.rmtree(path, ignore_errors=True)

    def _read(self, step: int, path: Path) -> LoadedCheckpoint:
        meta = json.loads((path / META).read_text())
        check_files(path, meta)
        weights = load_file(str(path / WEIGHTS))
        state = torch.load(path / STATE, map_location="cpu", weights_only=False)
        return LoadedCheckpoint(path=path, step=int(meta["step"]), weights=weights, training_state=state, meta=meta)

    def latest_valid(self) -> LoadedCheckpoint | None:
        """The newest checkpoint that reads back completely; warns about each broken one it skips."""
        for step, path in reversed(self.step_dirs()):
            try:
                return self._read(step, path)
            except Exception as e:  # any unreadable piece makes the checkpoint unusable
                warnings.warn(f"checkpoint {path} is unreadable ({type(e).__name__}: {e}); "
                              f"falling back to the previous one", stacklevel=2)
        return None
