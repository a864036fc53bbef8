"""Point-to-mesh distances and the symmetric Hausdorff distance between two triangle meshes.

- `point_mesh_distance(points, vertices, faces)`: exact unsigned distances (open3d ray-casting scene);
- `surface_samples(vertices, faces, count, seed)`: the vertices plus `count` area-uniform points on the
  faces, from a seeded generator, so every distance built on them is reproducible (the vertices are
  there because a Hausdorff distance is a maximum, often reached at a corner; the evaluation
  protocol's clouds, `eval.protocol.sample_surface`, are area-uniform points alone, as the reference's);
- `hausdorff_distance(a, b)`: the max of both one-sided distances, each measured at the samples of
  one mesh against the other mesh's exact surface; `HausdorffReference(b)` keeps b's side for many a. Seeded: the same meshes always give the same value
  (pymeshlab's sampler has no seed, and its ~2 % noise decided between near-equal candidates).
"""

from __future__ import annotations

import numpy as np

__all__ = ["SurfaceDistance", "point_mesh_distance", "surface_samples", "HausdorffReference", "hausdorff_distance"]


class SurfaceDistance:
    """Unsigned distances to one triangle mesh (V, 3) / (F, 3); its open3d ray-casting scene is built once."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        import open3d as o3d

        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(np.asarray(vertices, np.float32), np.asarray(faces, np.uint32))

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(N,) distances of points (N, 3)."""
        return self.scene.compute_distance(np.asarray(points, np.float32)).numpy().astype(np.float64)


def point_mesh_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N,) unsigned distances of points (N, 3) to the triangle mesh (V, 3) / (F, 3)."""
    return SurfaceDistance(vertices, faces)(points)


def surface_samples(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int = 0) -> np.ndarray:
    """(V + count, 3): the vertices, then `count` points uniform over the surface area (none when it has no area)."""
    v = np.asarray(vertices, np.float64)
    tri = v[np.asarray(faces, np.int64)]  # (F, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)  # (F,)
    total = float(area.sum())
    if count <= 0 or total <= 0:
        return v.copy()
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(tri), size=count, p=area / total)
    r1, r2 = np.sqrt(rng.random(count))[:, None], rng.random(count)[:, None]  # uniform barycentrics
    t = tri[pick]
    pts = (1 - r1) * t[:, 0] + r1 * (1 - r2) * t[:, 1] + r1 * r2 * t[:, 2]  # (count, 3)
    return np.concatenate([v, pts])


class HausdorffReference:
    """The reference side of many Hausdorff distances: its samples and its distance scene made once.

    `HausdorffReference(v, f, samples, seed).to(cv, cf)` equals `hausdorff_distance(cv, cf, v, f, samples, seed)`.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, samples: int = 20000, seed: int = 0):
        self.samples, self.seed = samples, seed
        self.distance = SurfaceDistance(vertices, faces)
        self.points = surface_samples(vertices, faces, samples, seed + 1)  # (V + samples, 3)

    def to(self, vertices: np.ndarray, faces: np.ndarray) -> float:
        """Symmetric Hausdorff distance between the mesh (V, 3) / (F, 3) and the reference."""
        there = self.distance(surface_samples(vertices, faces, self.samples, self.seed)).max()
        back = SurfaceDistance(vertices, faces)(self.points).max()
        return float(max(there, back))


def hausdorff_distance(a_vertices: np.ndarray, a_faces: np.ndarray, b_vertices: np.ndarray, b_faces: np.ndarray,
                       samples: int = 20000, seed: int = 0) -> float:
    """Symmetric Hausdorff distance, each direction measured at one mesh's vertices plus `samples` surface points."""
    return HausdorffReference(b_vertices, b_faces, samples, seed).to(a_vertices, a_faces)
