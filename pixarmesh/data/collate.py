"""Batches of per-object samples (the training / inference batch contract) and length bucketing.

`collate_objects(samples, pad_id)` returns a dict of tensors (sample images are (H, W, 3) uint8): B objects drawn from I images;
objects whose sample carries the same `image_key` (same image, seed, epoch and augmentation) share
one entry of `images`, `scene_points`, `scene_uv` (`scene_normals`) and `normalization`:

- `images` (I, 3, H, W) float32, `image_index` (B,) int64;
- `object_points` (B, N, 3), `object_uv` (B, N, 2), `object_normals` (B, N, 3) when present;
- `scene_points` (I, M, 3), `scene_uv` (I, M, 2), `scene_normals` (I, M, 3) when present;
- `tokens` (B, T) int64 right-padded with `pad_id`, `types` (B, T) int8 (`TokenType.PAD` where padded),
  `attention_mask` (B, T) bool (True on real tokens), `num_faces` (B,) int64, `corners` (B, 8, 3);
- lists `uid`, `inst_id`, `class_id`, `model_id` (per object) and `normalization` (per image:
  {"centre": (3,), "scale", "yaw"}, normalized = (R_y(yaw) p - centre) * scale).

Length-aware batching (which samples go into which micro-batch) is `pixarmesh.data.batching`.
"""

from __future__ import annotations

import numpy as np

from pixarmesh.tokenizers.sequence import TokenType

__all__ = ["collate_objects"]


def collate_objects(samples: list[dict], pad_id: int) -> dict:
    import torch

    samples = [s for s in samples if s is not None]
    if not samples:
        raise ValueError("cannot collate an empty batch")
    keys: dict[str, int] = {}
    image_index = []
    firsts = []
    for s in samples:
        if s["image_key"] not in keys:
            keys[s["image_key"]] = len(keys)
            firsts.append(s)
        image_index.append(keys[s["image_key"]])
    t = max(len(s["tokens"]) for s in samples)
    tokens = np.full((len(samples), t), pad_id, np.int64)
    types = np.full((len(samples), t), int(TokenType.PAD), np.int8)
    for i, s in enumerate(samples):
        tokens[i, : len(s["tokens"])] = s["tokens"]
        types[i, : len(s["types"])] = s["types"]
    batch = {
        "images": torch.from_numpy(np.stack([s["image"] for s in firsts])).permute(0, 3, 1, 2).float().div_(255.0),
        "image_index": torch.tensor(image_index, dtype=torch.int64),
        "object_points": torch.from_numpy(np.stack([s["object_points"] for s in samples]).astype(np.float32)),
        "object_uv": torch.from_numpy(np.stack([s["object_uv"] for s in samples]).astype(np.float32)),
        "scene_points": torch.from_numpy(np.stack([s["scene_points"] for s in firsts]).astype(np.float32)),
        "scene_uv": torch.from_numpy(np.stack([s["scene_uv"] for s in firsts]).astype(np.float32)),
        "tokens": torch.from_numpy(tokens),
        "types": torch.from_numpy(types),
        "attention_mask": torch.from_numpy(types != int(TokenType.PAD)),
        "num_faces": torch.tensor([int(s["num_faces"]) for s in samples], dtype=torch.int64),
        "corners": torch.from_numpy(np.stack([s["corners"] for s in samples]).astype(np.float32)),
        "uid": [s["uid"] for s in samples],
        "inst_id": [int(s["inst_id"]) for s in samples],
        "class_id": [int(s["class_id"]) for s in samples],
        "model_id": [s["model_id"] for s in samples],
        "normalization": [s["normalization"] for s in firsts],
    }
    if all("object_normals" in s for s in samples):
        batch["object_normals"] = torch.from_numpy(np.stack([s["object_normals"] for s in samples]).astype(np.float32))
    if all("scene_normals" in s for s in firsts):
        batch["scene_normals"] = torch.from_numpy(np.stack([s["scene_normals"] for s in firsts]).astype(np.float32))
    return batch
