"""`pixarmesh perceive`: the perception models alone over a folder of photos.

All three models are resolved and loaded first (a missing one fails at once, before any image), then
each image is read, perceived and written in the predicted-input formats (`writer`). A bad image
(unreadable, wrong shape, a model error on it) is counted and skipped. The run ends with
`DIR/summary.json` and `DIR/meta/perceived.jsonl` (one ``{"image_id", "width", "height"}`` line per
written image, the evaluation-subset format of `PackedReader.eval_subset`). Rerunning into the same
folder skips the images already finished (their camera JSON, written last, exists), unless `overwrite`.
"""

from __future__ import annotations

import json
import logging
import time
import warnings
from pathlib import Path

import numpy as np

from pixarmesh.io import atomic_write_text
from pixarmesh.perception.frontend import PerceptionSettings, perceive_image
from pixarmesh.perception.gravity import GravityWarning
from pixarmesh.perception.models import load_perception_models
from pixarmesh.perception.writer import CAMERA_DIR, write_perceived

__all__ = ["IMAGE_SUFFIXES", "list_images", "read_image", "image_uids", "run_perceive"]

log = logging.getLogger(__name__)
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


def list_images(folder: str | Path) -> list[Path]:
    """Image files directly inside `folder` (sorted), or `FileNotFoundError`."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: input folder not found")
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def image_uids(paths: list[Path]) -> list[str]:
    """One uid per image: the file stem, with the suffix appended where two files share a stem."""
    stems = [p.stem for p in paths]
    return [p.stem if stems.count(p.stem) == 1 else f"{p.stem}_{p.suffix.lower().lstrip('.')}" for p in paths]


def read_image(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an image file as it displays (EXIF orientation applied), or `ValueError` naming the file."""
    import cv2

    # IMREAD_COLOR applies a phone photo's EXIF orientation (IMREAD_UNCHANGED would not: the photo would
    # reach the detector sideways); ANYDEPTH keeps 16-bit images 16-bit; an alpha channel is dropped
    img = cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_ANYDEPTH)
    if img is None:
        raise ValueError(f"{path}: not a readable image")
    if img.dtype == np.uint16:
        img = (img // 257).astype(np.uint8)
    if img.dtype != np.uint8:
        raise ValueError(f"{path}: unsupported pixel type {img.dtype}")
    if min(img.shape[:2]) < 2:
        raise ValueError(f"{path}: unsupported image shape {img.shape}")
    return np.ascontiguousarray(img[..., ::-1])  # (H, W, 3) BGR -> RGB (IMREAD_COLOR: always 3 channels)


def _finished(out: Path, uid: str) -> dict | None:
    """The record of an image a previous run finished (its camera JSON is written last), else None."""
    cam = out / "pred" / CAMERA_DIR / f"{uid}.json"
    try:
        js = json.loads(cam.read_text())
        return {"image_id": uid, "width": int(js["width"]), "height": int(js["height"]),
                "objects": int(js["detections"].get("masks", 0))}
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError):
        return None


def run_perceive(input_dir, out, depth_model=None, detector=None, segmenter=None, intrinsics=None,
                 device: str | None = None, settings: PerceptionSettings | None = None,
                 models=None, overwrite: bool = False) -> dict:
    """Perceive every image of `input_dir` into `out` (module docstring); returns the summary dict.

    Images finished by an earlier run into the same `out` are skipped unless `overwrite`.
    """
    start = time.time()
    settings = settings or PerceptionSettings()
    out = Path(out)
    paths = list_images(input_dir)
    if models is None:
        models = load_perception_models(depth_model, detector, segmenter, device)
    done, failures, no_floor, skipped = [], [], 0, 0
    for path, uid in zip(paths, image_uids(paths), strict=True):
        if not overwrite and (prev := _finished(out, uid)) is not None:
            done.append(prev)
            skipped += 1
            continue
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                p = perceive_image(read_image(path), models, intrinsics, uid, settings)
            for w in caught:
                log.warning("%s: %s", path, w.message)
                if issubclass(w.category, GravityWarning):
                    no_floor += 1
            write_perceived(out, p, str(path))
        except Exception as e:  # a bad image is counted, never fatal
            log.warning("%s: skipped (%s: %s)", path, type(e).__name__, e)
            failures.append({"file": str(path), "error": f"{type(e).__name__}: {e}"})
            continue
        h, w = p.depth.shape
        done.append({"image_id": uid, "width": int(w), "height": int(h), "objects": len(p.instances)})
    atomic_write_text(out / "meta" / "perceived.jsonl",
                      "".join(json.dumps({k: d[k] for k in ("image_id", "width", "height")}) + "\n" for d in done))
    summary = {"total": len(paths), "ok": len(done), "failed": len(failures), "skipped": skipped, "no_floor": no_floor,
               "objects": int(sum(d["objects"] for d in done)), "failures": failures,
               "models": {k: getattr(models, k).source for k in ("depth", "detector", "segmenter")},
               "intrinsics": None if intrinsics is None else list(intrinsics),
               "seconds": round(time.time() - start, 3)}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1))
    return summary
