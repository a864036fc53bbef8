"""Reading input meshes and writing the chosen mesh, with errors that name the file and the problem."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pixarmesh.geometry.mesh import validate_mesh
from pixarmesh.io import atomic_write_bytes

__all__ = ["MESH_SUFFIXES", "load_mesh", "write_ply"]

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".off")


def load_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, faces (F, 3) int64) of a mesh file; scenes (e.g. GLB) are flattened with
    their node transforms. `ValueError("<path>: <problem>")` when unreadable, empty, non-finite or faceless."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    try:
        loaded = trimesh.load(str(path), process=False)
        if isinstance(loaded, trimesh.points.PointCloud):
            raise ValueError(f"{path}: no faces (a point cloud of {len(loaded.vertices)} points)")
        if isinstance(loaded, trimesh.Scene):
            loaded = loaded.to_geometry() if loaded.geometry else trimesh.Trimesh()  # node transforms applied
    except ValueError as e:
        if str(e).startswith(str(path)):
            raise
        raise ValueError(f"{path}: unreadable ({type(e).__name__}: {e})") from None
    except Exception as e:  # trimesh raises many types for corrupt files
        raise ValueError(f"{path}: unreadable ({type(e).__name__}: {e})") from None
    vertices = getattr(loaded, "vertices", None)
    faces = getattr(loaded, "faces", None)
    if vertices is None or len(vertices) == 0:
        raise ValueError(f"{path}: empty (no vertices)")
    if faces is None or len(faces) == 0:
        raise ValueError(f"{path}: no faces")
    try:
        return validate_mesh(np.asarray(vertices), np.asarray(faces))
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


def write_ply(path: str | Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Binary PLY, written atomically."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False)
    atomic_write_bytes(path, mesh.export(file_type="ply"))
