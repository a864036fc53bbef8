"""The whole chain: toy world -> preprocessing -> samples -> training -> constrained decoding.

The tiny model overfits a few toy objects (loss near zero) and then generates them back exactly: the
same tokens, hence the same face sets and the same box corners.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from pixarmesh.config import load_config
from pixarmesh.geometry.mesh import face_key_set
from pixarmesh.models.generate import SamplingConfig, generate_objects
from pixarmesh.models.pixarmesh import build_model
from pixarmesh.tokenizers import tokenizer_from_config
from pixarmesh.tokenizers.sequence import parse_object_sequence
from pixarmesh.train.checkpoint import load_state_into, read_weights
from pixarmesh.train.trainer import ObjectTrainingData, train

REPO = Path(__file__).resolve().parents[2]
os.environ["PIXARMESH_NO_PROGRESS"] = "1"


class FirstObjects:
    """The `count` shortest samples of a `TrainingData`."""

    def __init__(self, data: ObjectTrainingData, count: int):
        self.data = data
        self.idx = np.argsort(data.lengths, kind="stable")[:count]
        self.lengths = data.lengths[self.idx]

    def __len__(self):
        return len(self.idx)

    def sample(self, index, epoch):
        return self.data.sample(int(self.idx[index]), epoch)

    def collate(self, samples):
        return self.data.collate(samples)


@pytest.mark.slow
def test_tiny_model_overfits_toy_objects_and_generates_them_back(processed_toy_world, tmp_path):
    cfg = load_config(REPO / "configs/toy/tiny.yaml", [
        f"data.root={processed_toy_world}", "data.augment=false", "data.num_workers=0",
        f"train.run_dir={tmp_path / 'run'}", "train.max_steps=150", "train.global_batch_size=4",
        "train.micro_batch_size=4", "train.warmup_steps=10", "train.lr=3e-3", "train.min_lr=3e-4",
        "train.val_every=0", "train.save_every=1000", "train.log_every=10", "model.face_count_dropout=0.0"])
    tok = tokenizer_from_config(cfg.tokenizer)
    data = FirstObjects(ObjectTrainingData(cfg, cfg.data.train_split, tok), 4)
    result = train(cfg, data, tokenizer=tok)
    assert result.history[-1]["loss"] < 0.02

    model = build_model(cfg, tok)
    load_state_into(model, read_weights(cfg.train.run_dir))
    model.eval()
    batch = data.collate([data.sample(i, 0) for i in range(len(data))])
    out = generate_objects(model, batch, tok, SamplingConfig(max_new_tokens=int(data.lengths.max()) + 8),
                           num_faces=batch["num_faces"])
    for i, obj in enumerate(out):
        target = batch["tokens"][i][batch["types"][i] != 0].numpy()
        want = parse_object_sequence(tok, target)
        assert obj.error is None
        assert np.array_equal(obj.corners, want.corners)
        v, f = tok.decode(want.mesh_tokens)
        assert face_key_set(obj.vertices, obj.faces, oriented=True) == face_key_set(v, f, oriented=True)
        assert np.array_equal(obj.tokens, target)
