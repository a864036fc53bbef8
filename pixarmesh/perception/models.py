"""Loading the three perception models (Depth Pro, GroundingDINO, SAM) from a local folder or a hub id.

`resolve_model(spec, role)` decides, before anything is loaded, where a model comes from: an existing
local folder (it must hold `config.json` and weights), or a Hugging Face hub id that is already in the
local cache (or, when `HF_HUB_OFFLINE` is not set and one quick probe finds it on the hub, one that
`from_pretrained` downloads). A missing model raises `ModelNotFoundError` at once, naming what to
download and where to put it; `load_perception_models` resolves all three before loading any, so a
run over a folder of photos never fails half-way for a missing model.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from pixarmesh.errors import UserError

__all__ = ["ModelRole", "ROLES", "ModelNotFoundError", "resolve_model", "LoadedModel", "PerceptionModels",
           "load_model", "load_perception_models", "default_device"]

PROBE_TIMEOUT_S = 10.0
WEIGHT_FILES = ("model.safetensors", "pytorch_model.bin", "model.safetensors.index.json",
                "pytorch_model.bin.index.json")


@dataclass(frozen=True)
class ModelRole:
    key: str
    name: str  # human name, in messages
    hub_id: str  # the default (the checkpoint the paper's pipeline uses)
    folder: str  # suggested local folder
    flag: str  # the command-line option that takes it
    model_type: str  # transformers `config.model_type`


ROLES = {
    "depth": ModelRole("depth", "Depth Pro", "apple/DepthPro-hf", "models/depth-pro", "--depth-model", "depth_pro"),
    "detector": ModelRole("detector", "GroundingDINO", "IDEA-Research/grounding-dino-base",
                          "models/grounding-dino-base", "--seg-models (first path)", "grounding-dino"),
    "segmenter": ModelRole("segmenter", "SAM", "facebook/sam-vit-huge", "models/sam-vit-huge",
                           "--seg-models (second path)", "sam"),
}


class ModelNotFoundError(UserError, FileNotFoundError):
    """A perception model is neither a usable local folder nor an available hub id."""


def _hint(role: ModelRole) -> str:
    return (f"download {role.hub_id} (e.g. `hf download {role.hub_id} --local-dir {role.folder}`) "
            f"and pass {role.flag} {role.folder}")


def _offline() -> bool:
    return os.environ.get("HF_HUB_OFFLINE", "").strip().lower() in ("1", "true", "yes", "on")


def _looks_like_path(spec: str) -> bool:
    return spec.startswith((".", "/", "~")) or spec.count("/") != 1


def resolve_model(spec: str | os.PathLike | None, role: str | ModelRole) -> str:
    """The local folder or hub id to load `role` from (default: its hub id), or `ModelNotFoundError`."""
    role = ROLES[role] if isinstance(role, str) else role
    spec = str(spec) if spec is not None else role.hub_id
    path = Path(spec).expanduser()
    if path.exists():
        if not path.is_dir():
            raise ModelNotFoundError(f"{role.name} model {path}: not a folder; {_hint(role)}")
        if not (path / "config.json").is_file():
            raise ModelNotFoundError(f"{role.name} model {path}: no config.json in the folder; {_hint(role)}")
        if not any((path / f).is_file() for f in WEIGHT_FILES):
            raise ModelNotFoundError(f"{role.name} model {path}: no weights ({' / '.join(WEIGHT_FILES[:2])}) "
                                     f"in the folder; {_hint(role)}")
        return str(path)
    if _looks_like_path(spec):
        raise ModelNotFoundError(f"{role.name} model {spec}: folder not found; {_hint(role)}")
    from huggingface_hub import try_to_load_from_cache

    cached = try_to_load_from_cache(spec, "config.json")
    if isinstance(cached, str):
        return spec
    if _offline():
        raise ModelNotFoundError(f"{role.name} model {spec}: not a local folder and not in the Hugging Face "
                                 f"cache (HF_HUB_OFFLINE is set); {_hint(role)}")
    from huggingface_hub import HfApi

    try:  # one quick probe, so an unreachable hub or an unknown id fails now, not after download retries
        HfApi().model_info(spec, timeout=PROBE_TIMEOUT_S)
    except Exception as e:  # connection errors, unknown repositories, gated repositories ...
        raise ModelNotFoundError(f"{role.name} model {spec}: not a local folder, not in the Hugging Face cache, "
                                 f"and the hub cannot provide it ({type(e).__name__}: {e}); {_hint(role)}") from None
    return spec  # from_pretrained downloads it


@dataclass
class LoadedModel:
    role: ModelRole
    source: str  # folder or hub id
    processor: object
    model: object  # torch.nn.Module in eval mode on `device`
    device: str


@dataclass
class PerceptionModels:
    depth: LoadedModel
    detector: LoadedModel
    segmenter: LoadedModel


def default_device() -> str:
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def _classes(role: ModelRole):
    import transformers as tf

    if role.key == "depth":
        from pixarmesh.perception.depth import DepthProPreprocessor

        return DepthProPreprocessor, tf.DepthProForDepthEstimation
    if role.key == "detector":
        return tf.AutoProcessor, tf.GroundingDinoForObjectDetection
    return tf.AutoProcessor, tf.SamModel


def load_model(spec, role: str | ModelRole, device: str | None = None) -> LoadedModel:
    """Resolve and load one model (processor + model, eval mode), or `ModelNotFoundError` naming the fix."""
    from transformers import AutoConfig
    from transformers.utils import logging as hf_logging

    role = ROLES[role] if isinstance(role, str) else role
    source = resolve_model(spec, role)
    device = device or default_device()
    hf_logging.disable_progress_bar()
    proc_cls, model_cls = _classes(role)
    try:
        config = AutoConfig.from_pretrained(source)
    except OSError as e:
        raise ModelNotFoundError(f"{role.name} model {source}: cannot load its config ({e}); {_hint(role)}") from e
    if config.model_type != role.model_type:
        raise ModelNotFoundError(f"{role.name} model {source}: config.model_type is {config.model_type!r}, "
                                 f"expected {role.model_type!r}; {_hint(role)}")
    try:
        processor = proc_cls.from_pretrained(source)
        model = model_cls.from_pretrained(source)
    except OSError as e:
        raise ModelNotFoundError(f"{role.name} model {source}: cannot load ({e}); {_hint(role)}") from e
    return LoadedModel(role, source, processor, model.to(device).eval(), device)


def load_perception_models(depth=None, detector=None, segmenter=None, device: str | None = None) -> PerceptionModels:
    """All three models; every source is resolved before any is loaded (a missing one fails at once)."""
    specs = {"depth": depth, "detector": detector, "segmenter": segmenter}
    problems = []
    for key, spec in specs.items():
        try:
            resolve_model(spec, key)
        except ModelNotFoundError as e:
            problems.append(str(e))
    if problems:
        raise ModelNotFoundError("\n".join(problems))
    return PerceptionModels(**{k: load_model(s, k, device) for k, s in specs.items()})
