"""Data-test fixtures: the session toy world plus its processed (canonical) meshes."""

from __future__ import annotations

import json

import pytest

from pixarmesh.data.front3d import read_ply
from pixarmesh.data.toy.writer import mesh_to_ply_bytes
from pixarmesh.geometry.mesh import normalize_to_unit_cube, quantize_mesh
from pixarmesh.io import atomic_write_bytes, atomic_write_text


def write_processed_fixture(root):
    """A stand-in for `pixarmesh preprocess` in the same output format (canonical ply + record json).

    Canonical = the GT mesh normalized (AABB centred, longest side to [-0.95, 0.95]); no decimation.
    """
    out = root / "processed"
    for ply in sorted((root / "meshes").glob("*.ply")):
        v, f = read_ply(ply)
        canon, centre, scale = normalize_to_unit_cube(v, 0.95)
        qv, qf = quantize_mesh(canon, f, 512)
        atomic_write_bytes(out / ply.name, mesh_to_ply_bytes(canon, f))
        rec = {"source": str(ply), "q": 512, "target_faces": None, "faces": int(len(qf)), "vertices": int(len(qv)),
               "hausdorff": 0.0, "centre": centre.tolist(), "scale": float(scale), "tokens": {}}
        atomic_write_text(out / f"{ply.stem}.json", json.dumps(rec))
    return out


@pytest.fixture(scope="session")
def processed_toy_world(toy_world):
    write_processed_fixture(toy_world)
    return toy_world
