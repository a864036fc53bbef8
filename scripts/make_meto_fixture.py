"""Write `tests/fixtures/edgerunner_meto.npz`: the EdgeRunner `meto` reference streams the tests compare against.

Source: `../shared/reference/tokenizer-fixtures/` (`edgerunner_meto.jsonl`, the EdgeRunner pipeline
with `clean_mesh`, and `edgerunner_meto_noclean.jsonl`, without it; see
`tests/fixtures/edgerunner_meto.md`). Kept per mesh, stripped of everything else: the integer
vertices and faces the reference consumed, its model-level tokens (`tokens_model`), its face
order; for the clean meshes on which `geometry.quantize` of the float input the reference received is
not the bins it consumed (float32 rounding across a bin edge), that input; and, in
`edgerunner_meto_timings.json`, its recorded encode / decode times of the clean
records (for `benchmarks/bench_tokenizers.py`). All clean records are kept; of the no-clean ones, those whose consumed mesh differs from the
clean one's (raw duplicate, degenerate and non-manifold input), under the key prefix `noclean:`.

    .venv/bin/python scripts/make_meto_fixture.py [--src DIR] [--out tests/fixtures/edgerunner_meto.npz]
"""

from __future__ import annotations

import argparse
import io
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pixarmesh.geometry.quantize import quantize  # noqa: E402

SRC = ROOT.parent / "shared" / "reference" / "tokenizer-fixtures"


def _records(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _arrays(prefix: str, r: dict) -> dict[str, np.ndarray]:
    out = {
        f"{prefix}{r['name']}/vertices": np.array(r["consumed_vertices_int"], np.uint16),  # (V, 3) bins 0..511
        f"{prefix}{r['name']}/faces": np.array(r["consumed_faces"], np.int32),  # (F, 3)
        f"{prefix}{r['name']}/tokens": np.array(r["tokens_model"], np.uint16),  # (T,) model-level ids
        f"{prefix}{r['name']}/face_order": np.array(r["face_order"], np.int32),  # (F,) input face indices
    }
    floats = np.array(r["input_vertices"], np.float64)
    if not prefix and not np.array_equal(quantize(floats, 512), out[f"{r['name']}/vertices"]):
        out[f"{r['name']}/input_vertices"] = floats  # (V, 3) where meto's float32 rule is not floor's
    return out


def _same_mesh(a: dict, b: dict) -> bool:
    return a["consumed_faces"] == b["consumed_faces"] and a["consumed_vertices_int"] == b["consumed_vertices_int"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--src", default=str(SRC), help="the reference tokenizer-fixtures folder")
    ap.add_argument("--out", default=str(ROOT / "tests" / "fixtures" / "edgerunner_meto.npz"))
    args = ap.parse_args(argv)
    clean = _records(Path(args.src) / "edgerunner_meto.jsonl")
    raw = _records(Path(args.src) / "edgerunner_meto_noclean.jsonl")
    by_name = {r["name"]: r for r in clean}
    arrays = {}
    for r in clean:
        arrays.update(_arrays("", r))
    kept_raw = [r for r in raw if r["name"] not in by_name or not _same_mesh(r, by_name[r["name"]])]
    for r in kept_raw:
        arrays.update(_arrays("noclean:", r))
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    Path(args.out).write_bytes(buf.getvalue())
    timings = {r["name"]: {"faces": r["num_faces"], "encode_ms": r["encode_ms"], "decode_ms": r["decode_ms"]}
               for r in clean}
    Path(args.out).with_name("edgerunner_meto_timings.json").write_text(json.dumps(timings, indent=1) + "\n")
    print(f"wrote {len(clean)} clean + {len(kept_raw)} no-clean meshes to {args.out} ({len(buf.getvalue()) // 1024} KiB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
