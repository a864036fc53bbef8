"""Metric depth and intrinsics from Depth Pro (transformers `DepthProForDepthEstimation`).

Depth Pro predicts a canonical inverse depth map and (with its FoV head) the horizontal field of
view. With the focal length f (pixels) of the original W-pixel-wide image, metric depth is

    depth = 1 / clip(canonical_inverse * W / f, 1e-4, 1e4)     (metres)

where f comes from the given intrinsics when there are any, otherwise from the FoV estimate,
``f = 0.5 W / tan(0.5 fov)``; then K = [[f, 0, (W-1)/2], [0, f, (H-1)/2], [0, 0, 1]] (square pixels,
principal point at the image centre, pixel centres at integer indices as in `geometry.camera`).

The image preprocessing (rescale to [0, 1], normalize by mean / std, then bilinear resize to the
model's square input without antialiasing) is done here with the values of the checkpoint's
`preprocessor_config.json`, so it does not depend on torchvision.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass

import numpy as np

__all__ = ["DepthEstimate", "DepthProPreprocessor", "parse_intrinsics", "intrinsics_matrix", "focal_from_fov",
           "metric_depth", "estimate_depth", "FOV_RANGE"]

FOV_RANGE = (10.0, 170.0)  # degrees: a FoV estimate outside is clamped (with a warning)


@dataclass
class DepthEstimate:
    depth: np.ndarray  # (H, W) float32 metres
    K: np.ndarray  # (3, 3) float64 intrinsics used for the metric scale
    fov_deg: float | None  # Depth Pro's horizontal FoV estimate (None without a FoV head)
    focal_source: str  # "given" (intrinsics passed in) or "depth_pro" (from the FoV estimate)


def parse_intrinsics(text: str) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) from "fx,fy,cx,cy" (pixels); `ValueError` naming the problem."""
    try:
        vals = tuple(float(v) for v in str(text).split(","))
    except ValueError:
        raise ValueError(f"intrinsics {text!r}: expected four numbers fx,fy,cx,cy") from None
    if len(vals) != 4 or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"intrinsics {text!r}: expected four finite numbers fx,fy,cx,cy")
    if vals[0] <= 0 or vals[1] <= 0:
        raise ValueError(f"intrinsics {text!r}: focal lengths must be positive")
    return vals  # type: ignore[return-value]


def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def focal_from_fov(fov_deg: float, width: int) -> float:
    """Focal length in pixels of a `width`-pixel image with horizontal field of view `fov_deg`."""
    return 0.5 * width / math.tan(0.5 * math.radians(fov_deg))


def metric_depth(canonical_inverse, height: int, width: int, fx: float) -> np.ndarray:
    """(H, W) float32 metres from the canonical inverse depth (h, w), resized bilinearly to (H, W)."""
    import torch
    import torch.nn.functional as F

    inv = torch.as_tensor(np.asarray(canonical_inverse, np.float32))[None, None]  # (1, 1, h, w)
    inv = F.interpolate(inv, size=(height, width), mode="bilinear", align_corners=False)[0, 0]
    return (1.0 / torch.clamp(inv * (width / fx), 1e-4, 1e4)).numpy().astype(np.float32)


class DepthProPreprocessor:
    """Depth Pro's image preprocessing with the checkpoint's settings (see the module docstring)."""

    def __init__(self, size=(1536, 1536), mean=(0.5, 0.5, 0.5), std=(0.5, 0.5, 0.5), rescale_factor=1 / 255):
        self.size = (int(size[0]), int(size[1]))  # (height, width)
        self.mean = np.asarray(mean, np.float32).reshape(3)
        self.std = np.asarray(std, np.float32).reshape(3)
        self.rescale_factor = float(rescale_factor)

    @classmethod
    def from_pretrained(cls, source: str) -> DepthProPreprocessor:
        from transformers.utils import cached_file

        path = cached_file(source, "preprocessor_config.json", _raise_exceptions_for_missing_entries=False)
        if path is None:
            return cls()
        try:
            cfg = json.loads(open(path).read())
        except (OSError, json.JSONDecodeError) as e:
            raise OSError(f"{path}: cannot read the Depth Pro preprocessor config ({e})") from e
        size = cfg.get("size", {"height": 1536, "width": 1536})
        return cls((size["height"], size["width"]), cfg.get("image_mean", (0.5,) * 3),
                   cfg.get("image_std", (0.5,) * 3), cfg.get("rescale_factor", 1 / 255))

    def __call__(self, image: np.ndarray):
        """(1, 3, h, w) float32 tensor from an (H, W, 3) uint8 RGB image."""
        import torch
        import torch.nn.functional as F

        x = (np.asarray(image, np.float32) * self.rescale_factor - self.mean) / self.std  # (H, W, 3)
        t = torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))[None]  # (1, 3, H, W)
        return F.interpolate(t, size=self.size, mode="bilinear", align_corners=False, antialias=False)


def estimate_depth(image: np.ndarray, depth_model, intrinsics=None) -> DepthEstimate:
    """Metric depth of an (H, W, 3) uint8 RGB image with a loaded Depth Pro (`models.LoadedModel`).

    `intrinsics` (fx, fy, cx, cy) fixes the metric scale and K; without it the FoV head must exist.
    """
    import torch

    h, w = image.shape[:2]
    pixel_values = depth_model.processor(image).to(depth_model.device)
    with torch.inference_mode():
        out = depth_model.model(pixel_values=pixel_values)
    canonical = out.predicted_depth[0].float().cpu().numpy()  # (h', w') canonical inverse depth
    fov = None
    if out.field_of_view is not None:
        fov = float(out.field_of_view.reshape(-1)[0])
    if intrinsics is not None:
        fx, fy, cx, cy = intrinsics
        K, source = intrinsics_matrix(fx, fy, cx, cy), "given"
    else:
        if fov is None:
            raise ValueError(f"Depth Pro model {depth_model.source} has no FoV head (use_fov_model=False): "
                             "pass the intrinsics (--intrinsics fx,fy,cx,cy)")
        lo, hi = FOV_RANGE
        if not lo <= fov <= hi or not math.isfinite(fov):
            warnings.warn(f"Depth Pro field of view {fov:.2f} deg is implausible; clamped to [{lo}, {hi}]",
                          stacklevel=2)
            fov = float(np.clip(np.nan_to_num(fov, nan=60.0), lo, hi))
        f = focal_from_fov(fov, w)
        K, source = intrinsics_matrix(f, f, (w - 1) / 2, (h - 1) / 2), "depth_pro"
    return DepthEstimate(metric_depth(canonical, h, w, float(K[0, 0])), K, fov, source)
