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
re-initialized.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from pixarmesh.errors import UserError
from pixarmesh.io import atomic_dir, atomic_write_text

__all__ = [
    "CheckpointManager",
    "LoadedCheckpoint",
    "WeightLoadError",
    "load_report",
    "load_state_into",
    "read_weights",
    "resolve_weights_path",
    "weights_sha256",
    "save_weights",
]

WEIGHTS = "model.safetensors"
STATE = "training_state.pt"
META = "meta.json"
_STEP_RE = re.compile(r"^step_(\d+)$")


class WeightLoadError(UserError, RuntimeError):
    """Weights that do not fit the model, listing every offending key."""


def save_weights(state_dict: dict[str, torch.Tensor], path: str | Path) -> None:
    """Write a state dict as safetensors (atomically). Tied tensors are stored once per name."""
    seen: set[int] = set()
    tensors = {}
    for name, t in state_dict.items():
        t = t.detach()
        ptr = t.untyped_storage().data_ptr() if t.device.type != "meta" else id(t)
        # safetensors refuses tensors that share storage; copy the second and later sharers
        tensors[name] = t.cpu().clone().contiguous() if ptr in seen else t.cpu().contiguous()
        seen.add(ptr)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        save_file(tensors, str(tmp))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def resolve_weights_path(path: str | Path) -> Path:
    """The `model.safetensors` a user means: a file, a checkpoint folder, a checkpoints/ folder or a run dir."""
    p = Path(path)
    for candidate in (p, p / WEIGHTS, p / "last" / WEIGHTS, p / "checkpoints" / "last" / WEIGHTS):
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(
        f"no weights at {p}: expected a .safetensors file, a checkpoint folder with {WEIGHTS}, "
        f"or a run directory with checkpoints/last/{WEIGHTS}"
    )


def file_sha256(file: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    import hashlib

    digest = hashlib.sha256()
    with open(file, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def weights_sha256(path: str | Path) -> str:
    """Hex SHA-256 of the weights file at `path` (see `resolve_weights_path`): which weights made a result."""
    return file_sha256(resolve_weights_path(path))


def check_files(folder: Path, meta: dict) -> None:
    """Raise ValueError naming the file when a checkpoint file's size or checksum differs from `meta`."""
    for name, size in meta.get("sizes", {}).items():
        actual = (folder / name).stat().st_size
        if actual != size:
            raise ValueError(f"{folder / name} has {actual} bytes, expected {size} (truncated?)")
    for name, expected in meta.get("sha256", {}).items():
        if file_sha256(folder / name) != expected:
            raise ValueError(f"{folder / name} does not match the SHA-256 in {folder / META} (corrupted)")


def read_weights(path: str | Path) -> dict[str, torch.Tensor]:
    """Load the state dict at `path` (see `resolve_weights_path`) on the CPU, checked against its meta.json if any."""
    file = resolve_weights_path(path)
    try:
        if (file.parent / META).is_file():  # a checkpoint folder: its meta.json records this file
            meta = json.loads((file.parent / META).read_text())
            check_files(file.parent, {k: {file.name: meta[k][file.name]} for k in ("sizes", "sha256")
                                      if file.name in meta.get(k, {})})
        return load_file(str(file))
    except Exception as e:  # safetensors' own error type differs across versions
        raise WeightLoadError(f"{file}: cannot read weights: {e}") from None


@dataclass
class LoadReport:
    missing: list[str] = field(default_factory=list)  # in the model, not in the file
    unexpected: list[str] = field(default_factory=list)  # in the file, not in the model
    mismatched: list[tuple[str, tuple, tuple]] = field(default_factory=list)  # (key, file shape, model shape)

    @property
    def clean(self) -> bool:
        return not (self.missing or self.unexpected or self.mismatched)

    def describe(self) -> str:
        lines = []
        if self.missing:
            lines.append(f"{len(self.missing)} missing key(s): " + ", ".join(self.missing))
        if self.unexpected:
            lines.append(f"{len(self.unexpected)} unexpected key(s): " + ", ".join(self.unexpected))
        if self.mismatched:
            lines.append(f"{len(self.mismatched)} shape mismatch(es): " + ", ".join(
                f"{k} (file {tuple(a)} vs model {tuple(b)})" for k, a, b in self.mismatched))
        return "; ".join(lines) or "all keys match"


def load_report(model: torch.nn.Module, state: dict[str, torch.Tensor]) -> LoadReport:
    """Compare a state dict with a model's own, key by key."""
    own = model.state_dict()
    report = LoadReport()
    report.missing = sorted(k for k in own if k not in state)
    report.unexpected = sorted(k for k in state if k not in own)
    report.mismatched = sorted((k, tuple(state[k].shape), tuple(own[k].shape))
                               for k in own if k in state and state[k].shape != own[k].shape)
    return report


def load_state_into(model: torch.nn.Module, state: dict[str, torch.Tensor], *, source: str = "weights",
                    allow_missing: bool = False, allow_unexpected: bool = False,
                    allow_mismatched: bool = False) -> LoadReport:
    """Load `state` into `model`; raise `WeightLoadError` unless every deviation is allowed.

    Allowed missing keys keep the model's current values, allowed mismatched keys are skipped (and
    keep theirs); each is named in a warning, never passed over silently.
    """
    report = load_report(model, state)
    refused = []
    if report.missing and not allow_missing:
        refused.append("missing")
    if report.unexpected and not allow_unexpected:
        refused.append("unexpected")
    if report.mismatched and not allow_mismatched:
        refused.append("mismatched")
    if refused:
        raise WeightLoadError(f"{source} do not fit the model ({'/'.join(refused)} not allowed): {report.describe()}")
    if not report.clean:
        warnings.warn(f"{source}: loading with {report.describe()}", stacklevel=2)
    skip = {k for k, _, _ in report.mismatched} | set(report.unexpected)
    model.load_state_dict({k: v for k, v in state.items() if k not in skip}, strict=False)
    return report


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
