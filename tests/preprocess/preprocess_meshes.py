"""Hand-built test meshes for the preprocessing tests: tessellated planes, voxel solids, sample scans."""

from __future__ import annotations

import os

import numpy as np


def grid_plane(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The square [-1, 1]^2 at z = 0 as an n x n grid of quads, 2 triangles each (2 n^2 faces)."""
    xs = np.linspace(-1.0, 1.0, n + 1)
    gx, gy = np.meshgrid(xs, xs, indexing="ij")
    v = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)  # ((n+1)^2, 3)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return v, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def voxel_surface(occupied: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The closed, outward-oriented boundary of a set of unit voxels (2 triangles per exposed face)."""
    occ = np.pad(np.asarray(occupied, bool), 1)
    index: dict[tuple, int] = {}
    faces = []
    for axis in range(3):
        u, w = [a for a in range(3) if a != axis]
        step = np.diff(occ.astype(np.int8), axis=axis)  # +1: empty -> full along +axis
        for cell in zip(*np.nonzero(step), strict=True):
            base = list(cell)
            base[axis] += 1
            quad = []
            for du, dw in ((0, 0), (1, 0), (1, 1), (0, 1)):
                p = list(base)
                p[u] += du
                p[w] += dw
                quad.append(index.setdefault(tuple(p), len(index)))
            # (u, w, axis) is a right-handed frame iff (w - u) % 3 == 1; a +1 step faces -axis
            if (step[cell] > 0) == ((w - u) % 3 == 1):
                quad = quad[::-1]
            faces += [[quad[0], quad[1], quad[2]], [quad[0], quad[2], quad[3]]]
    vertices = np.array(sorted(index, key=index.get), np.float64)
    return vertices, np.array(faces, np.int64)


def sample_mesh_path(name: str) -> str:
    """A scan shipped in pymeshlab's package folder (tests/sample_meshes)."""
    import pymeshlab

    return os.path.join(os.path.dirname(pymeshlab.__file__), "tests", "sample_meshes", name)


def surface_distance_hausdorff(a_vertices, a_faces, b_vertices, b_faces, samples: int = 20000, seed: int = 0) -> float:
    """Independent symmetric Hausdorff estimate: pymeshlab's own sampler and distance query (not the seeded
    samples and open3d scene the code uses), max of both directions."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.asarray(a_vertices, np.float64), np.asarray(a_faces, np.int32)))
    ms.add_mesh(pymeshlab.Mesh(np.asarray(b_vertices, np.float64), np.asarray(b_faces, np.int32)))
    out = 0.0
    for sampled, target in ((0, 1), (1, 0)):
        r = ms.get_hausdorff_distance(sampledmesh=sampled, targetmesh=target, samplevert=True, sampleedge=False,
                                      sampleface=True, samplenum=samples, maxdist=pymeshlab.PureValue(10.0))
        out = max(out, float(r["max"]))
    return out


def crash_or_succeed(job, options):
    """A stand-in worker for the pool test: kills its process on a job named *crash*."""
    if "crash" in job.source:
        os._exit(3)
    return {"source": job.source, "status": "ok", "record": {"faces": 1}}


def sleep_then_succeed(job, options):
    """A stand-in worker that is still busy when its run is killed."""
    import time

    time.sleep(300)
    return {"source": job.source, "status": "ok", "record": {"faces": 1}}
