"""Reading a released checkpoint: a local folder in the Hugging Face layout, a file, or a hub id.

`open_source(src)` returns a `Source`: its folder, its `config.json` (or None) and its tensors as a
lazy mapping (`LazyTensors`: names and shapes come from the file headers, a tensor is read only when
asked for, so a converter holds one source tensor at a time). Accepted layouts, in this order:

- `model.safetensors`, or shards named by `model.safetensors.index.json`;
- `pytorch_model.bin`, or shards named by `pytorch_model.bin.index.json` (memory-mapped);
- a folder holding exactly one `*.safetensors` file (e.g. upstream EdgeRunner's `ArAE.safetensors`);
- a `.safetensors` / `.bin` / `.pt` file given directly; a torch file may wrap its state dict as
  ``{'model': state_dict}`` (upstream BPT).

A `src` that is not a local path and looks like ``owner/name`` is a hub id, resolved through the local
huggingface_hub cache only (nothing is downloaded); a missing one is a `WeightLoadError` whose
message holds the command that downloads it.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import torch

from pixarmesh.models.weights import WeightLoadError

__all__ = ["Source", "LazyTensors", "open_source", "resolve_source_dir"]


def _state_dict(obj, file: Path) -> dict:
    """The tensors of a torch-saved file: a state dict, or one wrapped as ``{'model': state_dict}``
    (upstream BPT's ``save_load`` checkpoints, whose other entries are dropped here)."""
    if isinstance(obj, dict) and isinstance(obj.get("model"), dict):
        obj = obj["model"]
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise WeightLoadError(f"{file}: not a state dict of tensors (nor {{'model': state_dict}})")
    return obj


class LazyTensors(Mapping):
    """name -> tensor, read from its file on access; `shape(name)` and `dtype(name)` read headers only."""

    def __init__(self, files: dict[str, Path]):
        self.files = files  # tensor name -> file holding it
        self._handles: dict[Path, object] = {}

    def _open(self, file: Path):
        if file not in self._handles:
            try:
                if file.suffix == ".safetensors":
                    from safetensors import safe_open

                    self._handles[file] = safe_open(str(file), framework="pt", device="cpu")
                else:
                    self._handles[file] = _state_dict(torch.load(file, map_location="cpu", mmap=True, weights_only=True), file)
            except WeightLoadError:
                raise
            except Exception as e:  # the readers' own error types differ across versions
                raise WeightLoadError(f"{file}: cannot read weights: {e}") from None
        return self._handles[file]

    def __getitem__(self, name: str) -> torch.Tensor:
        h = self._open(self.files[name])
        t = h.get_tensor(name) if hasattr(h, "get_tensor") else h[name]
        if t.is_floating_point() and not torch.isfinite(t).all():
            raise WeightLoadError(f"{self.files[name]}: tensor {name!r} holds NaN or infinite values; "
                                  f"the file is damaged (download it again)")
        return t

    def shape(self, name: str) -> tuple[int, ...]:
        h = self._open(self.files[name])
        return tuple(h.get_slice(name).get_shape()) if hasattr(h, "get_slice") else tuple(h[name].shape)

    def dtype(self, name: str) -> str:
        h = self._open(self.files[name])
        if hasattr(h, "get_slice"):
            return str(h.get_slice(name).get_dtype())
        return str(h[name].dtype).removeprefix("torch.")

    def __iter__(self) -> Iterator[str]:
        return iter(self.files)

    def __len__(self) -> int:
        return len(self.files)


@dataclass
class Source:
    path: Path  # the folder (or file) the tensors came from
    config: dict | None  # its config.json, when it has one
    tensors: Mapping[str, torch.Tensor]  # LazyTensors, or any mapping (tests pass meta tensors)

    def shape(self, name: str) -> tuple[int, ...]:
        t = self.tensors
        return t.shape(name) if isinstance(t, LazyTensors) else tuple(t[name].shape)


def resolve_source_dir(src: str | Path) -> Path:
    """A local path as given, or the cached snapshot folder of hub id `src` (never downloads)."""
    p = Path(src)
    if p.exists():
        return p
    text = str(src)
    if text.count("/") != 1 or text.startswith((".", "/")) or text.endswith("/"):
        raise WeightLoadError(f"{src}: no such file or folder (and not a hub id of the form owner/name)")
    try:
        from huggingface_hub import snapshot_download

        return Path(snapshot_download(text, local_files_only=True))
    except Exception as e:  # huggingface_hub raises several types for a missing cache entry
        raise WeightLoadError(
            f"{src}: not a local folder and not in the local Hugging Face cache ({type(e).__name__}); "
            f"download it first with: huggingface-cli download {text}  (or: hf download {text})") from None


def _index_files(folder: Path, index_name: str) -> dict[str, Path]:
    index = folder / index_name
    try:
        weight_map = json.loads(index.read_text())["weight_map"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise WeightLoadError(f"{index}: not a readable shard index with a weight_map ({e})") from None
    if not isinstance(weight_map, dict) or not all(isinstance(v, str) for v in weight_map.values()):
        raise WeightLoadError(f"{index}: weight_map must map each tensor name to its shard file name")
    files = {name: folder / shard for name, shard in weight_map.items()}
    missing = sorted({str(f) for f in files.values() if not f.is_file()})
    if missing:
        raise WeightLoadError(f"{index}: shard(s) missing: {', '.join(missing)}")
    return files


def _file_keys(file: Path) -> dict[str, Path]:
    tensors = LazyTensors({})
    h = tensors._open(file)
    names = list(h.keys())
    return {name: file for name in names}


def _weight_files(folder: Path) -> dict[str, Path]:
    if folder.is_file():
        return _file_keys(folder)
    for single, index in (("model.safetensors", "model.safetensors.index.json"),
                          ("pytorch_model.bin", "pytorch_model.bin.index.json")):
        if (folder / single).is_file():
            return _file_keys(folder / single)
        if (folder / index).is_file():
            return _index_files(folder, index)
    found = sorted(folder.glob("*.safetensors"))
    if len(found) == 1:
        return _file_keys(found[0])
    raise WeightLoadError(
        f"{folder}: no weights: expected model.safetensors, model.safetensors.index.json, pytorch_model.bin "
        f"or pytorch_model.bin.index.json" + (f" (found {len(found)} .safetensors files)" if found else ""))


def open_source(src: str | Path) -> Source:
    """The checkpoint at `src` (folder, file or hub id; see the module docstring)."""
    path = resolve_source_dir(src)
    folder = path if path.is_dir() else path.parent
    config = None
    if (folder / "config.json").is_file():
        try:
            config = json.loads((folder / "config.json").read_text())
        except ValueError as e:
            raise WeightLoadError(f"{folder / 'config.json'}: not valid JSON ({e})") from None
        if not isinstance(config, dict):
            raise WeightLoadError(f"{folder / 'config.json'}: expected a JSON object")
    return Source(path=path, config=config, tensors=LazyTensors(_weight_files(path)))
