"""Test helpers for the model layer: a minimal triangle-soup tokenizer and a synthetic batch builder.

`SoupTokenizer` is a real (if naive) `MeshTokenizer`: each face is 9 coordinate tokens, the grammar
is "9 coordinates, then another face or EOS". It lets model tests run with a small vocabulary; the
real EdgeRunner/BPT tokenizers are used where they are importable.
"""

from __future__ import annotations

import numpy as np
import torch

from pixarmesh.config import config_from_dict
from pixarmesh.geometry.quantize import dequantize, quantize
from pixarmesh.schema import Config
from pixarmesh.tokenizers.base import MeshTokenizer
from pixarmesh.tokenizers.sequence import build_object_sequence

COORD0 = 4  # 0 pad, 1 bos, 2 eos, 3 sep, then coordinates


class SoupTokenizer(MeshTokenizer):
    name = "soup"
    pad_id, bos_id, eos_id, sep_id = 0, 1, 2, 3
    pose_length = 24

    def __init__(self, resolution: int = 8):
        self.resolution = resolution
        self.vocab_size = COORD0 + resolution

    def settings(self):
        return {"resolution": self.resolution}

    def encode(self, vertices, faces):
        q = quantize(np.asarray(vertices, dtype=np.float64), self.resolution)
        return (q[np.asarray(faces)].reshape(-1) + COORD0).astype(np.int64)

    def decode(self, tokens):
        t = np.asarray(tokens, dtype=np.int64)
        t = t[: len(t) // 9 * 9]
        if ((t < COORD0) | (t >= self.vocab_size)).any():
            t = t[:0]
        v = dequantize(t.reshape(-1, 3) - COORD0, self.resolution) if t.size else np.zeros((0, 3))
        return v, np.arange(len(v), dtype=np.int64).reshape(-1, 3)

    def encode_pose(self, corners):
        return (quantize(np.asarray(corners, dtype=np.float64), self.resolution).reshape(-1) + COORD0).astype(np.int64)

    def decode_pose(self, tokens):
        t = np.asarray(tokens, dtype=np.int64)
        if t.shape != (24,) or (t < COORD0).any() or (t >= self.vocab_size).any():
            return None
        return dequantize(t.reshape(8, 3) - COORD0, self.resolution)

    def pose_token_sets(self):
        return [np.arange(COORD0, self.vocab_size)] * self.pose_length

    def coordinate_groups(self):
        bins = np.arange(self.resolution)
        return [(bins + COORD0, dequantize(bins, self.resolution)[:, None])]

    def add_mesh_grammar(self, b, done):
        coords = np.arange(COORD0, self.vocab_size)
        states = [b.state(f"c{i}") for i in range(9)]
        for i in range(8):
            b.allow(states[i], coords, states[i + 1])
        after = b.state("face_done")
        b.allow(states[8], coords, after)
        b.allow(after, coords, states[1])
        b.allow(after, [self.eos_id], done)
        return states[0]


def tiny_config(**model) -> Config:
    """The tiny preset's model section (random DINOv2), with overrides."""
    m = dict(image_encoder="random", image_channels=32, encoder_width=32, encoder_heads=4, num_latents=8,
             latent_dim=16, context_heads=4, n_layer=2, n_embd=32, n_head=4, max_seq_len=512, max_faces=64)
    m.update(model)
    return config_from_dict(Config, {"model": m})


def random_mesh(rng: np.random.Generator, faces: int):
    v = rng.uniform(-0.9, 0.9, size=(faces * 3, 3))
    return v, np.arange(faces * 3).reshape(-1, 3)


def synthetic_batch(tok: MeshTokenizer, objects_per_image=(2, 1), points=64, scene_points=96,
                    image_hw=(30, 44), normals=False, seed=0, dtype=torch.float32, stage1=False):
    """A batch in the collate contract: random points/uv/images, real token sequences from `tok`."""
    rng = np.random.default_rng(seed)
    n_img = len(objects_per_image)
    h, w = image_hw
    index = np.repeat(np.arange(n_img), objects_per_image)
    b = len(index)
    seqs, types, nf = [], [], []
    for _ in range(b):
        corners = rng.uniform(-0.9, 0.9, size=(8, 3))
        f = int(rng.integers(2, 6))
        v, fa = random_mesh(rng, f)
        mesh = None if stage1 else tok.encode(v, fa)
        s, t = build_object_sequence(tok, corners, mesh)
        seqs.append(s)
        types.append(t)
        nf.append(0 if stage1 else f)
    t_max = max(len(s) for s in seqs)
    tokens = np.full((b, t_max), tok.pad_id, dtype=np.int64)
    typ = np.zeros((b, t_max), dtype=np.int8)
    for i, (s, t) in enumerate(zip(seqs, types, strict=True)):
        tokens[i, : len(s)] = s
        typ[i, : len(t)] = t
    g = torch.Generator().manual_seed(seed)
    batch = {
        "images": torch.rand(n_img, 3, h, w, generator=g),
        "image_index": torch.as_tensor(index, dtype=torch.long),
        "object_points": (torch.rand(b, points, 3, generator=g) * 2 - 1).to(dtype),
        "object_uv": (torch.rand(b, points, 2, generator=g) * 2 - 1).to(dtype),
        "scene_points": (torch.rand(n_img, scene_points, 3, generator=g) * 2 - 1).to(dtype),
        "scene_uv": (torch.rand(n_img, scene_points, 2, generator=g) * 2 - 1).to(dtype),
        "tokens": torch.as_tensor(tokens),
        "types": torch.as_tensor(typ),
        "num_faces": torch.as_tensor(nf, dtype=torch.long),
        "corners": torch.zeros(b, 8, 3),
    }
    if normals:
        n = torch.randn(b, points, 3, generator=g)
        batch["object_normals"] = (n / n.norm(dim=-1, keepdim=True)).to(dtype)
        n = torch.randn(n_img, scene_points, 3, generator=g)
        batch["scene_normals"] = (n / n.norm(dim=-1, keepdim=True)).to(dtype)
    return batch
