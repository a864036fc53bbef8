"""Point-cloud metrics of the reference protocol: Chamfer distance, one-way Chamfer, F-score.

All distances are SQUARED Euclidean distances to the nearest neighbour, as in the reference code:
- `chamfer_distance(a, b)` = mean_a min ||a - b||^2 + mean_b min ||a - b||^2 (tables print it x10^3);
- `chamfer_one_way(pred, gt)` = mean_pred min ||pred - gt||^2 (CD-S: prediction -> GT only);
- `f_score(pred, gt, threshold)`: precision = % of predicted points whose squared distance to GT is
  <= threshold, recall = % of GT points within it of the prediction, F = 2PR / (P + R), all in percent.

Inputs are (N, 3) numpy arrays or torch tensors. Nearest neighbours use a KD-tree on the CPU and chunked
`torch.cdist` for CUDA tensors.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

__all__ = ["nearest_sq_dists", "chamfer_distance", "chamfer_one_way", "f_score"]

_GPU_CHUNK = 4096  # source points per cdist block on the GPU


def _as_points(x, name: str):
    if isinstance(x, torch.Tensor):
        if x.ndim != 2 or x.shape[1] != 3 or x.shape[0] == 0:
            raise ValueError(f"{name} must be a non-empty (N, 3) array, got shape {tuple(x.shape)}")
        return x
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3 or x.shape[0] == 0:
        raise ValueError(f"{name} must be a non-empty (N, 3) array, got shape {x.shape}")
    return x


def nearest_sq_dists(src, dst) -> np.ndarray:
    """(N,) float64 squared distance from each point of `src` to its nearest point of `dst`."""
    src, dst = _as_points(src, "src"), _as_points(dst, "dst")
    if isinstance(src, torch.Tensor) and src.is_cuda:
        dst_t = torch.as_tensor(dst, device=src.device, dtype=src.dtype)
        out = [torch.cdist(src[i : i + _GPU_CHUNK], dst_t).min(dim=1).values.square()
               for i in range(0, src.shape[0], _GPU_CHUNK)]
        return torch.cat(out).double().cpu().numpy()
    src = src.detach().cpu().double().numpy() if isinstance(src, torch.Tensor) else src
    dst = dst.detach().cpu().double().numpy() if isinstance(dst, torch.Tensor) else dst
    d, _ = cKDTree(dst).query(src, k=1)
    return d * d


def chamfer_one_way(pred, gt) -> float:
    """Mean squared nearest-neighbour distance from `pred` to `gt` (CD-S)."""
    return float(nearest_sq_dists(pred, gt).mean())


def chamfer_distance(a, b) -> float:
    """Symmetric Chamfer distance: both one-way means, summed."""
    return chamfer_one_way(a, b) + chamfer_one_way(b, a)


def f_score(pred, gt, threshold: float = 0.002) -> tuple[float, float, float]:
    """(F, precision, recall) in percent at a squared-distance `threshold`."""
    precision = 100.0 * float((nearest_sq_dists(pred, gt) <= threshold).mean())
    recall = 100.0 * float((nearest_sq_dists(gt, pred) <= threshold).mean())
    f = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
    return f, precision, recall
