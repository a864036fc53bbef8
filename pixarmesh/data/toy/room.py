"""Toy rooms: floor, walls and ceiling, non-overlapping furniture placement with random yaw, a camera.

`make_room(rng, catalog, height, width)` returns a `Room`: the structural surfaces (as world meshes
with their class), the placed objects (model id, class, local -> world transform) and a pinhole
camera standing near the front wall, pitched down, looking into the room.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pixarmesh.data.schema import CEILING, FLOOR, WALL
from pixarmesh.geometry.boxes import rotation_y
from pixarmesh.geometry.camera import camera_from_pose

__all__ = ["Room", "PlacedObject", "make_room", "CatalogEntry"]


@dataclass
class CatalogEntry:
    model_id: str
    class_id: int
    vertices: np.ndarray  # (V, 3) local frame, metres
    faces: np.ndarray  # (F, 3)


@dataclass
class PlacedObject:
    model_id: str
    class_id: int
    inst_id: int
    transform: np.ndarray  # (4, 4) local -> world


@dataclass
class Room:
    size: tuple[float, float, float]  # (width x, height y, depth z)
    surfaces: list[tuple[int, int, np.ndarray, np.ndarray]]  # (class, inst, vertices (V, 3), faces (F, 3)) world
    objects: list[PlacedObject] = field(default_factory=list)
    K: np.ndarray | None = None  # (3, 3)
    wrd2cam_rect: np.ndarray | None = None  # (4, 4)
    rect_inv: np.ndarray | None = None  # (3, 3)
    extrinsic: np.ndarray | None = None  # (4, 4) world -> OpenCV camera


def _quad(a, b, c, d) -> tuple[np.ndarray, np.ndarray]:
    """Two triangles over the corners a, b, c, d (counter-clockwise seen from the front side)."""
    return np.array([a, b, c, d], np.float64), np.array([[0, 1, 2], [0, 2, 3]], np.int64)


def _surfaces(w: float, h: float, d: float) -> list:
    x0, x1, z0, z1 = -w / 2, w / 2, -d / 2, d / 2
    out = [(FLOOR, 1, *_quad([x0, 0, z0], [x0, 0, z1], [x1, 0, z1], [x1, 0, z0])),
           (CEILING, 1, *_quad([x0, h, z0], [x1, h, z0], [x1, h, z1], [x0, h, z1])),
           (WALL, 1, *_quad([x0, 0, z1], [x0, h, z1], [x1, h, z1], [x1, 0, z1])),  # back wall, faces -z
           (WALL, 2, *_quad([x0, 0, z0], [x0, h, z0], [x0, h, z1], [x0, 0, z1])),  # left (x0), faces +x
           (WALL, 3, *_quad([x1, 0, z1], [x1, h, z1], [x1, h, z0], [x1, 0, z0])),  # right (x1), faces -x
           (WALL, 4, *_quad([x1, 0, z0], [x1, h, z0], [x0, h, z0], [x0, 0, z0]))]  # front, faces +z
    return out


def make_room(rng: np.random.Generator, catalog: dict[int, list[CatalogEntry]], height: int, width: int,
              num_objects: tuple[int, int] = (3, 8)) -> Room:
    """A random room with furniture from `catalog` (class -> entries) and a camera for an H x W image."""
    w, h, d = rng.uniform(3.5, 6.0), rng.uniform(2.6, 3.0), rng.uniform(4.0, 6.5)
    room = Room((w, h, d), _surfaces(w, h, d))
    classes = sorted(catalog)
    placed: list[tuple[float, float, float]] = []  # (x, z, radius) footprints
    n = int(rng.integers(num_objects[0], num_objects[1] + 1))
    for _ in range(n):
        cls = int(rng.choice(classes))
        entry = catalog[cls][int(rng.integers(len(catalog[cls])))]
        scale = rng.uniform(0.9, 1.1)
        ext = entry.vertices.max(axis=0) - entry.vertices.min(axis=0)
        radius = 0.5 * float(np.hypot(ext[0], ext[2])) * scale + 0.05
        if 2 * radius > min(w, d - 1.5):
            continue
        yaw = rng.uniform(-np.pi, np.pi) if rng.random() < 0.5 else np.pi + rng.uniform(-np.pi / 4, np.pi / 4)
        for _try in range(30):
            x = rng.uniform(-w / 2 + radius, w / 2 - radius)
            z = rng.uniform(-d / 2 + 1.5 + radius, d / 2 - radius)
            if all(np.hypot(x - px, z - pz) >= radius + pr for px, pz, pr in placed):
                break
        else:
            continue
        placed.append((x, z, radius))
        t = np.eye(4)
        t[:3, :3] = scale * rotation_y(yaw)
        t[:3, 3] = [x, 0.0, z]
        room.objects.append(PlacedObject(entry.model_id, entry.class_id, len(room.objects) + 1, t))
    cam = [rng.uniform(-0.2, 0.2) * w, rng.uniform(1.3, 1.7), -d / 2 + rng.uniform(0.15, 0.35)]
    focal = 0.8 * max(height, width) * rng.uniform(0.9, 1.1)  # ~ 64 degrees horizontal field of view
    room.K, room.wrd2cam_rect, room.rect_inv, room.extrinsic = camera_from_pose(
        cam, yaw=rng.uniform(-0.25, 0.25), pitch=rng.uniform(0.2, 0.45), focal=focal, height=height, width=width)
    return room
