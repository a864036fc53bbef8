"""Model tests run torch on one CPU thread: their tensors are tiny, and on a shared 2-core machine
intra-op threads spend more time waiting for each other than computing. Restored after each test."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_torch_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
