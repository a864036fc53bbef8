"""process_mesh on hand-made cases: flat shapes, bad input, token limits and tokenizer failures."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pixarmesh.preprocess.pipeline import process_mesh


def _tessellated_box():
    box = trimesh.creation.box((2.0, 1.0, 4.0))
    box.apply_translation([10.0, -3.0, 5.0])
    for _ in range(4):
        box = box.subdivide()
    return box.vertices, box.faces


def test_tessellated_box_becomes_12_faces_in_the_canonical_frame():
    v, f = _tessellated_box()
    record, (cv, cf) = process_mesh(v, f, tokenizers=())
    assert len(f) == 3072 and record["faces"] == 12 and record["vertices"] == 8
    assert record["target_faces"] == 800 and record["hausdorff"] < 1e-6
    assert record["centre"] == pytest.approx([10.0, -3.0, 5.0]) and record["scale"] == pytest.approx(0.95 * 2 / 4.0)
    assert np.allclose(np.unique(np.abs(cv), axis=0), [[0.475, 0.2375, 0.95]])  # the canonical box corners
    # one candidate per q: the planar result meets the smallest target, larger ones are not tried
    assert [(c["q"], c["target_faces"]) for c in record["candidates"]] == [(q, 800) for q in (128, 256, 512, 1024)]


def test_bad_inputs_raise_value_errors():
    v, f = _tessellated_box()
    bad = v.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN or infinite"):
        process_mesh(bad, f, tokenizers=())
    with pytest.raises(ValueError, match="no faces"):
        process_mesh(v, np.zeros((0, 3), np.int64), tokenizers=())
    with pytest.raises(ValueError, match="out of range"):
        process_mesh(v, f + len(v), tokenizers=())
    collinear = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0.0]])
    for faces in ([[0, 1, 2], [1, 2, 3]], [[0, 0, 1], [2, 3, 3]]):  # zero area; a repeated vertex
        with pytest.raises(ValueError, match="every one of the 2 faces is degenerate"):
            process_mesh(collinear, np.array(faces), tokenizers=())


def test_a_two_sided_sheet_becomes_one_consistently_wound_side():
    """Exporters write a two-sided surface as its faces, then the same faces reversed: keep the first side."""
    box = trimesh.creation.box((1.0, 1.0, 1.0)).subdivide().subdivide()
    top = box.faces[box.triangles_center[:, 2] > 0.49]  # a tessellated unit square at z = 0.5, normals +z
    record, (cv, cf) = process_mesh(box.vertices, np.concatenate([top, top[:, ::-1]]), tokenizers=())
    assert record["faces"] == 2
    normals = trimesh.Trimesh(cv, cf, process=False).face_normals
    np.testing.assert_allclose(normals[:, 2], 1.0, atol=1e-9)


def test_max_tokens_rejects_with_the_reason():
    from pixarmesh.tokenizers import build_tokenizer

    v, f = _tessellated_box()
    free, (cv, cf) = process_mesh(v, f, tokenizers=("edgerunner", "bpt"))
    n_er, n_bpt = (len(build_tokenizer(t).encode(cv, cf)) for t in ("edgerunner", "bpt"))
    assert free["status"] == "ok" and free["tokens"] == {"edgerunner": n_er, "bpt": n_bpt}
    assert n_er == 1 + 9 + 11 * 4 and n_bpt < n_er  # one EdgeRunner strip: BOM + 3 vertices, then L/R + tip
    limit = n_bpt
    record, _ = process_mesh(v, f, tokenizers=("edgerunner", "bpt"), max_tokens=limit)
    assert record["status"] == "rejected" and record["reason"] == f"edgerunner: {n_er} tokens > {limit}"
    ok, _ = process_mesh(v, f, tokenizers=("edgerunner", "bpt"), max_tokens=n_er)
    assert ok["status"] == "ok" and "reason" not in ok


def test_a_tokenizer_failure_is_recorded_not_raised(monkeypatch):
    from pixarmesh.preprocess import tokens
    from pixarmesh.tokenizers import build_tokenizer

    class Broken:
        def encode(self, vertices, faces):
            raise ValueError("cannot encode this")

    monkeypatch.setattr(tokens, "_tokenizer", lambda name: Broken() if name == "bpt" else build_tokenizer(name))
    v, f = _tessellated_box()
    record, _ = process_mesh(v, f, tokenizers=("edgerunner", "bpt"))
    assert record["status"] == "ok" and record["tokens"] == {"edgerunner": 54, "bpt": None}
    assert record["token_errors"] == {"bpt": "ValueError: cannot encode this"}
    rejected, _ = process_mesh(v, f, tokenizers=("edgerunner", "bpt"), max_tokens=1000)
    assert rejected["status"] == "rejected" and rejected["reason"].startswith("bpt: token count unavailable")


def test_a_box_with_split_sides_is_welded_into_one_closed_12_face_mesh():
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    for _ in range(3):
        box = box.subdivide()
    # every side its own vertices (as an OBJ with per-face normals or UV seams stores them)
    sides = np.round(box.face_normals).astype(int)
    parts = []
    for axis in range(3):
        for sign in (-1, 1):
            part = box.submesh([np.flatnonzero(sides[:, axis] == sign)], append=True)
            parts.append(part)
    split = trimesh.util.concatenate(parts)
    assert len(split.vertices) > len(box.vertices)
    record, (v, f) = process_mesh(split.vertices, split.faces, tokenizers=())
    out = trimesh.Trimesh(v, f, process=False)
    assert record["faces"] == 12 and record["vertices"] == 8 and out.is_watertight


def test_the_same_mesh_gives_the_same_record_every_time():
    """Candidates with equal face counts used to be split by pymeshlab's unseeded Hausdorff sampling."""
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.3)  # every q gives the same 800-face mesh
    runs = [process_mesh(sphere.vertices, sphere.faces, tokenizers=(), hausdorff_samples=5000)[0] for _ in range(2)]
    assert runs[0] == runs[1]  # pymeshlab's sampler: q 128, then 1024, and other distances each time
    assert runs[0]["q"] == 128  # equal meshes: the tie goes to the first q
