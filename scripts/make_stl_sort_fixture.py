"""Write `tests/fixtures/stl_sort_gcc12.json`: how g++'s libstdc++ orders ties, for `_stl_sort`'s tests.

EdgeRunner's `meto` tokenizer sorts faces with `std::sort` (built with g++ 12.2, `-std=c++17 -O3`),
which is not stable. This script compiles a small harness with the local g++ and records, for
tie-heavy random keys, the index permutations that `std::sort` and `std::partial_sort(first, last,
last)` (the heap sort introsort falls back to) produce with the comparator `keys[a] < keys[b]`.

    .venv/bin/python scripts/make_stl_sort_fixture.py [--out tests/fixtures/stl_sort_gcc12.json]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

HARNESS = r"""
#include <algorithm>
#include <cstdio>
#include <vector>
// per line of input "n k_0 .. k_n-1": the indices 0..n-1 ordered by std::sort, then by std::partial_sort
int main() {
    long n;
    while (scanf("%ld", &n) == 1) {
        std::vector<long> keys(n), a(n), b(n);
        for (long i = 0; i < n; i++) { scanf("%ld", &keys[i]); a[i] = b[i] = i; }
        auto less = [&](long x, long y) { return keys[x] < keys[y]; };
        std::sort(a.begin(), a.end(), less);
        std::partial_sort(b.begin(), b.end(), b.end(), less);
        for (long i = 0; i < n; i++) printf("%ld ", a[i]);
        printf("\n");
        for (long i = 0; i < n; i++) printf("%ld ", b[i]);
        printf("\n");
    }
}
"""


def gcc_orders(cases: list[np.ndarray], gxx: str = "g++") -> list[tuple[list[int], list[int]]]:
    """[(std::sort order, std::partial_sort order)] of each key array, from a freshly compiled harness."""
    with tempfile.TemporaryDirectory() as tmp:
        src, exe = Path(tmp) / "sorts.cpp", Path(tmp) / "sorts"
        src.write_text(HARNESS)
        subprocess.run([gxx, "-std=c++17", "-O3", "-o", str(exe), str(src)], check=True)
        text = "".join(f"{len(k)} {' '.join(map(str, k.tolist()))}\n" for k in cases)
        lines = subprocess.run([str(exe)], input=text, capture_output=True, text=True, check=True).stdout.splitlines()
    return [([int(x) for x in lines[2 * i].split()], [int(x) for x in lines[2 * i + 1].split()])
            for i in range(len(cases))]


def tie_cases(seed: int = 0) -> list[np.ndarray]:
    """Keys with many ties at sizes around the insertion-sort threshold (16) and well past it."""
    rng = np.random.default_rng(seed)
    cases = [rng.integers(0, hi, n) for n in (3, 16, 17, 18, 40, 100, 300) for hi in (1, 2, 5, n)]
    cases += [np.zeros(200, np.int64), np.arange(200)[::-1] % 9, np.repeat(np.arange(20), 10)[::-1]]
    return cases


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "tests" / "fixtures" / "stl_sort_gcc12.json"))
    args = ap.parse_args(argv)
    gxx = shutil.which("g++")
    if gxx is None:
        print("g++ not found", file=sys.stderr)
        return 1
    version = subprocess.run([gxx, "-dumpfullversion"], capture_output=True, text=True).stdout.strip()
    cases = tie_cases()
    rows = [{"keys": k.tolist(), "sort": s, "partial_sort": p} for k, (s, p) in zip(cases, gcc_orders(cases), strict=True)]
    Path(args.out).write_text(json.dumps({"compiler": f"g++ {version} -std=c++17 -O3", "cases": rows}) + "\n")
    print(f"wrote {len(rows)} cases to {args.out} (g++ {version})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
