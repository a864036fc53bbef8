"""The official output layout (`pixarmesh eval --pred DIR --pred-layout official`): any method's meshes, scored.

A folder in this layout holds, flat:

    DIR/{uid}_{obj}.ply   object level: the mesh of object `obj` of image `uid`, in any frame (each cloud
                          is normalized on its own and 7-DoF aligned; Y must point up, the alignment's
                          initial rotations are yaws). `obj` is the object's position in the packed row's
                          `objects` lists (0-based, every listed object counts, visible or not): the
                          official object-level run, with GT masks, writes one file per listed object.
    DIR/{uid}.glb         scene level: the composed scene, one geometry per object, in the official
                          scene frame (the gravity frame with x and y negated: x right, y down, z
                          forward, a gravity-rectified OpenCV camera frame) at any scale and offset (the
                          scene is pre-aligned by size and centroid, then 7-DoF aligned). Node transforms
                          are applied (the official composer writes none) and geometries are taken in
                          node-name order, numbers compared as numbers (`obj_2` before `obj_10`).

Coverage counts the GT objects that have an object file (a folder of scene files alone covers none).
The official code writes the object files with `scripts/infer.py --run-type obj` and the scene files
with `scripts/compose_scene.py` (into `scenes/`); both kinds may sit in one folder. Other names are
ignored (the official `{uid}_{obj}_pose.npz` files, for instance). `write_official_layout` writes a
folder of ours in this layout (the equivalence test scores both).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pixarmesh.data.eval_data import OFFICIAL_FROM_GRAVITY
from pixarmesh.data.front3d import DataError, PackedReader, read_ply
from pixarmesh.eval.predictions import PredictionSet, read_predictions
from pixarmesh.geometry.boxes import transform_points
from pixarmesh.infer.export import read_glb_nodes, write_object_ply, write_scene_glb

__all__ = ["OfficialImage", "OfficialSet", "read_official", "write_official_layout"]

Mesh = tuple[np.ndarray, np.ndarray]
_OBJECT_FILE = re.compile(r"^(?P<uid>.+)_(?P<obj>\d+)\.ply$")


@dataclass
class OfficialImage:
    uid: str
    objects: dict[int, Mesh | str] = field(default_factory=dict)  # obj position -> mesh, or why it is unreadable
    scene: list[Mesh] | None = None  # geometries of `{uid}.glb` (official scene frame); None: no scene file
    scene_error: str | None = None  # why `{uid}.glb` could not be read


@dataclass
class OfficialSet:
    root: Path
    images: dict[str, OfficialImage]
    unreadable: dict[str, str] = field(default_factory=dict)  # uid -> why its scene file could not be read
    inputs: dict = field(default_factory=dict)  # not recorded in this layout
    grow_boxes: float | None = None
    layout: str = "official"

    @property
    def method(self) -> str:
        return f"{self.root.name} (official layout)"


def _read_scene(path: Path) -> list[Mesh]:
    try:
        nodes = read_glb_nodes(path)
    except Exception as e:  # trimesh raises many types on bad files
        raise DataError(f"{path}: cannot read the scene ({e})") from e
    # in node-name order, numbers compared as numbers ("obj_2" before "obj_10"): the sampled points depend on it
    order = sorted(nodes, key=lambda name: [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name)])
    return [nodes[name] for name in order if len(nodes[name][1])]


def read_official(root: str | Path) -> OfficialSet:
    """Every `{uid}_{obj}.ply` and `{uid}.glb` under `root`; unreadable files are recorded, not fatal."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: prediction folder not found")
    images: dict[str, OfficialImage] = {}
    for path in sorted(root.glob("*.ply")):
        m = _OBJECT_FILE.match(path.name)
        if not m:
            continue
        img = images.setdefault(m["uid"], OfficialImage(m["uid"]))
        try:
            img.objects[int(m["obj"])] = read_ply(path)
        except DataError as e:
            img.objects[int(m["obj"])] = str(e)
    unreadable = {}
    for path in sorted(root.glob("*.glb")):
        img = images.setdefault(path.stem, OfficialImage(path.stem))
        try:
            img.scene = _read_scene(path)
        except DataError as e:
            img.scene_error = unreadable[path.stem] = str(e)
    return OfficialSet(root=root, images=images, unreadable=unreadable)


def write_official_layout(predictions: str | Path | PredictionSet, data_root: str | Path, out: str | Path,
                          split: str = "test") -> int:
    """Write a prediction folder of ours in the official layout under `out`; returns the files written.

    Object files are the ok objects' canonical meshes named by their GT object's position in the row
    (objects standing for no GT object have no name in this layout and are left out); the scene file
    holds every ok object placed in the official scene frame (metres).
    """
    preds = predictions if isinstance(predictions, PredictionSet) else read_predictions(predictions)
    table = PackedReader(data_root).object_table(split)
    positions = {uid: {inst: k for k, inst in enumerate(ids)} for uid, ids in zip(table["uid"], table["inst_ids"],
                                                                               strict=True)}
    out = Path(out)
    written = 0
    for uid, pred in preds.images.items():
        pos = positions.get(uid, {})
        nodes = []
        for o in pred.objects:
            if not o.ok:
                continue
            if o.inst_id in pos:
                write_object_ply(out / f"{uid}_{pos[o.inst_id]}.ply", o.vertices, o.faces)
                written += 1
            nodes.append((f"obj_{o.index}", transform_points(OFFICIAL_FROM_GRAVITY, pred.placed(o)), o.faces,
                          o.class_id))
        write_scene_glb(out / f"{uid}.glb", nodes)
        written += 1
    return written
