"""Shared pytest set-up: the `gpu` marker skips without CUDA."""

from __future__ import annotations

import pytest
from hypothesis import settings

# Property tests draw the same examples on every run (no example database, no fresh randomness), so
# CI cannot fail on a case a local run never saw; widen max_examples locally to hunt for new cases.
settings.register_profile("pixarmesh", derandomize=True, database=None, deadline=None)
settings.load_profile("pixarmesh")


def pytest_collection_modifyitems(config, items):
    try:
        import torch

        has_cuda = torch.cuda.is_available()
    except Exception:  # torch missing or broken: no GPU tests
        has_cuda = False
    if has_cuda:
        return
    skip = pytest.mark.skip(reason="needs a CUDA GPU")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)


# --- the toy world, generated once per test session (shared by the data, preprocess, train ... tests) ---
TOY_SCENES, TOY_SEED, TOY_HEIGHT, TOY_WIDTH = 6, 7, 72, 96


@pytest.fixture(scope="session")
def toy_world(tmp_path_factory):
    """Path of a tiny toy world (6 rooms at 72 x 96: 4 train, 1 val, 1 test) written by the generator."""
    from pixarmesh.data.toy import generate_toy_world

    root = tmp_path_factory.mktemp("toy") / "world"
    generate_toy_world(root, TOY_SCENES, TOY_SEED, TOY_HEIGHT, TOY_WIDTH)
    return root


@pytest.fixture(scope="session")
def processed_toy_world(toy_world):
    """The toy world plus `processed/` from the real preprocessing (light settings: q = 512, 800 faces)."""
    from pixarmesh.preprocess import run_preprocess

    summary = run_preprocess(toy_world / "meshes", toy_world / "processed", workers=1, progress=False,
                             qs=(512,), targets=(800,), hausdorff_samples=2000)
    assert summary["ok"] == summary["total"], summary
    return toy_world
