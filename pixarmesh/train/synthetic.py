"""Synthetic `TrainingData`: real token sequences, random observations — for trainer tests and benchmarks.

Each sample is one object of its own image, deterministic per (seed, epoch, index): the geometry is
fixed per index and a small per-epoch jitter stands in for augmentation, so tests can tell epochs
apart. `collate` pads like the data layer's collate and follows the batch contract. With
`mesh_tokens`, every sample carries a random mesh-token stream of exactly that length instead of an
encoded mesh, to benchmark paper-scale sequence lengths.
"""

from __future__ import annotations

import numpy as np
import torch

from pixarmesh.tokenizers.sequence import build_object_sequence


def _content_id(tokenizer) -> int:
    """A token id that is neither special nor out of range (the first pose id)."""
    return int(tokenizer.pose_token_sets()[0][0])


class SyntheticObjects:
    def __init__(self, tokenizer, count: int = 24, points: int = 32, image_hw=(28, 28), seed: int = 0,
                 stage: int = 2, mesh_tokens: int | None = None):
        self.tok = tokenizer
        self.count, self.points, self.hw, self.seed, self.stage = count, points, image_hw, seed, stage
        self._seqs = []
        for i in range(count):
            rng = np.random.default_rng([seed, i])
            corners = rng.uniform(-0.9, 0.9, size=(8, 3))
            f = int(rng.integers(1, 5))
            v = rng.uniform(-0.9, 0.9, size=(3 * f, 3))
            if stage == 1:
                mesh = None
            elif mesh_tokens is not None:  # length-only stand-in for speed measurements
                mesh = np.full(mesh_tokens, _content_id(tokenizer), dtype=np.int64)
            else:
                mesh = tokenizer.encode(v, np.arange(3 * f).reshape(-1, 3))
            self._seqs.append((build_object_sequence(tokenizer, corners, mesh), f))
        self.lengths = np.array([len(s[0][0]) for s in self._seqs])

    def __len__(self) -> int:
        return self.count

    def sample(self, index: int, epoch: int) -> dict:
        base = np.random.default_rng([self.seed, index, 7])
        jitter = np.random.default_rng([self.seed, epoch, index])
        (tokens, types), faces = self._seqs[index]
        pts = base.uniform(-1, 1, size=(self.points, 3)) + jitter.normal(0, 0.01, size=(self.points, 3))
        return {
            "image": torch.as_tensor(base.uniform(0, 1, size=(3, *self.hw)), dtype=torch.float32),
            "object_points": torch.as_tensor(pts, dtype=torch.float32),
            "object_uv": torch.as_tensor(base.uniform(-1, 1, size=(self.points, 2)), dtype=torch.float32),
            "scene_points": torch.as_tensor(base.uniform(-1, 1, size=(2 * self.points, 3)), dtype=torch.float32),
            "scene_uv": torch.as_tensor(base.uniform(-1, 1, size=(2 * self.points, 2)), dtype=torch.float32),
            "tokens": torch.as_tensor(tokens), "types": torch.as_tensor(types),
            "num_faces": 0 if self.stage == 1 else faces,
        }

    def collate(self, samples: list[dict]) -> dict:
        t = max(len(s["tokens"]) for s in samples)
        tokens = torch.full((len(samples), t), self.tok.pad_id, dtype=torch.long)
        types = torch.zeros((len(samples), t), dtype=torch.int8)
        for i, s in enumerate(samples):
            tokens[i, : len(s["tokens"])] = s["tokens"]
            types[i, : len(s["types"])] = s["types"]
        stack = lambda k: torch.stack([s[k] for s in samples])  # noqa: E731
        return {"images": stack("image"), "image_index": torch.arange(len(samples)),
                "object_points": stack("object_points"), "object_uv": stack("object_uv"),
                "scene_points": stack("scene_points"), "scene_uv": stack("scene_uv"),
                "tokens": tokens, "types": types,
                "num_faces": torch.tensor([s["num_faces"] for s in samples])}
