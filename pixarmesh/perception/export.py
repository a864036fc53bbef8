"""What `pixarmesh reconstruct` writes for one photo, given the reconstructed objects in the gravity frame.

`export_reconstruction(out, perceived, objects)` writes, atomically (`io.atomic_output_dir`: a new
folder appears in one rename; in a folder holding an earlier reconstruction only its entries are
replaced, and any other file there stays; a non-empty folder it did not write is refused unless
`overwrite`):

- `scene.glb` (only when there are objects): every object mesh as a node `{k:02d}_{label}` coloured by class, in the gravity frame
  (Y up, Z forward, X left: right-handed, metres, origin at the camera centre);
- `objects/{k:02d}_{label}.ply`: each mesh alone, same frame;
- `objects.json`: per object its label, class id, detection score, mask index, the mask's inclusive
  pixel box, the 3-D pose corners (8, 3) when known and the mesh's bounds and face count; plus the
  camera (K, rect_inv, pitch, roll, floor found) and the objects that failed, with their reasons;
- `preview.png`: the photo with the instance masks and labels (left) beside the meshes rendered back
  into the camera with flat shading (right).
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pixarmesh.data.schema import CLASS_NAMES
from pixarmesh.geometry.camera import project_to_pixels
from pixarmesh.io import atomic_output_dir, atomic_write_bytes, atomic_write_text
from pixarmesh.perception.instances import mask_box

__all__ = ["ReconstructedObject", "export_reconstruction", "class_colour", "render_meshes", "overlay_masks"]
RECONSTRUCT_OWNER = "reconstruct"  # the command named in the output folder's manifest


@dataclass
class ReconstructedObject:
    vertices: np.ndarray  # (V, 3) gravity frame, metres
    faces: np.ndarray  # (F, 3) int
    class_id: int
    score: float
    mask_index: int  # which instance mask of the photo it came from
    corners: np.ndarray | None = None  # (8, 3) predicted pose corners, gravity frame


def class_colour(class_id: int) -> np.ndarray:
    """(3,) uint8 RGB colour of a class (a fixed hue per id)."""
    import colorsys

    r, g, b = colorsys.hsv_to_rgb((int(class_id) * 0.618034) % 1.0, 0.65, 0.95)
    return np.floor(np.array([r, g, b]) * 255).astype(np.uint8)


def overlay_masks(image: np.ndarray, masks: np.ndarray, class_ids, alpha: float = 0.5) -> np.ndarray:
    """(H, W, 3) uint8: the image with each mask (K, H, W) tinted in its class colour and labelled."""
    import cv2

    out = np.asarray(image, np.float64).copy()
    for m, c in zip(masks, class_ids, strict=True):
        out[m] = (1 - alpha) * out[m] + alpha * class_colour(c).astype(np.float64)
    out = out.astype(np.uint8)
    for m, c in zip(masks, class_ids, strict=True):
        if m.any():
            x0, y0, _, _ = mask_box(m)
            cv2.putText(out, CLASS_NAMES[int(c)], (x0, max(y0 + 10, 10)), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                        (255, 255, 255), 1, cv2.LINE_AA)
    return out


def render_meshes(objects: list[ReconstructedObject], K, wrd2cam_rect, rect_inv, height: int, width: int,
                  background: int = 32) -> np.ndarray:
    """(H, W, 3) uint8 flat-shaded render of the meshes seen from the camera (painter's algorithm)."""
    import cv2

    img = np.full((height, width, 3), background, np.uint8)
    tris, depths, colours = [], [], []
    light = np.array([0.3, 0.8, -0.5]) / np.linalg.norm([0.3, 0.8, -0.5])  # gravity frame, from above and front
    for ob in objects:
        v = np.asarray(ob.vertices, np.float64)
        f = np.asarray(ob.faces, np.int64)
        if len(f) == 0:
            continue
        pix, z = project_to_pixels(v, K, wrd2cam_rect, rect_inv)  # (V, 2) (row, col), (V,)
        tri = v[f]  # (F, 3, 3)
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        shade = 0.35 + 0.65 * np.abs(n @ light)  # (F,) two-sided
        ok = (z[f] > 1e-3).all(axis=1)
        tris.append(pix[f][ok][..., ::-1])  # (F', 3, 2) as (x, y)
        depths.append(z[f][ok].mean(axis=1))
        colours.append(shade[ok, None] * class_colour(ob.class_id).astype(np.float64))
    if not tris:
        return img
    tris, depths, colours = np.concatenate(tris), np.concatenate(depths), np.concatenate(colours)
    for i in np.argsort(-depths):  # far to near
        cv2.fillConvexPoly(img, np.rint(tris[i] * 16).astype(np.int32), colours[i].tolist(), cv2.LINE_AA, 4)
    return img


def _png(image: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image[..., ::-1]))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def export_reconstruction(out: str | Path, perceived, objects: list[ReconstructedObject],
                          failed: list[dict] | None = None, extra: dict | None = None,
                          inference: Path | None = None, overwrite: bool = False) -> dict:
    """Write the reconstruction of one `PerceivedImage` (module docstring); returns the objects.json content.

    `failed` lists the objects that could not be reconstructed (recorded, never dropped); `extra` is
    merged into objects.json; `inference`, a folder, is moved in as `inference/` with the rest.
    """
    import trimesh

    scene = trimesh.Scene()
    records = []
    inst = perceived.instances
    with atomic_output_dir(out, RECONSTRUCT_OWNER, overwrite) as tmp:
        for k, ob in enumerate(objects):
            label = CLASS_NAMES.get(int(ob.class_id), "other")
            name = f"{k:02d}_{label}"
            mesh = trimesh.Trimesh(np.asarray(ob.vertices, np.float64), np.asarray(ob.faces, np.int64), process=False)
            mesh.visual.face_colors = np.append(class_colour(ob.class_id), 255).astype(np.uint8)
            scene.add_geometry(mesh, node_name=name, geom_name=name)
            atomic_write_bytes(tmp / "objects" / f"{name}.ply", trimesh.exchange.ply.export_ply(mesh, encoding="binary"))
            m = inst.masks[ob.mask_index] if 0 <= ob.mask_index < len(inst) else None
            records.append({
                "index": k, "name": name, "label": label, "class_id": int(ob.class_id), "score": float(ob.score),
                "mask_index": int(ob.mask_index), "box": mask_box(m) if m is not None and m.any() else None,
                "corners": None if ob.corners is None else np.asarray(ob.corners, np.float64).tolist(),
                "bounds": [mesh.bounds[0].tolist(), mesh.bounds[1].tolist()] if len(mesh.vertices) else None,
                "num_faces": int(len(mesh.faces)), "mesh": f"objects/{name}.ply"})
        g = perceived.gravity
        doc = {"image_id": perceived.uid, "frame": "gravity (Y up, Z forward, X left; metres; origin at the camera)",
               "camera": {"K": perceived.K.tolist(), "rect_inv": g.rect_inv.tolist(),
                          "wrd2cam_rect": g.wrd2cam_rect.tolist(), "pitch_deg": g.pitch_deg, "roll_deg": g.roll_deg,
                          "floor_found": g.floor_found, "intrinsics_source": perceived.focal_source},
               "scene": "scene.glb" if objects else None, "objects": records,
               "failed_objects": list(failed or []), **(extra or {})}
        if objects:  # (an empty scene has no GLB)
            atomic_write_bytes(tmp / "scene.glb", scene.export(file_type="glb"))
        atomic_write_text(tmp / "objects.json", json.dumps(doc, indent=1))
        h, w = perceived.depth.shape
        left = overlay_masks(perceived.image, inst.masks, inst.class_ids)
        right = render_meshes(objects, perceived.K, g.wrd2cam_rect, g.rect_inv, h, w)
        atomic_write_bytes(tmp / "preview.png", _png(np.concatenate([left, right], axis=1)))
        if inference is not None:
            shutil.move(str(inference), str(tmp / "inference"))
    return doc
