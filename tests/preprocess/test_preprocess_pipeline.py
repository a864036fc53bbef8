"""One mesh through the pipeline, on real scans and on marching-cubes shapes."""

from __future__ import annotations

import numpy as np
import pytest
from preprocess_meshes import sample_mesh_path, surface_distance_hausdorff

from pixarmesh.geometry.mesh import normalize_to_unit_cube
from pixarmesh.preprocess.mesh_io import load_mesh
from pixarmesh.preprocess.pipeline import BOUND, process_mesh
from pixarmesh.preprocess.sdf_shapes import sdf_mesh
from pixarmesh.preprocess.select import Candidate, select_candidate
from pixarmesh.tokenizers import build_tokenizer

MESHES = {
    "sphere": lambda: sdf_mesh("sphere", 40),
    "rounded_box": lambda: sdf_mesh("rounded_box", 40),
    "torus": lambda: sdf_mesh("torus", 40),
    "bunny10k": lambda: load_mesh(sample_mesh_path("bunny10k_textured.obj")),  # real scan, 10k faces
    "cow": lambda: load_mesh(sample_mesh_path("cow.obj")),
}


@pytest.fixture(scope="module")
def processed():
    out = {}
    for name, make in MESHES.items():
        v, f = make()
        record, (cv, cf) = process_mesh(v, f)
        out[name] = (v, f, record, cv, cf)
    return out


pytestmark = pytest.mark.slow


@pytest.mark.parametrize("name", list(MESHES))
def test_outputs_meet_their_face_target(processed, name):
    v, f, record, cv, cf = processed[name]
    assert record["status"] == "ok"
    assert record["faces"] == len(cf) <= record["target_faces"] <= 4000
    assert record["vertices"] == len(cv) and cf.max() < len(cv)
    for cand in record["candidates"]:
        assert cand["faces"] <= cand["target_faces"]
    if len(f) > 4000:
        assert record["faces"] < len(f)
    assert np.abs(cv).max() <= BOUND + 1e-9  # canonical frame


@pytest.mark.parametrize("name", list(MESHES))
def test_reported_hausdorff_agrees_with_an_independent_estimate(processed, name):
    v, f, record, cv, cf = processed[name]
    used, ff = np.unique(f, return_inverse=True)
    canon, _, _ = normalize_to_unit_cube(v[used], BOUND)
    independent = surface_distance_hausdorff(cv, cf, canon, ff.reshape(-1, 3))
    assert independent > 0
    assert abs(record["hausdorff"] - independent) <= 0.2 * independent


@pytest.mark.parametrize("name", list(MESHES))
def test_choice_is_what_the_tau_rule_says(processed, name):
    _, _, record, _, _ = processed[name]
    cands = [Candidate(**c) for c in record["candidates"]]
    assert len(cands) >= 4  # one per q at least
    best = select_candidate(cands, 0.01)
    assert (best.q, best.target_faces, best.faces, best.hausdorff) == (
        record["q"], record["target_faces"], record["faces"], record["hausdorff"]
    )
    under = [c for c in cands if c.hausdorff < 0.01]
    if under:
        assert record["faces"] == min(c.faces for c in under)
    else:
        assert record["hausdorff"] == min(c.hausdorff for c in cands)


@pytest.mark.parametrize("name", list(MESHES))
def test_record_maps_back_to_the_local_frame(processed, name):
    v, f, record, cv, cf = processed[name]
    local = cv / record["scale"] + np.array(record["centre"])  # (V', 3)
    lo, hi = v[np.unique(f)].min(0), v[np.unique(f)].max(0)
    slack = record["hausdorff"] / record["scale"] + 1e-9
    assert np.all(local.min(0) >= lo - slack) and np.all(local.max(0) <= hi + slack)


@pytest.mark.parametrize("name", ["sphere", "torus", "bunny10k"])
def test_token_counts_are_those_of_the_written_mesh(processed, name):
    _, _, record, cv, cf = processed[name]
    for tok in ("edgerunner", "bpt"):
        assert record["tokens"][tok] == len(build_tokenizer(tok).encode(cv, cf))
    # DESIGN §3: EdgeRunner needs ~0.45 x 9 tokens per face on closed meshes, BPT 0.21-0.27
    assert 0.4 <= record["tokens"]["edgerunner"] / (9 * record["faces"]) <= 0.6
    assert 0.15 <= record["tokens"]["bpt"] / (9 * record["faces"]) <= 0.35
