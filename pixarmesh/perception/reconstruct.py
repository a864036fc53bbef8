"""`pixarmesh reconstruct photo.jpg`: perception, then the scene inference of `pixarmesh.infer`, then the outputs.

1. The checkpoint's run config and the three perception models are resolved first (a missing one
   fails at once); the photo is read (a bad file names itself).
2. `perceive_image` gives depth, K, gravity and instance masks; the perception models are released.
   With no instance at all the outputs are written without a scene (objects.json says why).
3. The photo is written as a one-image dataset root (`writer.write_packed`: packed row, `pred/`
   depth and masks) and `pixarmesh.infer.commands.infer` runs on it with predicted depth, masks and
   layout, exactly as on a test split.
4. `export.export_reconstruction` writes `DIR/scene.glb`, `DIR/objects/*.ply` (placed, metres,
   gravity frame), `DIR/objects.json` (classes, 2-D boxes, detection scores, 3-D corners, failures)
   and `DIR/preview.png`; the intermediate dataset root and the raw inference output are kept in
   `DIR/inference/`. `DIR` appears in one rename.

(`perception` and `infer` are both orchestration layers; this module is the one place they meet.)
"""

from __future__ import annotations

import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np

from pixarmesh.io import check_output_dir
from pixarmesh.perception.export import RECONSTRUCT_OWNER, ReconstructedObject, export_reconstruction
from pixarmesh.perception.frontend import PerceptionSettings, perceive_image
from pixarmesh.perception.models import load_perception_models
from pixarmesh.perception.runner import read_image
from pixarmesh.perception.writer import write_packed

__all__ = ["reconstruct", "placed_objects"]


def placed_objects(pred, infer_dir: Path, scores: np.ndarray) -> tuple[list[ReconstructedObject], list[dict]]:
    """(objects in the gravity frame, failures) of one image's `ImagePrediction` and its `scene.glb`."""
    from pixarmesh.data.augment import SceneTransform
    from pixarmesh.infer.export import read_glb_nodes

    n = pred.normalization
    st = SceneTransform(np.asarray(n["centre"], np.float64), float(n["scale"]), float(n["yaw"]))
    glb = infer_dir / "scene.glb"
    nodes = read_glb_nodes(glb) if any(o.status == "ok" for o in pred.objects) else {}
    objects, failed = [], []
    for o in sorted(pred.objects, key=lambda o: o.index):
        name = f"{o.index:03d}_{o.class_name}"
        if o.status != "ok" or name not in nodes:
            failed.append({"mask_index": int(o.index), "class_id": int(o.class_id),
                           "error": o.error or f"no node {name} in {glb}"})
            continue
        v, f = nodes[name]
        corners = None if o.corners is None else st.inverse_points(np.asarray(o.corners, np.float64))  # metres
        score = float(scores[o.index]) if 0 <= o.index < len(scores) else float("nan")
        objects.append(ReconstructedObject(v, f, int(o.class_id), score, int(o.index), corners))
    return objects, failed


def reconstruct(image_path, checkpoint, out, depth_model=None, detector=None, segmenter=None, intrinsics=None,
                device: str | None = None, settings: PerceptionSettings | None = None, models=None,
                temperature: float = 0.0, seed: int = 0, max_new_tokens: int | None = None,
                grow_boxes: float | None = None, overwrite: bool = False) -> dict:
    """Reconstruct one photo into `out` (module docstring); returns the objects.json content.

    `grow_boxes`: the `infer --grow-boxes` quantile (None: the decoded boxes, as in the paper).
    `overwrite`: write into a non-empty folder `reconstruct` did not write, replacing only its own entries.
    """
    from pixarmesh.infer.commands import infer
    from pixarmesh.infer.loading import find_run_config
    from pixarmesh.infer.prediction import read_prediction
    from pixarmesh.infer.scene import check_grow_boxes

    image_path, out = Path(image_path), Path(out)
    find_run_config(checkpoint)  # FileNotFoundError now, not after perception
    check_output_dir(out, RECONSTRUCT_OWNER, overwrite)
    check_grow_boxes(grow_boxes)
    image = read_image(image_path)
    own_models = models is None
    if own_models:
        models = load_perception_models(depth_model, detector, segmenter, device)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        p = perceive_image(image, models, intrinsics, image_path.stem, settings)
    notes = [f"{w.category.__name__}: {w.message}" for w in caught]
    if own_models:
        _release(models)
    extra = {"source": str(image_path), "checkpoint": str(checkpoint), "grow_boxes": grow_boxes, "warnings": notes}
    if len(p.instances) == 0:  # nothing detected: no scene to infer
        extra["warnings"].append(f"{image_path}: no furniture instance detected ({p.instances.counts})")
        return export_reconstruction(out, p, [], [], extra={**extra, "coverage": None, "inference": None},
                                     overwrite=overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{out.name}.work.", dir=out.parent))
    try:
        write_packed(work / "input", [p], sources=[str(image_path)])
        summary = infer(str(checkpoint), str(work / "input"), str(work / "infer"), split="test", depth="pred",
                        masks="pred", layout="pred", temperature=temperature, seed=seed,
                        max_new_tokens=max_new_tokens, device=device, grow_boxes=grow_boxes)
        if summary["images"].get("failed"):
            raise RuntimeError(f"{image_path}: scene inference failed ({summary['images'].get('failed_reasons')})")
        pred = read_prediction(work / "infer" / p.uid)
        objects, failed = placed_objects(pred, work / "infer" / p.uid, p.instances.scores)
        doc = export_reconstruction(out, p, objects, failed,
                                    extra={**extra, "coverage": summary.get("coverage"), "inference": "inference/"},
                                    inference=work, overwrite=overwrite)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return doc


def _release(models) -> None:
    """Drop the perception models (and the GPU memory they held) before the scene model loads."""
    import torch

    on_cuda = any(str(getattr(m, "device", "")).startswith("cuda") for m in (models.depth, models.detector, models.segmenter))
    models.depth = models.detector = models.segmenter = None
    if on_cuda:
        torch.cuda.empty_cache()
