"""Model loading: local folders and hub ids, and a missing model failing at once with the fix named."""

from __future__ import annotations

import time

import pytest

from pixarmesh.perception import models as M
from pixarmesh.perception.models import ModelNotFoundError, load_model, load_perception_models, resolve_model


def test_local_folder_resolves_and_loads(tiny_model_dirs):
    assert resolve_model(tiny_model_dirs["segmenter"], "segmenter") == str(tiny_model_dirs["segmenter"])
    m = load_model(tiny_model_dirs["segmenter"], "segmenter", device="cpu")
    assert m.role.key == "segmenter" and not m.model.training and m.device == "cpu"


def test_missing_or_broken_folders_name_the_fix(tmp_path):
    with pytest.raises(ModelNotFoundError) as e:
        resolve_model(tmp_path / "nope", "depth")
    msg = str(e.value)
    assert "Depth Pro" in msg and "nope" in msg and "folder not found" in msg
    assert "apple/DepthPro-hf" in msg and "--depth-model" in msg
    (tmp_path / "empty").mkdir()
    with pytest.raises(ModelNotFoundError, match="no config.json"):
        resolve_model(tmp_path / "empty", "detector")
    (tmp_path / "empty" / "config.json").write_text("{}")
    with pytest.raises(ModelNotFoundError, match=r"no weights.*IDEA-Research/grounding-dino-base"):
        resolve_model(tmp_path / "empty", "detector")
    (tmp_path / "file").write_text("x")
    with pytest.raises(ModelNotFoundError, match="not a folder"):
        resolve_model(tmp_path / "file", "segmenter")


def test_wrong_checkpoint_kind_is_named(tiny_model_dirs):
    with pytest.raises(ModelNotFoundError, match=r"model_type is 'sam', expected 'depth_pro'"):
        load_model(tiny_model_dirs["segmenter"], "depth", device="cpu")


def test_uncached_hub_id_fails_at_once_offline(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setattr("huggingface_hub.try_to_load_from_cache", lambda *a, **k: None)
    with pytest.raises(ModelNotFoundError, match=r"not in the Hugging Face cache.*facebook/sam-vit-huge"):
        resolve_model("facebook/sam-vit-huge", "segmenter")


def test_unreachable_hub_fails_at_once(monkeypatch):
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    monkeypatch.setattr("huggingface_hub.try_to_load_from_cache", lambda *a, **k: None)

    def refuse(self, repo_id, **kw):
        raise ConnectionError("no route to host")

    monkeypatch.setattr("huggingface_hub.HfApi.model_info", refuse)
    t = time.perf_counter()
    with pytest.raises(ModelNotFoundError, match="hub cannot provide it.*no route to host"):
        resolve_model("someone/missing-model", "depth")
    assert time.perf_counter() - t < 5  # one probe, no download retries


def test_all_models_checked_before_any_loads(tiny_model_dirs, tmp_path, monkeypatch):
    loaded = []
    monkeypatch.setattr(M, "load_model", lambda *a, **k: loaded.append(a))
    with pytest.raises(ModelNotFoundError) as e:
        load_perception_models(tiny_model_dirs["depth"], tmp_path / "gd", tmp_path / "sam", device="cpu")
    assert "GroundingDINO" in str(e.value) and "SAM" in str(e.value) and "Depth Pro" not in str(e.value)
    assert loaded == []
