"""`stl_sort` orders ties exactly as g++'s libstdc++ `std::sort` does (meto sorts faces with it).

The expected permutations were produced by g++ 12.2 itself (`scripts/make_stl_sort_fixture.py`,
the compiler EdgeRunner's fixtures were built with); where g++ is installed, fresh cases are also
compared against a freshly compiled harness.
"""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from pixarmesh.tokenizers._stl_sort import _heap_sort, stl_sort

REPO = Path(__file__).resolve().parents[2]
FIXTURE = REPO / "tests" / "fixtures" / "stl_sort_gcc12.json"


def gcc_orders(cases):
    """The fixture script's harness: (std::sort, std::partial_sort) orders from the local g++."""
    spec = importlib.util.spec_from_file_location("make_stl_sort_fixture", REPO / "scripts" / "make_stl_sort_fixture.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.gcc_orders(cases)


def _heap_sorted(keys: np.ndarray) -> np.ndarray:
    a = np.arange(len(keys), dtype=np.int64)
    _heap_sort(a, np.asarray(keys, np.int64), 0, len(keys))
    return a


def test_recorded_gcc_tie_orders_are_reproduced():
    cases = json.loads(FIXTURE.read_text())["cases"]
    unstable = 0
    for case in cases:
        keys = np.array(case["keys"], np.int64)
        assert stl_sort(np.arange(len(keys)), keys).tolist() == case["sort"], len(keys)
        assert _heap_sorted(keys).tolist() == case["partial_sort"], len(keys)
        unstable += case["sort"] != np.argsort(keys, kind="stable").tolist()
    assert unstable >= 10  # the cases do exercise orders that a stable sort would not give


def test_sorting_a_subset_permutation_keeps_items_and_orders_keys():
    rng = np.random.default_rng(1)
    keys = rng.integers(0, 4, 500)
    items = rng.permutation(500)[:300]
    out = stl_sort(items, keys)
    assert sorted(out.tolist()) == sorted(items.tolist())
    assert (np.diff(keys[out]) >= 0).all()
    assert stl_sort(np.zeros(0, np.int64), keys).size == 0


@pytest.mark.skipif(shutil.which("g++") is None, reason="g++ not installed")
def test_fresh_tie_heavy_cases_match_a_compiled_gcc_harness():
    rng = np.random.default_rng(2)
    cases = [rng.integers(0, hi, n) for n in (17, 64, 1000, 5000) for hi in (2, 7, n // 3)]
    for keys, (sort, partial) in zip(cases, gcc_orders(cases), strict=True):
        assert stl_sort(np.arange(len(keys)), keys).tolist() == sort
        assert _heap_sorted(keys).tolist() == partial
