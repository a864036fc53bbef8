"""Weight files of a model: safetensors read and written atomically, loaded strictly, found from a path.

`resolve_weights_path` finds the `model.safetensors` a user means (a file, a checkpoint folder, a
checkpoints/ folder or a run dir); `find_run_config` the run's `config.yaml` beside it. Loading
into a model reports every missing, unexpected and shape-mismatched key and fails unless each kind
is explicitly allowed: nothing is silently re-initialized. Training checkpoints
(`pixarmesh.train.checkpoint`) and `from_pretrained` both use these.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from pixarmesh.errors import UserError

__all__ = ["WEIGHTS", "RUN_CONFIG", "META", "WeightLoadError", "LoadReport", "save_weights", "resolve_weights_path",
           "file_sha256", "check_files", "weights_sha256", "read_weights", "load_report", "load_state_into",
           "find_run_config"]

WEIGHTS = "model.safetensors"
RUN_CONFIG = "config.yaml"
META = "meta.json"  # a checkpoint folder's record of its files' sizes and SHA-256 checksums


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


def find_run_config(checkpoint: str | Path) -> Path:
    """The `config.yaml` of the run a checkpoint belongs to, or FileNotFoundError naming where it looked."""
    p = Path(checkpoint)
    weights = resolve_weights_path(p)
    candidates = ([p] if p.is_dir() else []) + [weights.parent, weights.parent.parent, weights.parent.parent.parent]
    for c in candidates:
        if (c / RUN_CONFIG).is_file():
            return c / RUN_CONFIG
    raise FileNotFoundError(f"{checkpoint}: no {RUN_CONFIG} in {', '.join(str(c) for c in candidates)}")
