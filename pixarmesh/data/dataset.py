"""Per-object samples, one per (image, object), for training and inference.

For each object of a packed image (3D-FRONT or toy world) a sample holds, in the normalized
gravity-aligned scene frame (Y up; `augment.SceneTransform`):

- `object_points` (N, 3): the object's 3 x 3-eroded mask ∩ valid depth, back-projected, N = data.object_points,
  with `object_uv` (N, 2) for `grid_sample(align_corners=False)` on the padded image and, with
  data.point_normals, `object_normals` (N, 3) (and `scene_normals` (M, 3)) estimated from the depth map, or
  with data.normal_estimator "knn" by Open3D KNN-30 on the sampled points themselves (the official code);
- `scene_points` (M, 3) / `scene_uv` (M, 2): all valid depth pixels of the image, M = data.scene_points;
- `corners` (8, 3): the canonical mesh's AABB corners mapped canonical -> local (record centre / scale)
  -> world (transforms[i]) -> gravity (wrd2cam_rect) -> normalized;
- `tokens` / `types`: `<bos> pose <sep> mesh <eos>` (stage 1: `<bos> pose <sep>` and the first
  train.stage1_mesh_tokens tokens of `mesh <eos>`), `num_faces` (0 in stage 1);
- `image` (H, W, 3) uint8 RGB (collate makes the float batch) and metadata (uid, inst_id, class_id, model_id, the scene transform).

The scene normalization comes from the observed depth points only. Randomness: per image
`default_rng([seed, epoch, row, 0])` (depth jitter, yaw, bound, shift, scene points, so objects of one
image share one scene) and per sample `default_rng([seed, epoch, index, 1])` (object points): a resumed
run sees the same samples. Objects that cannot make a sample (too few valid points, no processed
mesh, a mesh with no face left at the tokenizer's resolution, a sequence longer than model.max_seq_len, no matching predicted mask, a mirrored local -> world
transform: the box target is a rotation and scale of the canonical box, which cannot reflect) are
dropped when the index is built and counted in `skipped`; so are the objects of an unreadable image.

With `targets=False` (inference) there is one sample per predicted mask (data.masks = "pred", no GT
matching: `inst_id` -1, plus `pred_index` and `score`) or per visible GT object (one with pixels of a
furniture class, the rule evaluation uses; the others are counted as "not visible", their positions
per row in `not_visible`); no processed meshes are needed, `tokens` is just `<bos>` and `corners` are NaN.
`uids` restricts the inference index to those images (only their inputs are read).
"""

from __future__ import annotations

import json
from collections import Counter, OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pixarmesh.data.augment import SceneTransform, jitter_depth, transform_from_extent
from pixarmesh.data.front3d import DataError, ImageRecord, PackedReader, read_ply
from pixarmesh.data.sampling import depth_normals, draw, erode3x3, knn_normals, normal_scales, smooth_depth
from pixarmesh.data.schema import is_object_class
from pixarmesh.geometry.boxes import aabb_corners, rotation_y, transform_points
from pixarmesh.geometry.camera import gravity_from_camera, pixel_rays, uv_for_grid_sample
from pixarmesh.tokenizers import has_default_settings, tokenizer_from_config
from pixarmesh.tokenizers.sequence import TokenType, build_object_sequence

__all__ = ["ObjectDataset", "ProcessedMesh", "load_processed", "match_pred_masks"]

PRED_MATCH_IOU = 0.5  # a predicted mask stands for the GT instance it overlaps with IoU >= this


@dataclass
class ProcessedMesh:
    vertices: np.ndarray  # (V, 3) canonical frame, in [-0.95, 0.95]
    faces: np.ndarray  # (F, 3)
    centre: np.ndarray  # (3,) local = canonical / scale + centre
    scale: float
    record: dict

    def local_corners(self) -> np.ndarray:
        """(8, 3) corners of the canonical AABB, in the object's local frame (metres)."""
        c = aabb_corners(self.vertices.min(axis=0), self.vertices.max(axis=0))
        return c / self.scale + self.centre


def load_processed(folder: Path, model_id: str) -> ProcessedMesh:
    """The preprocessing output `folder/{model_id}.ply` + `.json`, or `DataError` naming the file."""
    ply, js = folder / f"{model_id}.ply", folder / f"{model_id}.json"
    if not js.is_file():
        raise DataError(f"{js}: processed mesh record not found (outputs are named after the input file's stem; "
                        f"for 3D-FUTURE's <model_id>/raw_model.obj preprocess with --name-from parent)")
    try:
        rec = json.loads(js.read_text())
        centre = np.asarray(rec["centre"], np.float64).reshape(3)
        scale = float(rec["scale"])
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise DataError(f"{js}: bad processed record ({e})") from e
    if not scale > 0:
        raise DataError(f"{js}: scale must be positive, got {scale}")
    v, f = read_ply(ply)
    return ProcessedMesh(v, f, centre, scale, rec)


def match_pred_masks(masks: np.ndarray, gt_masks: dict[int, np.ndarray]) -> dict[int, int]:
    """GT instance -> index of the predicted mask (K, H, W) with the highest IoU >= PRED_MATCH_IOU (one-to-one)."""
    pairs = []
    for inst, g in gt_masks.items():
        inter = (masks & g).sum(axis=(1, 2))
        union = (masks | g).sum(axis=(1, 2))
        iou = inter / np.maximum(union, 1)
        for k in np.flatnonzero(iou >= PRED_MATCH_IOU):
            pairs.append((float(iou[k]), inst, int(k)))
    out, used = {}, set()
    for _, inst, k in sorted(pairs, reverse=True):
        if inst not in out and k not in used:
            out[inst] = k
            used.add(k)
    return out


@dataclass
class _ImageState:
    record: ImageRecord
    transform: SceneTransform
    planes: np.ndarray  # (3, H, W) float32 every pixel's point in the yawed gravity frame, metres (NaN: invalid)
    valid: np.ndarray  # (H, W) bool valid depth
    normals: np.ndarray | None  # (H, W, 3) float32 unit normals in the normalized frame (depth estimator)
    scene_points: np.ndarray  # (M, 3) float32
    scene_uv: np.ndarray  # (M, 2) float32
    pred_masks: dict[int, np.ndarray] | None  # key -> mask (H, W) bool (matched / inference masks); None: GT masks
    scene_normals: np.ndarray | None = None  # (M, 3) float32 normals of the scene points (data.point_normals)

    def points_at(self, flat: np.ndarray) -> np.ndarray:
        """(N, 3) float32 normalized points of the pixels with flat ids `flat` (N,)."""
        q = self.planes.reshape(3, -1)[:, flat].T  # (N, 3) metres
        return ((q - self.transform.centre.astype(np.float32)) * np.float32(self.transform.scale)).astype(np.float32)

    def object_mask(self, inst_id: int) -> np.ndarray:
        """(H, W) bool mask of an object: GT panoptic, or its matched predicted mask."""
        if self.pred_masks is None:
            return self.record.object_mask(inst_id)
        return self.pred_masks[inst_id]


class ObjectDataset:
    """Map-style dataset of per-object samples of one split (see the module docstring)."""

    def __init__(self, cfg, split: str, train: bool | None = None, stage: int | None = None,
                 seed: int | None = None, tokenizer=None, reader: PackedReader | None = None, cache_images: int = 4,
                 targets: bool = True, uids: list[str] | set[str] | None = None):
        self.cfg = cfg
        self.targets = targets
        self.data = cfg.data
        self.split = split
        self.train = (split == self.data.train_split) if train is None else train
        self.augment = self.train and self.data.augment
        self.stage = cfg.train.stage if stage is None else stage
        self.stage1_mesh_tokens = cfg.train.stage1_mesh_tokens  # the mesh start kept in stage-1 sequences
        self.seed = cfg.train.seed if seed is None else seed
        self.epoch = 0
        self.tok = tokenizer or tokenizer_from_config(cfg.tokenizer)
        # preprocessing records token counts under each tokenizer's default settings (`preprocess.tokens`)
        self._recorded_counts_apply = has_default_settings(self.tok)
        self.reader = reader or PackedReader(self.data.root)
        self.processed_dir = self.reader.root / self.data.processed_dir
        self._meshes: dict[str, ProcessedMesh | None] = {}
        self._mesh_errors: dict[str, str] = {}  # why a model's processed mesh could not be read
        self._tokens: dict[str, np.ndarray] = {}
        self._images: OrderedDict = OrderedDict()
        self._ray_cache: dict = {}
        self._cache_images = cache_images
        self.skipped: Counter = Counter()
        self.not_visible: dict[int, list[int]] = {}  # row -> positions of its GT objects no pixel shows (inference, GT masks)
        self.items: list[tuple[int, int]] = []  # (row, object position in the row | predicted mask index)
        self._build_index() if targets else self._build_inference_index(None if uids is None else set(uids))

    # --- index ------------------------------------------------------------------------------------
    def _mesh(self, model_id: str) -> ProcessedMesh | None:
        if model_id not in self._meshes:
            try:
                self._meshes[model_id] = load_processed(self.processed_dir, model_id)
            except DataError as e:
                self._meshes[model_id] = None
                self._mesh_errors[model_id] = str(e)
        return self._meshes[model_id]

    @property
    def _needs_mesh_tokens(self) -> bool:
        return self.stage == 2 or bool(self.stage1_mesh_tokens)

    def _mesh_token_count(self, model_id: str) -> int:
        """Mesh tokens of a model under this tokenizer: preprocessing's record when it applies, else encoded."""
        n = self._mesh(model_id).record.get("tokens", {}).get(self.tok.name) if self._recorded_counts_apply else None
        return int(n) if n is not None else len(self.mesh_tokens(model_id))

    def _sequence_length(self, model_id: str) -> int:
        if not self._needs_mesh_tokens:
            return self.tok.pose_length + 2
        n = self._mesh_token_count(model_id)
        if self.stage == 1:  # the first stage1_mesh_tokens of `mesh <eos>`
            return self.tok.pose_length + 2 + min(self.stage1_mesh_tokens, int(n) + 1)
        return self.tok.pose_length + 3 + int(n)

    def _build_index(self) -> None:
        table = self.reader.object_table(self.split)
        lengths = []
        for row in range(len(table["uid"])):
            try:
                rec = self.reader.record(self.split, row)
                depth = self.depth_of(rec)
                masks = self._row_masks(rec)
            except DataError:
                self.skipped["bad image"] += len(table["inst_ids"][row])
                continue
            for k, (inst, model) in enumerate(zip(table["inst_ids"][row], table["model_ids"][row], strict=True)):
                if np.linalg.det(rec.objects[k].transform[:3, :3]) < 0:
                    self.skipped["mirrored transform"] += 1
                    continue
                mesh = self._mesh(model)
                if mesh is None:
                    self.skipped["no processed mesh"] += 1
                    continue
                if inst not in masks:
                    self.skipped["no matching predicted mask"] += 1
                    continue
                if int((erode3x3(masks[inst]) & np.isfinite(depth) & (depth > 0)).sum()) < self.data.min_object_points:
                    self.skipped["too few valid points"] += 1
                    continue
                if self._needs_mesh_tokens and self._mesh_token_count(model) == 0:
                    # no face survives quantization: a target the grammar-constrained decoder cannot produce
                    self.skipped["empty mesh at this resolution"] += 1
                    continue
                n = self._sequence_length(model)
                if n > self.cfg.model.max_seq_len:
                    self.skipped["sequence too long"] += 1
                    continue
                self.items.append((row, k))
                lengths.append(n)
        self._lengths = np.asarray(lengths, np.int64)

    def _build_inference_index(self, uids: set[str] | None) -> None:
        """Without targets: one sample per predicted mask (data.masks = "pred") or per GT object, no meshes needed.

        `uids`: only these images are read and indexed (the run's subset; None: every image of the split).
        An image whose inputs cannot be read is counted by reason: "<file kind> missing" for a file an
        evaluation-data folder lacks (e.g. "aligned depth missing"), else "bad image".
        """
        table = self.reader.object_table(self.split)
        for row, uid in enumerate(table["uid"]):
            if uids is not None and uid not in uids:
                continue
            try:
                rec = self.reader.record(self.split, row)
                depth = self.depth_of(rec)
                masks = self.inference_masks(rec)
            except DataError as e:
                what = getattr(e, "what", None)  # eval_data.MissingFileError names the kind of file
                self.skipped[f"{what} missing" if what else "bad image"] += 1
                continue
            if self.data.masks == "gt" and len(masks) < len(rec.objects):
                self.not_visible[row] = [k for k in range(len(rec.objects)) if k not in masks]
                self.skipped["not visible"] += len(self.not_visible[row])
            valid = np.isfinite(depth) & (depth > 0)
            for k, m in masks.items():
                if int((erode3x3(m) & valid).sum()) < self.data.min_object_points:
                    self.skipped["too few valid points"] += 1
                    continue
                self.items.append((row, k))
        self._lengths = np.ones(len(self.items), np.int64)  # just <bos>

    def inference_masks(self, rec: ImageRecord) -> dict[int, np.ndarray]:
        """Object key -> mask without GT matching: predicted mask index, or the position of a visible GT object.

        A GT object is visible when its pixels have a furniture class (`is_object_class(rec.object_class(..))`,
        the rule evaluation scores by): objects listed but not in view are left out, not failed.
        """
        if self.data.masks == "pred":
            pm = self.reader.pred_masks(rec.uid, rec.image.shape[:2])
            return {o["index"]: pm.masks[o["index"]] for o in pm.objects}
        return {k: rec.object_mask(o.inst_id) for k, o in enumerate(rec.objects)
                if is_object_class(rec.object_class(o.inst_id))}

    def _annotation(self, rec: ImageRecord, k: int) -> dict:
        """The annotation of predicted mask `k` of the image (class_id, score, ...)."""
        return next(o for o in self.reader.pred_masks(rec.uid).objects if o["index"] == k)

    def inference_class(self, rec: ImageRecord, k: int) -> int:
        """The class of inference object key `k`: its predicted mask's annotation, or the GT object's panoptic class."""
        if self.data.masks == "pred":
            return self._annotation(rec, k)["class_id"]
        return rec.object_class(rec.objects[k].inst_id)

    def _row_masks(self, rec: ImageRecord) -> dict[int, np.ndarray]:
        """inst_id -> object mask (H, W) bool of an image: GT, or the matched predicted masks."""
        gt = {o.inst_id: rec.object_mask(o.inst_id) for o in rec.objects}
        if self.data.masks == "gt":
            return gt
        pm = self.reader.pred_masks(rec.uid, rec.image.shape[:2])
        match = match_pred_masks(pm.masks, gt)
        return {inst: pm.masks[k] for inst, k in match.items()}

    def depth_of(self, rec: ImageRecord) -> np.ndarray:
        """(H, W) float32 metres, NaN invalid: the record's GT depth or its predicted depth (data.depth)."""
        return rec.depth if self.data.depth == "gt" else self.reader.pred_depth(rec.uid, rec.image.shape[:2])

    def __getstate__(self) -> dict:
        """Pickled for data-loader workers without the per-image caches (megabytes each)."""
        state = self.__dict__.copy()
        state["_images"] = OrderedDict()
        state["_ray_cache"] = {}
        return state

    # --- sizes ------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.items)

    def lengths(self) -> np.ndarray:
        """(len,) int64 token-sequence length of each sample (for length bucketing)."""
        return self._lengths

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)
        self._images.clear()

    # --- per image --------------------------------------------------------------------------------
    def _uv(self, pixels: np.ndarray, h: int, w: int) -> np.ndarray:
        """uv of `pixels` on the padded image the model sees (`model.image_pad`); at inference with
        `model.uv_frame: official_inference`, the released EdgeRunner's unpadded-image uv instead."""
        m = self.cfg.model
        frame = "unpadded" if not self.targets and m.uv_frame == "official_inference" else m.image_pad
        return uv_for_grid_sample(pixels, h, w, frame=frame)

    def _rays(self, K: np.ndarray, h: int, w: int) -> np.ndarray:
        """(3, H, W) float32 camera rays K^-1 [c, r, 1] of every pixel, as planes (cached per K and size)."""
        key = (K.tobytes(), h, w)
        if key not in self._ray_cache:
            rows, cols = np.divmod(np.arange(h * w), w)
            rays = pixel_rays(K, rows, cols).astype(np.float32)  # (H*W, 3)
            self._ray_cache = {key: np.ascontiguousarray(rays.T).reshape(3, h, w)}
        return self._ray_cache[key]

    def _image_state(self, row: int) -> _ImageState:
        key = (row, self.epoch)
        if key in self._images:
            self._images.move_to_end(key)
            return self._images[key]
        rng = np.random.default_rng([self.seed, self.epoch, row, 0])
        rec = self.reader.record(self.split, row)
        depth = np.array(self.depth_of(rec), np.float32)
        observed = depth  # normals come from the depth before jitter (jitter moves points, not surfaces)
        if self.augment and self.data.depth_jitter > 0:
            depth = jitter_depth(depth, self.data.depth_jitter, rng)
        h, w = depth.shape
        valid = np.isfinite(depth) & (depth > 0)
        depth[~valid] = np.nan
        flat = np.flatnonzero(valid)  # (P,) valid pixel ids
        if len(flat) == 0:
            raise DataError(f"{self.reader.packed_path} [{self.split}] {rec.uid}: no valid depth pixels")
        if self.augment:
            yaw = float(np.deg2rad(rng.uniform(-self.data.yaw_degrees, self.data.yaw_degrees)))
            bound = rng.uniform(*self.data.train_bound)
            shift = rng.uniform(-self.data.shift, self.data.shift, 3)
        else:
            yaw, bound, shift = 0.0, self.data.test_bound, None
        g = gravity_from_camera(rec.wrd2cam_rect, rec.rect_inv)  # (4, 4) OpenCV camera -> gravity
        r = rotation_y(yaw)
        a = (r @ g[:3, :3]).astype(np.float32)  # camera -> yawed gravity
        b = (r @ g[:3, 3]).astype(np.float32)
        rays = self._rays(rec.K, h, w)  # (3, H, W)
        # per output axis: q_i = d * (a_i . ray) + b_i on (H, W) planes (contiguous, no (N, 3) temporaries)
        planes = np.empty((3, h, w), np.float32)
        for i in range(3):
            np.multiply(a[i, 0] * rays[0] + a[i, 1] * rays[1] + a[i, 2] * rays[2], depth, out=planes[i])
            planes[i] += b[i]
        lo = np.array([np.fmin.reduce(planes[i], axis=None) for i in range(3)])  # NaN (invalid) ignored
        hi = np.array([np.fmax.reduce(planes[i], axis=None) for i in range(3)])
        st = transform_from_extent(lo, hi, bound, yaw, shift)
        normals = None
        if self.data.point_normals and self.data.normal_estimator == "depth":
            size, span = normal_scales(w)
            p_cv = (rays * smooth_depth(observed, size)).transpose(1, 2, 0)  # (H, W, 3) camera frame
            normals = (depth_normals(p_cv, span).reshape(-1, 3) @ a.T).astype(np.float32).reshape(h, w, 3)
        pick = flat[draw(len(flat), self.data.scene_points, rng)]
        pix = np.stack(np.divmod(pick, w), axis=1)  # (M, 2) (row, col)
        pred = None
        if not self.targets:
            pred = self.inference_masks(rec)
        elif self.data.masks == "pred":
            pred = self._row_masks(rec)
        state = _ImageState(rec, st, planes, valid, normals, None, self._uv(pix, h, w), pred)
        state.scene_points = state.points_at(pick)
        if normals is not None:
            state.scene_normals = normals.reshape(-1, 3)[pick]
        elif self.data.point_normals:  # "knn": from the sampled scene points themselves, as the official code
            state.scene_normals = knn_normals(state.scene_points)
        self._images[key] = state
        while len(self._images) > self._cache_images:
            self._images.popitem(last=False)
        return state

    # --- per object -------------------------------------------------------------------------------
    def mesh_tokens(self, model_id: str) -> np.ndarray:
        """(M,) int64 tokens of a model's processed canonical mesh (encoded once, then cached); DataError without one."""
        if model_id not in self._tokens:
            mesh = self._mesh(model_id)
            if mesh is None:
                raise DataError(f"{self.processed_dir}: no readable processed mesh for model {model_id!r}: "
                                f"{self._mesh_errors[model_id]}")
            self._tokens[model_id] = self.tok.encode(mesh.vertices, mesh.faces)
        return self._tokens[model_id]

    def corners(self, state: _ImageState, k: int) -> np.ndarray:
        """(8, 3) pose target of object k of the image: canonical AABB -> local -> world -> gravity -> normalized."""
        rec = state.record
        ob = rec.objects[k]
        local = self._mesh(ob.model_id).local_corners()
        grav = transform_points(rec.wrd2cam_rect @ ob.transform, local)
        return state.transform.points(grav)

    def _targets(self, state: _ImageState, k: int) -> dict:
        rec = state.record
        ob = rec.objects[k]
        corners = self.corners(state, k)
        if self.stage == 1:
            head = self.stage1_mesh_tokens
            mesh = self.mesh_tokens(ob.model_id) if head else None
            tokens, types = build_object_sequence(self.tok, corners, mesh, max_mesh_tokens=head if head else None)
            num_faces = 0
        else:
            tokens, types = build_object_sequence(self.tok, corners, self.mesh_tokens(ob.model_id))
            num_faces = len(self._mesh(ob.model_id).faces)
        return {"inst_id": ob.inst_id, "class_id": rec.object_class(ob.inst_id), "model_id": ob.model_id,
                "corners": corners.astype(np.float32), "tokens": tokens, "types": types, "num_faces": num_faces}

    def _no_targets(self, rec: ImageRecord, k: int) -> dict:
        """Inference: the prompt is just <bos>; corners are unknown (NaN). k is a predicted mask or GT object."""
        out = {"corners": np.full((8, 3), np.nan, np.float32), "num_faces": 0,
               "tokens": np.array([self.tok.bos_id], np.int64), "types": np.array([TokenType.BOS], np.int8)}
        if self.data.masks == "pred":
            ann = self._annotation(rec, k)
            return {**out, "inst_id": -1, "class_id": ann["class_id"], "model_id": "", "pred_index": k,
                    "score": ann["score"]}
        ob = rec.objects[k]
        return {**out, "inst_id": ob.inst_id, "class_id": rec.object_class(ob.inst_id), "model_id": ob.model_id}

    def __getitem__(self, index: int) -> dict:
        if not 0 <= index < len(self.items):
            raise IndexError(f"sample {index} out of range ({len(self.items)} samples)")
        row, k = self.items[index]
        state = self._image_state(row)
        rec = state.record
        rng = np.random.default_rng([self.seed, self.epoch, index, 1])
        mask_key = rec.objects[k].inst_id if self.targets else k
        flat = np.flatnonzero(erode3x3(state.object_mask(mask_key)) & state.valid)
        pick = flat[draw(len(flat), self.data.object_points, rng)]
        h, w = state.valid.shape
        uv = self._uv(np.stack(np.divmod(pick, w), axis=1), h, w)
        st = state.transform
        sample = {
            "uid": rec.uid, "image_key": f"{rec.uid}|{self.seed}|{self.epoch}|{int(self.augment)}",
            "image": rec.image,
            "object_points": state.points_at(pick), "object_uv": uv,
            "scene_points": state.scene_points, "scene_uv": state.scene_uv,
            "normalization": {"centre": st.centre.copy(), "scale": st.scale, "yaw": st.yaw},
        }
        if self.targets:
            sample.update(self._targets(state, k))
        else:
            sample.update(self._no_targets(rec, k))
        if self.data.point_normals:  # the scene points carry theirs too: one encoder reads both
            obj = sample["object_points"]
            sample["object_normals"] = state.normals.reshape(-1, 3)[pick] if state.normals is not None else knn_normals(obj)
            sample["scene_normals"] = state.scene_normals
        return sample

