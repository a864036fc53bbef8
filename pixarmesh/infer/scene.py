"""One image -> all its objects: one batched constrained generation call, then box fit to place each mesh.

`ModelPredictor.predict(samples, truths)` collates the image's per-object samples (the data layer's
inference samples), generates every object in ONE `generate_objects` call and places each canonical
mesh in the normalized scene frame: `fit_box_transform` maps the mesh's own AABB corners onto the
decoded pose corners. With a GT layout the pose tokens of every row are forced to the GT corners
(a teacher-forced `<bos> pose <sep>` prefix), so only the mesh is generated; with GT face counts
(an oracle / debugging mode) the decoder gets each object's true face count instead of 0 = unknown.
Generation autocasts by the run's `train.precision` (bf16 on a GPU that supports it for ``auto``).
With `grow_boxes` (a quantile; off by default, as in the paper) each decoded box is grown along its
own axes to hold the object's observed points before the mesh is placed (`grow_box_to_points`):
the visible surface lies inside the object, and an under-trained decoder's boxes come out too small.

A row that fails (token cap hit, unparseable pose, empty or degenerate mesh) becomes a failed
`PlacedObject` with its reason; it never disappears.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from pixarmesh.geometry.boxes import aabb_corners, check_grow_quantile, fit_box_transform, grow_box_to_points

__all__ = ["PlacedObject", "ObjectTruth", "ModelPredictor", "check_grow_boxes", "place_mesh", "placed_from_generated"]


@dataclass
class ObjectTruth:
    """What is known about the GT object a sample stands for (None where unknown / not asked for)."""

    inst_id: int | None  # the GT instance (GT masks: its own; predicted masks: the matched one)
    corners: np.ndarray | None = None  # (8, 3) GT pose corners, normalized frame (GT layout only)
    num_faces: int | None = None  # GT face count (oracle face counts only)


@dataclass
class PlacedObject:
    index: int  # object key in the image: GT object position or predicted mask index
    inst_id: int | None
    class_id: int
    error: str | None  # None: ok
    corners: np.ndarray | None = None  # (8, 3) decoded pose, normalized frame
    transform: np.ndarray | None = None  # (4, 4) canonical mesh -> normalized frame
    vertices: np.ndarray | None = None  # (V, 3) canonical frame
    faces: np.ndarray | None = None  # (F, 3)
    tokens: int = 0

    @property
    def ok(self) -> bool:
        return self.error is None


def place_mesh(vertices: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """(4, 4) canonical -> scene transform: the gravity-aligned fit of the mesh's AABB corners onto `corners` (8, 3)."""
    v = np.asarray(vertices, np.float64)
    return fit_box_transform(aabb_corners(v.min(axis=0), v.max(axis=0)), corners)


def placed_from_generated(gen, index: int, inst_id: int | None, class_id: int) -> PlacedObject:
    """A `GeneratedObject` as a placed (or failed, with the reason) object."""
    out = PlacedObject(index, inst_id, class_id, None, corners=gen.corners, tokens=int(len(gen.tokens)))
    if gen.error is not None:
        out.error = gen.error
    elif gen.corners is None:
        out.error = "unparseable pose"
    elif gen.vertices is None or gen.faces is None or len(gen.faces) == 0:
        out.error = "empty mesh"
    else:
        try:
            out.transform = place_mesh(gen.vertices, gen.corners)
        except ValueError as e:
            out.error = f"box fit failed: {e}"
    if out.error is None:
        out.vertices, out.faces = gen.vertices, gen.faces
    return out


def check_grow_boxes(grow_boxes: float | None, layout: str = "pred") -> None:
    """ValueError unless `grow_boxes` is None or a quantile in [0, 0.5) used with a predicted layout."""
    if grow_boxes is not None and layout == "gt":
        raise ValueError("grow_boxes changes predicted boxes; with a GT layout there are none to grow")
    if grow_boxes is not None:
        check_grow_quantile(grow_boxes)


class ModelPredictor:
    """PixARMesh on one image at a time (all objects in one batched generation call)."""

    name = "pixarmesh"

    def __init__(self, model, tokenizer, sampling, device, checkpoint: str, layout: str = "pred",
                 gt_face_counts: bool = False, grow_boxes: float | None = None, weights_sha256: str | None = None,
                 precision: str = "fp32"):
        from pixarmesh.models.precision import autocast_dtype

        if layout not in ("pred", "gt"):
            raise ValueError(f"layout must be 'pred' or 'gt', got {layout!r}")
        check_grow_boxes(grow_boxes, layout)
        self.grow_boxes = grow_boxes
        self.model, self.tok, self.sampling = model, tokenizer, sampling
        self.device, self.checkpoint = device, checkpoint
        self.layout, self.gt_face_counts = layout, gt_face_counts
        self.needs_corners, self.needs_face_counts = layout == "gt", gt_face_counts
        # `precision`: the run's train.precision; generation autocasts as training did (models.precision)
        self.autocast_dtype = autocast_dtype(precision, device)
        # recorded with each prediction; a resumed run must match them (`runner.check_resumable`)
        sampled = ("temperature", "top_k", "top_p", "max_new_tokens", "seed")
        self.settings = {"weights_sha256": weights_sha256, "gt_face_counts": gt_face_counts,
                         "sampling": {k: getattr(sampling, k) for k in sampled},
                         "precision": "fp32" if self.autocast_dtype is None else "bf16"}

    def predict(self, samples: list[dict], keys: list[int], truths: list[ObjectTruth], context=None) -> list[PlacedObject]:
        """Placed objects for the samples (one per object) of ONE image; `keys` are their object indices."""
        import torch

        from pixarmesh.data.collate import collate_objects
        from pixarmesh.models.generate import generate_objects
        from pixarmesh.models.precision import autocast
        from pixarmesh.tokenizers.sequence import build_object_sequence

        if not samples:
            return []
        results: list[PlacedObject | None] = [None] * len(samples)
        run = list(range(len(samples)))
        if self.layout == "gt":  # rows without a GT box cannot be teacher-forced
            for i, t in enumerate(truths):
                if t.corners is None:
                    results[i] = PlacedObject(keys[i], t.inst_id, int(samples[i]["class_id"]),
                                              "GT layout requested but the mask matches no GT object")
            run = [i for i in run if results[i] is None]
        if run:
            batch = collate_objects([samples[i] for i in run], self.tok.pad_id)
            batch = {k: v.to(self.device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
            prefix = num_faces = None
            if self.layout == "gt":
                rows = [build_object_sequence(self.tok, truths[i].corners)[0] for i in run]  # (P,) each
                prefix = torch.from_numpy(np.stack(rows)).to(self.device)  # (B, P)
            if self.gt_face_counts:
                num_faces = torch.tensor([truths[i].num_faces or 0 for i in run], dtype=torch.long, device=self.device)
            with autocast(self.autocast_dtype, self.device):
                gens = generate_objects(self.model, batch, self.tok, self.sampling, num_faces=num_faces, prefix=prefix)
            for i, gen in zip(run, gens, strict=True):
                if self.grow_boxes is not None and gen.corners is not None:
                    gen = replace(gen, corners=grow_box_to_points(gen.corners, samples[i]["object_points"],
                                                                  self.grow_boxes))
                results[i] = placed_from_generated(gen, keys[i], truths[i].inst_id, int(samples[i]["class_id"]))
        return results
