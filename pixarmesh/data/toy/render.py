"""Ray-cast rendering of a toy room: shaded RGB, metric depth and panoptic ids per pixel.

One ray per pixel through ``K^-1 [c, r, 1]`` (the same pixel convention the back-projection uses),
first hit by trimesh's ray caster (Embree through `embreex` when installed, far faster). Depth is
the OpenCV camera z of the hit, so back-projecting it lands exactly on the surface.
"""

from __future__ import annotations

import numpy as np

from pixarmesh.geometry.camera import pixel_rays

__all__ = ["render", "RenderItem"]

RenderItem = tuple[np.ndarray, np.ndarray, int, np.ndarray]  # (vertices world (V,3), faces (F,3), panoptic id, rgb (3,))


def _intersector(vertices: np.ndarray, faces: np.ndarray):
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector
    except ImportError:  # no embreex: trimesh's pure-python caster (slow, needs rtree)
        from trimesh.ray.ray_triangle import RayMeshIntersector
    return RayMeshIntersector(mesh)


def render(items: list[RenderItem], K: np.ndarray, extrinsic: np.ndarray, height: int, width: int,
           light=(0.3, 0.8, -0.5)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb (H, W, 3) uint8, depth (H, W) float32 metres with NaN = no hit, panoptic ids (H, W) int64)."""
    vs, fs, ids, cols, off = [], [], [], [], 0
    for v, f, pid, rgb in items:
        vs.append(v)
        fs.append(f + off)
        ids.append(np.full(len(f), pid, np.int64))
        cols.append(np.broadcast_to(np.asarray(rgb, np.float64), (len(f), 3)))
        off += len(v)
    v, f = np.concatenate(vs), np.concatenate(fs)
    face_id, face_rgb = np.concatenate(ids), np.concatenate(cols)  # (F,), (F, 3)

    rows, cc = np.divmod(np.arange(height * width), width)
    d_cv = pixel_rays(K, rows, cc)  # (N, 3), z = 1
    r = extrinsic[:3, :3]
    origin = -r.T @ extrinsic[:3, 3]  # camera centre in the world
    dirs = d_cv @ r  # (N, 3) world directions (R^T d)
    tri = _intersector(v, f).intersects_first(np.broadcast_to(origin, dirs.shape).copy(), dirs)  # (N,)
    hit = tri >= 0

    depth = np.full(height * width, np.nan, np.float64)
    ids_out = np.zeros(height * width, np.int64)
    rgb = np.zeros((height * width, 3), np.float64)
    t_idx = tri[hit]
    a, b, c = v[f[t_idx, 0]], v[f[t_idx, 1]], v[f[t_idx, 2]]
    n = np.cross(b - a, c - a)  # (H, 3)
    dd = dirs[hit]
    t = np.einsum("ij,ij->i", n, a - origin) / np.einsum("ij,ij->i", n, dd)  # ray parameter = camera z
    depth[hit] = t
    ids_out[hit] = face_id[t_idx]
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    n *= -np.sign(np.einsum("ij,ij->i", n, dd))[:, None]  # face the camera
    lit = np.asarray(light, np.float64) / np.linalg.norm(light)
    view = dd / np.linalg.norm(dd, axis=1, keepdims=True)
    shade = 0.3 + 0.5 * np.clip(n @ lit, 0, 1) + 0.2 * np.clip(-np.einsum("ij,ij->i", n, view), 0, 1)  # (H,)
    rgb[hit] = face_rgb[t_idx] * shade[:, None]
    rgb = np.clip(np.rint(rgb * 255), 0, 255).astype(np.uint8).reshape(height, width, 3)
    return rgb, depth.reshape(height, width).astype(np.float32), ids_out.reshape(height, width)
