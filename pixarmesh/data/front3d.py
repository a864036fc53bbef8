"""Reader for the packed 3D-FRONT schema (and the toy world, which writes the same schema).

`PackedReader(root)` opens `root/packed` (a `save_to_disk` DatasetDict, or parquet files: shards
`[data/]<split>-00000-of-00001[-<hash>].parquet` as the Hub writes them, `<split>/*.parquet`, or
`<split>[-*].parquet`) or such a folder directly, and gives per split:

- `record(split, i)` -> `ImageRecord` with decoded arrays (depth in metres, panoptic class and
  instance maps, the camera, the objects; GT meshes only with `with_meshes=True`);
- `object_table(split)`: the small per-object columns of every row, read through pyarrow without
  touching the heavy mesh columns;
- `eval_subset(name)`: the image ids of `meta/test_obj.jsonl` / `meta/test_scene.jsonl`;
- `pred_depth(uid, size)` and `pred_masks(uid, size)`: the predicted inputs under `root/pred/`
  (masks (K, H, W) or (K, 1, H, W); a mask's class from an integer `class_id`, else a class name in
  `class_id` or `label`, Grounded-SAM's score suffix "chair(0.89)" allowed).

Every problem with a file raises `DataError` naming the file and what is wrong.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pixarmesh.data.schema import (
    ANNOTATIONS_FILE,
    CLASS_IDS,
    MASKS_FILE,
    MAX_INST_ID,
    decode_depth,
    decode_panoptic,
    decode_pred_depth,
    is_object_class,
)
from pixarmesh.errors import UserError

__all__ = ["PackedReader", "ImageRecord", "ObjectRecord", "DataError", "PredMasks", "read_ply", "read_subset_file",
           "load_mask_stack", "annotation_class"]

SMALL_OBJECT_FIELDS = ("bounds", "transforms", "model_ids", "inst_ids")


class DataError(UserError, ValueError):
    """A data file is missing or malformed; the message names the file and the problem."""


@dataclass
class ObjectRecord:
    inst_id: int
    model_id: str
    bounds: np.ndarray  # (2, 3) local AABB
    transform: np.ndarray  # (4, 4) local -> world
    vertices: np.ndarray | None = None  # (V, 3) local, only with_meshes
    faces: np.ndarray | None = None  # (F, 3)


@dataclass
class ImageRecord:
    uid: str
    scene_id: str
    image: np.ndarray  # (H, W, 3) uint8
    depth_raw: np.ndarray  # (H, W) uint8 packed
    depth: np.ndarray  # (H, W) float32 metres, NaN invalid
    K: np.ndarray  # (3, 3)
    wrd2cam_rect: np.ndarray  # (4, 4)
    rect_inv: np.ndarray  # (3, 3)
    classes: np.ndarray  # (H, W) int64 panoptic class (0 = none)
    instances: np.ndarray  # (H, W) int64 panoptic instance
    objects: list[ObjectRecord] = field(default_factory=list)

    def object_mask(self, inst_id: int) -> np.ndarray:
        """(H, W) bool pixels of furniture instance `inst_id` (class 1..11)."""
        return (self.instances == inst_id) & (self.classes >= 1) & (self.classes < 12)

    def object_class(self, inst_id: int) -> int:
        """The panoptic class of an instance (the most frequent over its pixels; 0 when not visible)."""
        c = self.classes[self.object_mask(inst_id)]
        return int(np.bincount(c).argmax()) if c.size else 0


@dataclass
class PredMasks:
    masks: np.ndarray  # (K, H, W) bool
    objects: list[dict]  # annotations (index, label, class_id, score, box); class_id an int 1..11, score a float


_SCORE_SUFFIX = re.compile(r"\(\s*(?P<score>[0-9.eE+-]+)\s*\)\s*$")  # Grounded-SAM's "chair(0.89)"


def annotation_class(o: dict, where: str) -> tuple[int, float | None]:
    """(furniture class 1..11, the label's score suffix or None) of a predicted-mask annotation."""
    cid, label, suffix = o.get("class_id"), o.get("label"), None
    if isinstance(cid, str) and cid.strip().isdigit():
        cid = int(cid)
    if isinstance(cid, (int, float)) and not isinstance(cid, bool) and float(cid).is_integer():
        c = int(cid)
    else:
        name = cid if isinstance(cid, str) else label
        if not isinstance(name, str):
            raise DataError(f"{where}: annotation {o.get('index')} has neither a class_id nor a label")
        m = _SCORE_SUFFIX.search(name)
        key = name[:m.start()] if m else name
        if m:
            try:
                suffix = float(m["score"])
            except ValueError:
                suffix = None
        c = CLASS_IDS.get(key.strip().lower(), 0)
        if not c:
            raise DataError(f"{where}: annotation {o.get('index')} has the unknown class label {name!r} "
                            f"(known: {', '.join(CLASS_IDS)})")
    if not is_object_class(c):
        raise DataError(f"{where}: annotation {o.get('index')} has class {c}, not a furniture class (1..11)")
    return c, suffix


def _check_size(have: tuple, want: tuple | None, what: str, where) -> None:
    if want is not None and tuple(have) != tuple(want):
        raise DataError(f"{where}: {what} is {have[0]}x{have[1]} (H x W) but the image is {want[0]}x{want[1]}")


def _array(value, shape: tuple, what: str, where: str) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.shape != shape:
        raise DataError(f"{where}: {what} has shape {a.shape}, expected {shape}")
    if not np.isfinite(a).all():
        raise DataError(f"{where}: {what} contains NaN or infinite values")
    return a


def _check_inst_ids(ids: list[int], where: str) -> None:
    """`DataError` unless the instance ids of an image are distinct and in 0..MAX_INST_ID (panoptic instance = id % 1000).

    0 is allowed: a furniture pixel's panoptic id class * 1000 is instance 0 of that class.
    """
    bad = [i for i in ids if not 0 <= i <= MAX_INST_ID]
    if bad:
        raise DataError(f"{where}: inst_id {bad[0]} outside 0..{MAX_INST_ID} (the panoptic instance is id % 1000)")
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise DataError(f"{where}: inst_id {dup[0]} given to more than one object")


def read_subset_file(path: Path) -> list[dict]:
    """Lines `{"image_id", "width", "height"}` of an evaluation subset file; `DataError` naming the bad line, or the
    file when it lists no image."""
    if not path.is_file():
        raise DataError(f"{path}: evaluation subset file not found")
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            item = json.loads(line)
            out.append({"image_id": str(item["image_id"]), "width": int(item["width"]),
                        "height": int(item["height"])})
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
            raise DataError(f"{path}:{n}: bad subset line ({e})") from e
    if not out:
        raise DataError(f"{path}: lists no image; nothing to score (one line {{\"image_id\", \"width\", \"height\"}} "
                        f"per image)")
    return out


def load_mask_stack(path: Path, size: tuple[int, int] | None = None) -> np.ndarray:
    """(K, H, W) bool masks from the `masks` array of an .npz ((K, 1, H, W) as SAM returns them is squeezed).

    With `size` = the image's (H, W), masks of another size are a `DataError`.
    """
    try:
        with np.load(path) as z:
            masks = np.asarray(z["masks"]).astype(bool)
    except Exception as e:
        raise DataError(f"{path}: cannot read masks ({e})") from e
    if masks.ndim == 4 and masks.shape[1] == 1:
        masks = masks[:, 0]
    if masks.ndim != 3:
        raise DataError(f"{path}: masks must be (K, H, W) or (K, 1, H, W), got shape {masks.shape}")
    _check_size(masks.shape[1:], size, "each mask", path)
    return masks


def read_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, faces (F, 3) int64) of a triangle mesh file, or `DataError`."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: mesh file not found")
    try:
        mesh = trimesh.load(path, process=False, force="mesh")
    except Exception as e:  # trimesh raises many types on bad files
        raise DataError(f"{path}: cannot read mesh ({e})") from e
    v, f = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise DataError(f"{path}: not a non-empty triangle mesh (vertices {v.shape}, faces {f.shape})")
    return v, f


def _decode_image_cell(cell, where: str) -> np.ndarray:
    """An `Image` feature cell ({"bytes", "path"}) or a nested-list array as an array: (H, W, 3) RGB or (H, W)."""
    import cv2

    if isinstance(cell, (list, np.ndarray)):  # stored as an array column instead of an image
        a = np.asarray(cell)
        if a.ndim not in (2, 3) or not np.issubdtype(a.dtype, np.integer) or a.min(initial=0) < 0 or a.max(initial=0) > 255:
            raise DataError(f"{where}: expected an 8-bit (H, W) or (H, W, 3) array, got {a.shape} {a.dtype}")
        return a.astype(np.uint8)
    if isinstance(cell, dict) and cell.get("bytes"):
        a = cv2.imdecode(np.frombuffer(cell["bytes"], np.uint8), cv2.IMREAD_UNCHANGED)
    elif isinstance(cell, dict) and cell.get("path"):
        a = cv2.imread(cell["path"], cv2.IMREAD_UNCHANGED)
    else:
        raise DataError(f"{where}: empty image cell")
    if a is None:
        raise DataError(f"{where}: cannot decode the image")
    if a.ndim == 3:  # OpenCV gives BGR(A)
        a = cv2.cvtColor(a, cv2.COLOR_BGRA2RGB if a.shape[2] == 4 else cv2.COLOR_BGR2RGB) if a.shape[2] >= 3 else a[..., 0]
    return a


_SHARD = re.compile(r"^(?P<split>.+?)-\d+-of-\d+(-[0-9a-f]+)?$")  # the Hub's shards: `<split>-00000-of-00001[-<hash>]`


def _parquet_split(path: Path, root: Path) -> str:
    """The split of a parquet file under `root`.

    In the Hub's `data/` folder (or at the root) a shard name gives it (`train-00000-of-00003[-<hash>]`);
    in any other folder the folder does (`train/part-0.parquet`, `train/data-00000-of-00002.parquet`);
    at the root, the stem up to its first '-' (`train.parquet`, `train-00000.parquet`).
    """
    at_top = path.parent == root or (path.parent.name == "data" and path.parent.parent == root)
    m = _SHARD.match(path.stem)
    if at_top and m:
        return m["split"]
    if path.parent != root:
        return path.parent.name
    return path.stem.split("-")[0]


class PackedReader:
    """The packed dataset under `root` (a dataset root holding `packed/`, or the packed folder itself)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        packed = self.root / "packed"
        if not packed.exists():
            packed = self.root
            self.root = self.root.parent if (self.root.parent / "meta").exists() else self.root
        self.packed_path = packed
        self._splits = self._open(packed)
        self._tables: dict[str, dict] = {}

    @staticmethod
    def _open(path: Path) -> dict:
        import datasets

        datasets.disable_progress_bars()
        if not path.exists():
            raise DataError(f"{path}: packed dataset folder not found")
        if (path / "dataset_dict.json").exists():
            try:
                return dict(datasets.load_from_disk(str(path)))
            except Exception as e:
                raise DataError(f"{path}: cannot load the saved DatasetDict ({e})") from e
        files: dict[str, list[str]] = {}
        for p in sorted(path.rglob("*.parquet")):
            split = _parquet_split(p, path)
            files.setdefault(split, []).append(str(p))
        if not files:
            raise DataError(f"{path}: neither a save_to_disk DatasetDict nor parquet files")
        try:
            return {s: datasets.Dataset.from_parquet(fs) for s, fs in files.items()}
        except Exception as e:
            raise DataError(f"{path}: cannot read parquet files ({e})") from e

    # --- rows -------------------------------------------------------------------------------------
    @property
    def splits(self) -> list[str]:
        return sorted(self._splits)

    def split(self, name: str):
        if name not in self._splits:
            raise DataError(f"{self.packed_path}: no split {name!r} (have {', '.join(self.splits)})")
        return self._splits[name]

    def __len__(self) -> int:
        return sum(len(d) for d in self._splits.values())

    def num_rows(self, split: str) -> int:
        return len(self.split(split))

    def object_table(self, split: str) -> dict:
        """Per row: {"uid": [...], "inst_ids", "model_ids", "bounds", "transforms"} (lists), cached.

        Read field by field and chunk by chunk through pyarrow (zero-copy child arrays), so the heavy
        `vertices` / `faces` lists are never copied or converted.
        """
        import pyarrow as pa

        if split not in self._tables:
            table = self.split(split).data.table
            objects = table.column("objects")
            out = {"uid": table.column("uid").to_pylist()}
            for name in SMALL_OBJECT_FIELDS:
                out[name] = pa.chunked_array([c.field(name) for c in objects.chunks],
                                             type=objects.type.field(name).type).to_pylist()
            self._tables[split] = out
        return self._tables[split]

    def record(self, split: str, index: int, with_meshes: bool = False) -> ImageRecord:
        ds = self.split(split)
        if not 0 <= index < len(ds):
            raise IndexError(f"row {index} out of range for split {split!r} ({len(ds)} rows)")
        where = f"{self.packed_path} [{split}] row {index}"
        row = self._row(ds, index, where)
        try:
            image = row["image"]
            if image.ndim == 2:
                image = np.repeat(image[..., None], 3, axis=2)
            image = np.ascontiguousarray(image[..., :3], dtype=np.uint8)
            depth_raw = row["depth"]
            depth_raw = depth_raw[..., 0] if depth_raw.ndim == 3 else depth_raw
            depth = decode_depth(depth_raw)
            classes, instances = decode_panoptic(row["panoptic_mask"])
        except (ValueError, KeyError) as e:
            raise DataError(f"{where}: {e}") from e
        if depth.shape != image.shape[:2] or classes.shape != image.shape[:2]:
            raise DataError(f"{where}: image {image.shape[:2]}, depth {depth.shape} and panoptic mask "
                            f"{classes.shape} sizes differ")
        table = self.object_table(split)
        objects = [ObjectRecord(int(i), str(m), _array(b, (2, 3), "bounds", where), _array(t, (4, 4), "transform", where))
                   for i, m, b, t in zip(table["inst_ids"][index], table["model_ids"][index],
                                         table["bounds"][index], table["transforms"][index], strict=True)]
        _check_inst_ids([o.inst_id for o in objects], where)
        if with_meshes:
            obj = ds.select_columns(["objects"]).with_format("numpy")[index]["objects"]
            for o, v, f in zip(objects, obj["vertices"], obj["faces"], strict=True):
                o.vertices = np.asarray(np.stack(v) if v.dtype == object else v, np.float64)
                o.faces = np.asarray(np.stack(f) if f.dtype == object else f, np.int64)
        return ImageRecord(
            uid=str(row["uid"]), scene_id=str(row["scene_id"]), image=image, depth_raw=depth_raw, depth=depth,
            K=_array(row["K"], (3, 3), "K", where), wrd2cam_rect=_array(row["wrd2cam_rect"], (4, 4), "wrd2cam_rect", where),
            rect_inv=_array(row["rect_inv"], (3, 3), "rect_inv", where), classes=classes, instances=instances,
            objects=objects)

    @staticmethod
    def _row(ds, index: int, where: str) -> dict:
        """The row without `objects`: images as arrays (RGB / grey), matrices as nested lists.

        Reads the Arrow table directly and decodes PNG bytes with OpenCV (several times faster than
        the `datasets` formatter); a dataset with an indices mapping goes through `datasets`.
        """
        names = ("uid", "scene_id", "K", "wrd2cam_rect", "rect_inv")
        if getattr(ds, "_indices", None) is not None:
            row = ds.select_columns([c for c in ds.column_names if c != "objects"])[index]
            return {**{k: row[k] for k in names},
                    **{k: np.asarray(row[k]) for k in ("image", "depth", "panoptic_mask")}}
        table = ds.data.table.slice(index, 1)
        out = {k: table.column(k)[0].as_py() for k in names}
        for k in ("image", "depth", "panoptic_mask"):
            out[k] = _decode_image_cell(table.column(k)[0].as_py(), f"{where} column {k!r}")
        return out

    def index_of(self, split: str, uid: str) -> int:
        uids = self.object_table(split)["uid"]
        try:
            return uids.index(uid)
        except ValueError:
            raise DataError(f"{self.packed_path} [{split}]: no image {uid!r}") from None

    # --- side files -------------------------------------------------------------------------------
    def subset_path(self, name: str) -> Path:
        """`meta/<name>.jsonl` of the dataset root (e.g. name "test_obj")."""
        return self.root / "meta" / f"{name}.jsonl"

    def subset_uids(self, split: str, name: str) -> list[str]:
        """The image ids of `meta/<name>.jsonl`, every one an image of `split` (else `DataError` naming the file)."""
        wanted = [s["image_id"] for s in self.eval_subset(name)]
        uids = set(self.object_table(split)["uid"])
        missing = [u for u in wanted if u not in uids]
        if missing:
            raise DataError(f"{self.subset_path(name)}: {len(missing)} image(s) not in split {split!r}, "
                            f"e.g. {missing[0]!r}")
        return wanted

    def eval_subset(self, name: str) -> list[dict]:
        """Lines of `meta/<name>.jsonl` (e.g. "test_obj", "test_scene"): {"image_id", "width", "height"}."""
        return read_subset_file(self.subset_path(name))

    def pred_depth(self, uid: str, size: tuple[int, int] | None = None) -> np.ndarray:
        """(H, W) float32 metres from `pred/depth/{uid}.png` (16-bit, v / 65535 * 20; 0 -> NaN).

        With `size` = the image's (H, W), a depth map of another size is a `DataError`.
        """
        import cv2

        path = self.root / "pred" / "depth" / f"{uid}.png"
        if not path.is_file():
            raise DataError(f"{path}: predicted depth not found")
        v = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if v is None or v.ndim != 2 or v.dtype != np.uint16:
            raise DataError(f"{path}: expected a 16-bit single-channel PNG")
        _check_size(v.shape, size, "the predicted depth", path)
        return decode_pred_depth(v)

    def pred_masks(self, uid: str, size: tuple[int, int] | None = None) -> PredMasks:
        """Predicted masks and their annotations from `pred/masks/{uid}/` (see the module docstring).

        With `size` = the image's (H, W), masks of another size are a `DataError`.
        """
        folder = self.root / "pred" / "masks" / uid
        mpath, apath = folder / MASKS_FILE, folder / ANNOTATIONS_FILE
        for p in (mpath, apath):
            if not p.is_file():
                raise DataError(f"{p}: predicted mask file not found")
        masks = load_mask_stack(mpath, size)
        try:
            ann = json.loads(apath.read_text())
            objects = [dict(o) for o in ann["objects"]]
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
            raise DataError(f"{apath}: bad annotations ({e})") from e
        for o in objects:
            try:
                index = int(o.get("index", -1))
                score = None if o.get("score") is None else float(o["score"])
            except (TypeError, ValueError) as e:
                raise DataError(f"{apath}: bad annotation {o.get('index')!r} ({e})") from e
            if not 0 <= index < len(masks):
                raise DataError(f"{apath}: annotation index {o.get('index')} out of range for {len(masks)} masks")
            o["index"] = index
            o["class_id"], suffix = annotation_class(o, str(apath))
            o["score"] = score if score is not None else suffix if suffix is not None else 1.0
        return PredMasks(masks, objects)
