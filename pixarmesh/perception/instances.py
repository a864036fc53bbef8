"""Instance masks with Grounded-SAM: GroundingDINO boxes for the ten furniture classes, then SAM masks.

1. GroundingDINO (`GroundingDinoForObjectDetection`) is prompted with "cabinet. bed. chair. ... bookshelf."
   Each query q has per-token probabilities sigmoid(logits) (T,) and a box (cx, cy, w, h) in [0, 1].
   A class's probability is the maximum over the tokens of its name; the query's class is the most
   probable class and its score that probability. A query is kept when its score exceeds the box
   threshold (0.3) and its class's probability the text threshold (0.25). (GroundingDINO's own rule
   takes the maximum over every text token, separators included; here a box must match a furniture
   word to count.)
2. Class-agnostic NMS at IoU 0.8, then per-class NMS at IoU 0.6 (`nms.grounded_nms`).
3. SAM (`SamModel`) is prompted with each kept box (multimask output) and the mask with the highest
   predicted IoU is kept (`select_masks`); masks under 1,000 pixels are dropped (`drop_small`).

Instances come out ordered by decreasing detection score.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pixarmesh.data.schema import CLASS_NAMES
from pixarmesh.perception.nms import grounded_nms

__all__ = ["InstanceSettings", "Detections", "Instances", "PROMPT_CLASSES", "build_prompt", "token_classes",
           "detections_from_logits", "select_masks", "drop_small", "detect", "segment", "segment_instances",
           "mask_box"]

PROMPT_CLASSES = tuple(range(1, 11))  # the ten furniture classes (11 "other" is not prompted)


@dataclass(frozen=True)
class InstanceSettings:
    classes: tuple[int, ...] = PROMPT_CLASSES
    box_threshold: float = 0.3
    text_threshold: float = 0.25
    agnostic_iou: float = 0.8
    class_iou: float = 0.6
    min_pixels: int = 1000


@dataclass
class Detections:
    boxes: np.ndarray  # (N, 4) float64 [x0, y0, x1, y1] pixels (continuous corners)
    scores: np.ndarray  # (N,) float64
    class_ids: np.ndarray  # (N,) int64

    def __len__(self) -> int:
        return len(self.scores)

    def take(self, idx) -> Detections:
        return Detections(self.boxes[idx], self.scores[idx], self.class_ids[idx])


@dataclass
class Instances:
    masks: np.ndarray  # (K, H, W) bool
    class_ids: np.ndarray  # (K,) int64
    scores: np.ndarray  # (K,) float64 detection score
    mask_scores: np.ndarray  # (K,) float64 SAM's predicted IoU of the kept mask
    boxes: np.ndarray  # (K, 4) float64 detection boxes
    counts: dict = field(default_factory=dict)  # detections at each stage

    def __len__(self) -> int:
        return len(self.masks)

    @classmethod
    def empty(cls, height: int, width: int, counts: dict | None = None) -> Instances:
        return cls(np.zeros((0, height, width), bool), np.zeros(0, np.int64), np.zeros(0), np.zeros(0),
                   np.zeros((0, 4)), dict(counts or {}))


def mask_box(mask: np.ndarray) -> list[int]:
    """Inclusive pixel box [x0, y0, x1, y1] (x = column, y = row) of a non-empty (H, W) mask."""
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        raise ValueError("mask_box: empty mask")
    return [int(cols.min()), int(rows.min()), int(cols.max()), int(rows.max())]


def build_prompt(classes=PROMPT_CLASSES) -> tuple[str, dict[int, tuple[int, int]]]:
    """("cabinet. bed. ...", {class_id: (start, end) character span of its name})."""
    parts, spans, pos = [], {}, 0
    for cid in classes:
        name = CLASS_NAMES[int(cid)]
        spans[int(cid)] = (pos, pos + len(name))
        parts.append(f"{name}.")
        pos += len(name) + 2  # name, ".", " "
    return " ".join(parts), spans


def token_classes(offsets, spans: dict[int, tuple[int, int]], length: int | None = None) -> np.ndarray:
    """(T,) int64 class id of each token (0: separator / special / padding) from tokenizer offsets (T, 2)."""
    offsets = np.asarray(offsets, np.int64).reshape(-1, 2)
    out = np.zeros(len(offsets) if length is None else length, np.int64)
    for t, (a, b) in enumerate(offsets[: len(out)]):
        if b <= a:
            continue  # special tokens have empty offsets
        for cid, (s, e) in spans.items():
            if a < e and b > s:
                out[t] = cid
    return out


def detections_from_logits(logits: np.ndarray, boxes_cxcywh: np.ndarray, token_class: np.ndarray,
                           height: int, width: int, settings: InstanceSettings = InstanceSettings()) -> Detections:
    """Thresholded detections (module docstring, step 1) from one image's logits (Q, T) and boxes (Q, 4)."""
    logits = np.asarray(logits, np.float64)
    q, t = logits.shape
    tc = np.zeros(t, np.int64)
    tc[: min(t, len(token_class))] = np.asarray(token_class, np.int64)[:t]
    with np.errstate(over="ignore"):
        probs = 1.0 / (1.0 + np.exp(-logits))  # (Q, T); -inf (no token) -> 0
    classes = np.asarray(settings.classes, np.int64)
    class_prob = np.zeros((q, len(classes)))  # (Q, C)
    for j, cid in enumerate(classes):
        cols = np.flatnonzero(tc == cid)
        if len(cols):
            class_prob[:, j] = probs[:, cols].max(axis=1)
    best = class_prob.argmax(axis=1) if len(classes) else np.zeros(q, np.int64)  # (Q,)
    score = class_prob[np.arange(q), best] if len(classes) else np.zeros(q)
    keep = (score > settings.box_threshold) & (score > settings.text_threshold)
    b = np.asarray(boxes_cxcywh, np.float64).reshape(q, 4)
    xyxy = np.stack([b[:, 0] - b[:, 2] / 2, b[:, 1] - b[:, 3] / 2, b[:, 0] + b[:, 2] / 2, b[:, 1] + b[:, 3] / 2], 1)
    xyxy = np.clip(xyxy * np.array([width, height, width, height]), 0, [width, height, width, height])
    return Detections(xyxy[keep], score[keep], classes[best[keep]] if len(classes) else np.zeros(0, np.int64))


def select_masks(masks: np.ndarray, iou_scores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(masks (N, H, W) bool, scores (N,)): per prompt, the candidate (N, M, H, W) with the highest predicted IoU (N, M)."""
    masks = np.asarray(masks, bool)
    iou_scores = np.asarray(iou_scores, np.float64)
    if masks.ndim != 4 or iou_scores.shape != masks.shape[:2]:
        raise ValueError(f"select_masks: masks {masks.shape} and scores {iou_scores.shape} do not match (N, M, H, W)/(N, M)")
    best = iou_scores.argmax(axis=1) if masks.shape[1] else np.zeros(len(masks), np.int64)  # first on ties
    n = np.arange(len(masks))
    return masks[n, best], iou_scores[n, best]


def drop_small(masks: np.ndarray, min_pixels: int) -> np.ndarray:
    """(K,) int64 indices of the masks (N, H, W) with at least `min_pixels` pixels."""
    return np.flatnonzero(np.asarray(masks, bool).reshape(len(masks), -1).sum(axis=1) >= min_pixels).astype(np.int64)


def detect(image: np.ndarray, detector, settings: InstanceSettings = InstanceSettings()) -> Detections:
    """GroundingDINO detections after the thresholds and both NMS passes (`detector`: `models.LoadedModel`)."""
    import torch

    h, w = image.shape[:2]
    text, spans = build_prompt(settings.classes)
    proc = detector.processor
    enc = proc.tokenizer(text, return_offsets_mapping=True)
    inputs = proc(images=image, text=text, return_tensors="pt")
    inputs = {k: v.to(detector.device) for k, v in inputs.items()}
    with torch.inference_mode():
        out = detector.model(**inputs)
    logits = out.logits[0].float().cpu().numpy()  # (Q, max_text_len)
    boxes = out.pred_boxes[0].float().cpu().numpy()  # (Q, 4) cx, cy, w, h in [0, 1]
    dets = detections_from_logits(logits, boxes, token_classes(enc["offset_mapping"], spans), h, w, settings)
    return dets.take(grounded_nms(dets.boxes, dets.scores, dets.class_ids, settings.agnostic_iou, settings.class_iou))


def segment(image: np.ndarray, boxes: np.ndarray, segmenter) -> tuple[np.ndarray, np.ndarray]:
    """SAM masks for boxes (N, 4): (candidates (N, M, H, W) bool, predicted IoUs (N, M))."""
    import torch

    h, w = image.shape[:2]
    proc = segmenter.processor
    inputs = proc(images=image, input_boxes=[np.asarray(boxes, np.float64).tolist()], return_tensors="pt")
    with torch.inference_mode():
        out = segmenter.model(pixel_values=inputs["pixel_values"].to(segmenter.device),
                              input_boxes=inputs["input_boxes"].to(segmenter.device), multimask_output=True)
    masks = proc.image_processor.post_process_masks(out.pred_masks.float().cpu(), inputs["original_sizes"],
                                                    inputs["reshaped_input_sizes"])[0]  # (N, M, H, W)
    masks = masks.numpy().astype(bool)
    if masks.shape[-2:] != (h, w):
        raise ValueError(f"SAM masks have size {masks.shape[-2:]}, expected {(h, w)}")
    return masks, out.iou_scores[0].float().cpu().numpy()


def segment_instances(image: np.ndarray, detector, segmenter, settings: InstanceSettings = InstanceSettings()) -> Instances:
    """Grounded-SAM instances of an (H, W, 3) uint8 RGB image (the module docstring's three steps)."""
    h, w = image.shape[:2]
    dets = detect(image, detector, settings)
    counts = {"detections": len(dets)}
    if len(dets) == 0:
        return Instances.empty(h, w, {**counts, "masks": 0})
    candidates, ious = segment(image, dets.boxes, segmenter)
    masks, mask_scores = select_masks(candidates, ious)
    keep = drop_small(masks, settings.min_pixels)
    counts.update(small_masks=len(masks) - len(keep), masks=len(keep))
    order = keep[np.argsort(-dets.scores[keep], kind="stable")]
    return Instances(masks[order], dets.class_ids[order], dets.scores[order], mask_scores[order], dets.boxes[order], counts)
