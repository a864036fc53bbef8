"""Frozen DINOv2-with-registers feature maps for pixel-aligned point features.

`ImageEncoder` wraps transformers' `Dinov2WithRegistersModel`. It is frozen and always runs under
`torch.no_grad()` in eval mode; the owning model keeps it OUTSIDE its module tree (see
`PixARMesh`), so its weights never appear in `parameters()`, `state_dict()` or checkpoints.

Where the weights come from (`ModelConfig.image_encoder`):
- a local folder or hub id: `from_pretrained` (offline use needs the folder or a filled HF cache);
- ``random`` or ``random:KEY=VALUE,...``: a small randomly initialized DINOv2 built from a config,
  seeded so every process builds the same weights (tests, the tiny preset, the toy world). Defaults:
  hidden size = `image_channels`, 2 layers, 2 heads, patch 14, 4 registers; keys override any
  `Dinov2WithRegistersConfig` field, e.g. ``random:num_hidden_layers=1``.

Input: (I, 3, H, W) RGB in [0, 1]. The encoder normalizes with the ImageNet mean/std, pads with
zeros (after normalization, i.e. the mean colour) to a multiple of 28, and returns the patch feature
map (I, C, H_pad / 14, W_pad / 14). Padding goes bottom/right, or (``pad="center"``, the released
model's DPT image processor) split with floor(pad / 2) on the top/left; `pad_offset` gives the
shift the uv of a pixel takes with it.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from pixarmesh.geometry.camera import pad_offset

__all__ = ["ImageEncoder", "dinov2_config", "pad_offset", "PAD_MULTIPLE", "KNOWN_CONFIGS"]

PAD_MULTIPLE = 28
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
RANDOM_SEED = 0

# Published DINOv2-with-registers sizes (for building configs without a download, e.g. `model info`).
KNOWN_CONFIGS = {
    "facebook/dinov2-with-registers-small": dict(hidden_size=384, num_hidden_layers=12, num_attention_heads=6),
    "facebook/dinov2-with-registers-base": dict(hidden_size=768, num_hidden_layers=12, num_attention_heads=12),
    "facebook/dinov2-with-registers-large": dict(hidden_size=1024, num_hidden_layers=24, num_attention_heads=16),
}
_COMMON = dict(patch_size=14, image_size=518, num_register_tokens=4, mlp_ratio=4, layerscale_value=1.0)


def _parse_value(text: str):
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text.lower(), text)


def dinov2_config(spec: str, channels: int):
    """The `Dinov2WithRegistersConfig` for a ``random[:k=v,...]`` spec or a known hub id; None otherwise."""
    from transformers import Dinov2WithRegistersConfig

    if spec == "random" or spec.startswith("random:"):
        kw = dict(_COMMON, hidden_size=channels, num_hidden_layers=2, num_attention_heads=2, image_size=56)
        for item in filter(None, spec.partition(":")[2].split(",")):
            key, eq, value = item.partition("=")
            if not eq:
                raise ValueError(f"image_encoder {spec!r}: {item!r} must look like key=value")
            kw[key.strip()] = _parse_value(value.strip())
        return Dinov2WithRegistersConfig(**kw)
    if spec in KNOWN_CONFIGS:
        return Dinov2WithRegistersConfig(**_COMMON, **KNOWN_CONFIGS[spec])
    return None


class ImageEncoder(nn.Module):
    """Frozen DINOv2-reg: (I, 3, H, W) in [0, 1] -> (I, C, ceil(H/28)*2, ceil(W/28)*2)."""

    def __init__(self, spec: str, channels: int, pretrained: bool = True, pad: str = "bottom_right"):
        super().__init__()
        pad_offset(0, 0, pad)  # checks the name
        self.pad = pad
        from transformers import Dinov2WithRegistersModel

        cfg = dinov2_config(spec, channels)
        is_random = spec == "random" or spec.startswith("random:")
        if is_random or not pretrained:
            if cfg is None:
                raise ValueError(f"image_encoder {spec!r}: unknown DINOv2 size; give a folder or a known hub id")
            here = torch.empty(0).device  # the device a surrounding `with torch.device(...)` asks for
            if is_random and here.type != "meta":
                # the same weights in every process and on every device: drawn on the CPU from a fixed
                # seed, the caller's RNG state (CPU and CUDA) left untouched
                with torch.random.fork_rng(), torch.device("cpu"):
                    torch.manual_seed(RANDOM_SEED)
                    self.model = Dinov2WithRegistersModel(cfg)
                self.model.to(here)
            else:
                self.model = Dinov2WithRegistersModel(cfg)
        else:
            try:
                self.model, info = Dinov2WithRegistersModel.from_pretrained(spec, output_loading_info=True)
            except OSError as e:
                raise OSError(f"image_encoder {spec!r}: cannot load DINOv2 weights ({e}); give a local "
                              f"folder holding config.json and the weights") from None
            kind = self.model.config.model_type
            if kind != "dinov2_with_registers" or info["missing_keys"]:
                # e.g. a plain DINOv2 checkpoint: its register tokens would be drawn at random, per process
                raise ValueError(f"image_encoder {spec!r} is not a DINOv2-with-registers checkpoint (model_type "
                                 f"{kind!r}; weights missing: {sorted(info['missing_keys'])[:3]})")
        if self.model.config.hidden_size != channels:
            raise ValueError(f"image_encoder {spec!r} has {self.model.config.hidden_size} channels but "
                             f"model.image_channels is {channels}")
        self.channels = channels
        self.patch = self.model.config.patch_size
        self.registers = self.model.config.num_register_tokens
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        self.requires_grad_(False)
        self.eval()

    def train(self, mode: bool = True):  # always frozen: dropout etc. stay off
        return super().train(False)

    @torch.no_grad()
    def forward(self, images: torch.Tensor) -> torch.Tensor:
        i, c, h, w = images.shape  # (I, 3, H, W)
        if c != 3:
            raise ValueError(f"images must be (I, 3, H, W) RGB, got shape {tuple(images.shape)}")
        x = (images.to(self.mean.dtype) - self.mean) / self.std
        hp = math.ceil(h / PAD_MULTIPLE) * PAD_MULTIPLE
        wp = math.ceil(w / PAD_MULTIPLE) * PAD_MULTIPLE
        top, left = pad_offset(h, w, self.pad)
        x = F.pad(x, (left, wp - w - left, top, hp - h - top))
        x = x.to(next(self.model.parameters()).dtype)
        out = self.model(pixel_values=x).last_hidden_state  # (I, 1 + R + h*w, C)
        gh, gw = hp // self.patch, wp // self.patch
        feat = out[:, 1 + self.registers:]  # (I, gh*gw, C)
        return feat.transpose(1, 2).reshape(i, self.channels, gh, gw)  # (I, C, gh, gw)
