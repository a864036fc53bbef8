"""Mesh files of a prediction: one canonical PLY per object and a scene GLB with one node per object.

The GLB holds the objects' vertices already placed in the scene frame (node transforms are the
identity), each object one node named `{index:03d}_{class_name}` and coloured by its class.
Everything is written atomically (`pixarmesh.io`).
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from pixarmesh.io import atomic_write_bytes
from pixarmesh.preprocess.mesh_io import write_ply

__all__ = ["write_object_ply", "write_scene_glb", "class_color", "read_glb_nodes", "empty_glb"]

_PALETTE = np.array([  # (12, 3) uint8, one colour per class id 0..11
    [150, 150, 150], [31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
    [140, 86, 75], [227, 119, 194], [188, 189, 34], [23, 190, 207], [174, 199, 232], [255, 187, 120],
], dtype=np.uint8)


def class_color(class_id: int) -> np.ndarray:
    """(3,) uint8 RGB colour of a class (ids outside 0..11 share the grey of 0)."""
    return _PALETTE[class_id] if 0 <= class_id < len(_PALETTE) else _PALETTE[0]


def write_object_ply(path: str | Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Binary PLY of one mesh (V, 3) / (F, 3), written atomically."""
    write_ply(path, vertices, faces)


def write_scene_glb(path: str | Path, nodes: list[tuple[str, np.ndarray, np.ndarray, int]]) -> None:
    """GLB of (node name, vertices (V, 3) in the scene frame, faces (F, 3), class id) per object.

    A scene without objects is written as an empty GLB (a valid file with no nodes).
    """
    import trimesh

    if not nodes:  # trimesh refuses to export an empty scene
        atomic_write_bytes(path, empty_glb())
        return
    scene = trimesh.Scene()
    for name, v, f, cid in nodes:
        mesh = trimesh.Trimesh(np.asarray(v, np.float64), np.asarray(f, np.int64), process=False)
        mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=np.append(class_color(cid), 255))
        scene.add_geometry(mesh, node_name=name, geom_name=name)
    atomic_write_bytes(path, scene.export(file_type="glb"))


def empty_glb() -> bytes:
    """A valid binary glTF 2.0 file holding one empty scene (header + one space-padded JSON chunk)."""
    body = json.dumps({"asset": {"version": "2.0", "generator": "pixarmesh"}, "scenes": [{}], "scene": 0},
                      separators=(",", ":")).encode()
    body += b" " * (-len(body) % 4)
    chunk = struct.pack("<II", len(body), 0x4E4F534A) + body  # chunk type "JSON"
    return struct.pack("<4sII", b"glTF", 2, 12 + len(chunk)) + chunk


def read_glb_nodes(path: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Node name -> (vertices (V, 3) in the scene frame, faces (F, 3)) of a GLB (node transforms applied)."""
    import trimesh

    scene = trimesh.load(path, force="scene", process=False)
    out = {}
    for node in scene.graph.nodes_geometry:
        transform, geom = scene.graph[node]
        mesh = scene.geometry[geom]
        v = np.asarray(mesh.vertices, np.float64) @ transform[:3, :3].T + transform[:3, 3]
        out[str(node)] = (v, np.asarray(mesh.faces, np.int64))
    return out
