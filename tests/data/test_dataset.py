"""Per-object samples: frames after augmentation, observation-only normalization, jitter, determinism, collate."""

from __future__ import annotations

import copy
import shutil

import numpy as np
import pytest

from pixarmesh.data.augment import fit_scene_transform, jitter_depth
from pixarmesh.data.collate import collate_objects
from pixarmesh.data.dataset import ObjectDataset
from pixarmesh.data.front3d import DataError, PackedReader
from pixarmesh.data.sampling import knn_normals
from pixarmesh.data.schema import DEPTH_STEP
from pixarmesh.geometry.boxes import transform_points
from pixarmesh.geometry.camera import padded_size
from pixarmesh.schema import Config
from pixarmesh.tokenizers.sequence import TokenType, parse_object_sequence

SMALL = {"object_points": 1024, "scene_points": 2048, "min_object_points": 16}


def _cfg(root, stage=1, **data):
    cfg = Config()
    cfg.data.root = str(root)
    for k, v in {**SMALL, **data}.items():
        setattr(cfg.data, k, v)
    cfg.train.stage = stage
    return cfg


def _closest(points, vertices, faces):
    """(distance (N,), unit face normal (N, 3)) of each point's closest point on the mesh."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(np.asarray(vertices, np.float32), np.asarray(faces, np.uint32))
    q = np.asarray(points, np.float32)
    ans = scene.compute_closest_points(q)
    d = np.linalg.norm(ans["points"].numpy() - q, axis=1)
    return d, ans["primitive_normals"].numpy()


def _placed_canonical(ds, index):
    """(vertices (V, 3), faces) of sample `index`'s canonical mesh placed in its normalized scene frame."""
    row, k = ds.items[index]
    state = ds._image_state(row)
    ob = state.record.objects[k]
    mesh = ds._mesh(ob.model_id)
    local = mesh.vertices / mesh.scale + mesh.centre
    grav = transform_points(state.record.wrd2cam_rect @ ob.transform, local)
    return state.transform.points(grav), mesh.faces, state.transform.scale


def _in_box(points, corners, tol):
    """Box coordinates in [0, 1]^3 (up to tol) with corner 2 = (min, min, min) as origin."""
    c = np.asarray(corners, np.float64)
    axes = np.stack([c[3] - c[2], c[1] - c[2], c[6] - c[2]], axis=1)  # columns: x, y, z edges
    a = np.linalg.solve(axes, (np.asarray(points) - c[2]).T).T
    lens = np.linalg.norm(axes, axis=0)
    return ((a >= -tol / lens) & (a <= 1 + tol / lens)).all(axis=1)


def test_augmented_points_lie_on_their_mesh_and_inside_their_box(processed_toy_world):
    cfg = _cfg(processed_toy_world, depth_jitter=0.0, point_normals=True)
    ds = ObjectDataset(cfg, "train")
    assert ds.augment and len(ds) >= 5
    yaws = set()
    for i in range(len(ds)):
        s = ds[i]
        v, f, scale = _placed_canonical(ds, i)
        d, fn = _closest(s["object_points"], v, f)
        assert np.median(d) <= DEPTH_STEP * scale, (i, np.median(d) / scale)
        inside = _in_box(s["object_points"], s["corners"], tol=2 * DEPTH_STEP * scale)
        assert inside.mean() > 0.97, (i, inside.mean())
        # normals turned with the points: they match the mesh's face normals (up to sign) at most points
        dots = np.abs(np.einsum("ij,ij->i", s["object_normals"], fn))
        assert np.median(dots) > 0.9
        np.testing.assert_allclose(np.linalg.norm(s["object_normals"], axis=1), 1, atol=1e-5)
        assert s["scene_normals"].shape == s["scene_points"].shape
        np.testing.assert_allclose(np.linalg.norm(s["scene_normals"], axis=1), 1, atol=1e-5)
        assert np.abs(s["scene_points"]).max() <= 1.0 + 1e-6  # the shift is clipped inside [-1, 1]
        yaws.add(round(s["normalization"]["yaw"], 6))
    assert len(yaws) > 1 and max(abs(y) for y in yaws) <= np.deg2rad(45)


def test_knn_normals_come_from_the_sampled_points(processed_toy_world):
    # data.normal_estimator "knn" (the official code): Open3D KNN-30 on the sampled object points and,
    # separately, on the sampled scene points, not on the depth map (knn_normals itself is checked
    # against planes, spheres and a plane fit in test_sampling.py)
    cfg = _cfg(processed_toy_world, depth_jitter=0.0, point_normals=True, normal_estimator="knn")
    ds = ObjectDataset(cfg, "train")
    for i in range(2):
        s = ds[i]
        np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", s["object_normals"],
                                                    knn_normals(s["object_points"]))), 1, atol=1e-5)
        np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", s["scene_normals"],
                                                    knn_normals(s["scene_points"]))), 1, atol=1e-5)
    assert ds._image_state(ds.items[0][0]).normals is None  # no depth-map normals are computed


def test_normalization_ignores_gt_boxes(processed_toy_world):
    """Moving a GT box changes the pose target but nothing among the sample's inputs."""
    cfg = _cfg(processed_toy_world)
    a = ObjectDataset(cfg, "train")
    reader = PackedReader(processed_toy_world)
    table = reader.object_table("train")
    moved = copy.deepcopy(table["transforms"])
    for row in range(len(moved)):
        for k in range(len(moved[row])):
            moved[row][k][0][3] += 1.5  # translate every object 1.5 m along world x
            moved[row][k][2][3] -= 0.7
    table["transforms"] = moved
    b = ObjectDataset(cfg, "train", reader=reader)
    assert a.items == b.items
    for i in range(len(a)):
        sa, sb = a[i], b[i]
        for key in ("image", "object_points", "object_uv", "scene_points", "scene_uv"):
            np.testing.assert_array_equal(sa[key], sb[key])
        np.testing.assert_array_equal(sa["normalization"]["centre"], sb["normalization"]["centre"])
        assert sa["normalization"]["scale"] == sb["normalization"]["scale"]
        assert not np.allclose(sa["corners"], sb["corners"])


def test_test_time_scene_fits_the_bound_exactly(processed_toy_world):
    ds = ObjectDataset(_cfg(processed_toy_world), "test")
    assert not ds.augment
    s = ds[0]
    st = ds._image_state(ds.items[0][0])
    assert s["normalization"]["yaw"] == 0.0
    pts = st.points_at(np.flatnonzero(st.valid))  # (P, 3) every observed point
    assert np.isnan(st.planes[:, ~st.valid]).all()
    assert np.abs(pts).max() == pytest.approx(0.95, abs=1e-6)  # all observed points span [-b, b] on one axis
    ext = pts.max(0) + pts.min(0)
    np.testing.assert_allclose(ext, 0, atol=1e-5)  # centred on the observations' AABB


def test_centre_padded_uv_points_back_to_the_object_mask(processed_toy_world):
    from pixarmesh.geometry.camera import pad_offset

    cfg = _cfg(processed_toy_world)
    cfg.model.image_pad = "center"
    ds = ObjectDataset(cfg, "train")
    s = ds[0]
    st = ds._image_state(ds.items[0][0])
    h, w = st.valid.shape
    hp, wp = padded_size(h, w)
    top, left = pad_offset(h, w, "center")
    assert (top, left) != (0, 0)  # the toy images do not fill a multiple of 28
    cols = np.rint((s["object_uv"][:, 0] + 1) / 2 * wp - 0.5).astype(int) - left
    rows = np.rint((s["object_uv"][:, 1] + 1) / 2 * hp - 0.5).astype(int) - top
    np.testing.assert_array_equal(st.points_at(rows * w + cols), s["object_points"])
    cfg.model.uv_frame = "official_inference"  # the released inference's uv: training samples keep the padded frame
    again = ObjectDataset(cfg, "train")[0]
    np.testing.assert_array_equal(again["object_uv"], s["object_uv"])
    inf = ObjectDataset(cfg, "test", train=False, targets=False)  # inference: uv on the unpadded image
    x = inf[0]
    st = inf._image_state(inf.items[0][0])
    h, w = st.valid.shape
    cols = np.rint((x["object_uv"][:, 0] + 1) / 2 * w - 0.5).astype(int)
    rows = np.rint((x["object_uv"][:, 1] + 1) / 2 * h - 0.5).astype(int)
    np.testing.assert_array_equal(st.points_at(rows * w + cols), x["object_points"])


def test_object_uv_points_back_to_the_object_mask(processed_toy_world):
    ds = ObjectDataset(_cfg(processed_toy_world), "train")
    s = ds[0]
    st = ds._image_state(ds.items[0][0])
    h, w = st.valid.shape
    hp, wp = padded_size(h, w)
    cols = np.rint((s["object_uv"][:, 0] + 1) / 2 * wp - 0.5).astype(int)
    rows = np.rint((s["object_uv"][:, 1] + 1) / 2 * hp - 0.5).astype(int)
    assert st.object_mask(s["inst_id"])[rows, cols].all() and st.valid[rows, cols].all()
    np.testing.assert_array_equal(st.points_at(rows * w + cols), s["object_points"])


def test_depth_jitter_is_real():
    rng = np.random.default_rng(0)
    d = np.full((200, 300), 3.0, np.float32)
    d[:10] = np.nan
    j = jitter_depth(d, 0.02, rng)
    assert np.isnan(j[:10]).all()
    assert (j[10:] - 3.0).std() == pytest.approx(0.02, rel=0.05)
    assert abs((j[10:] - 3.0).mean()) < 1e-3


def test_depth_jitter_moves_the_sample_points_off_the_mesh(processed_toy_world):
    on = ObjectDataset(_cfg(processed_toy_world, depth_jitter=0.05), "train")
    off = ObjectDataset(_cfg(processed_toy_world, depth_jitter=0.0), "train")
    grow = []
    for ds in (off, on):
        v, f, scale = _placed_canonical(ds, 0)
        d, _ = _closest(ds[0]["object_points"], v, f)
        grow.append(np.mean(d) / scale)  # metres
    assert grow[1] > grow[0] + 0.01


def test_samples_are_deterministic_per_seed_epoch_index(processed_toy_world):
    cfg = _cfg(processed_toy_world)
    a, b = ObjectDataset(cfg, "train"), ObjectDataset(cfg, "train")
    for i in (0, len(a) - 1):
        sa, sb = a[i], b[i]
        np.testing.assert_array_equal(sa["object_points"], sb["object_points"])
        np.testing.assert_array_equal(sa["scene_points"], sb["scene_points"])
        np.testing.assert_array_equal(sa["tokens"], sb["tokens"])
    b[len(b) - 1], b[0]  # access order does not matter
    np.testing.assert_array_equal(a[0]["object_points"], b[0]["object_points"])
    b.set_epoch(1)
    assert not np.array_equal(a[0]["object_points"], b[0]["object_points"])
    c = ObjectDataset(cfg, "train", seed=5)
    assert not np.array_equal(a[0]["scene_points"], c[0]["scene_points"])


def test_stage1_and_stage2_sequences_carry_the_pose(processed_toy_world):
    s1 = ObjectDataset(_cfg(processed_toy_world, stage=1), "val")
    s2 = ObjectDataset(_cfg(processed_toy_world, stage=2), "val")
    tok = s1.tok
    for ds, stage1 in ((s1, True), (s2, False)):
        s = ds[0]
        parsed = parse_object_sequence(tok, s["tokens"], stage1=stage1)
        assert parsed.complete and parsed.error is None
        np.testing.assert_allclose(parsed.corners, s["corners"], atol=2 / tok.resolution)
    assert len(s1[0]["tokens"]) == tok.pose_length + 2 and s1[0]["num_faces"] == 0
    sample = s2[0]
    mesh = s2._mesh(sample["model_id"])
    assert sample["num_faces"] == len(mesh.faces)
    assert len(sample["tokens"]) == s2.lengths()[0]


def test_stage1_mesh_tokens_add_the_start_of_the_stage2_sequence(processed_toy_world):
    k = 5
    cfg1 = _cfg(processed_toy_world, stage=1)
    cfg1.train.stage1_mesh_tokens = k
    s1, s2 = ObjectDataset(cfg1, "val"), ObjectDataset(_cfg(processed_toy_world, stage=2), "val")
    p = s1.tok.pose_length
    assert s1.items == s2.items
    for i in range(len(s1)):
        a, b = s1[i], s2[i]
        np.testing.assert_array_equal(a["tokens"], b["tokens"][: p + 2 + k])  # same augmentation, same pose
        np.testing.assert_array_equal(a["types"][p + 2:], [TokenType.MESH] * k)
        assert a["num_faces"] == 0 and len(a["tokens"]) == s1.lengths()[i]
        assert parse_object_sequence(s1.tok, a["tokens"], stage1=True).complete
    cfg1.train.stage1_mesh_tokens = 10**6  # longer than every mesh: the whole stage-2 sequence, <eos> included
    whole = ObjectDataset(cfg1, "val")
    for i in range(len(whole)):
        np.testing.assert_array_equal(whole[i]["tokens"], s2[i]["tokens"])
        assert whole[i]["types"][-1] == TokenType.EOS and whole.lengths()[i] == s2.lengths()[i]


def test_mesh_tokens_of_a_model_without_a_processed_mesh_name_the_folder(processed_toy_world):
    ds = ObjectDataset(_cfg(processed_toy_world, stage=2), "val")
    s = ds[0]
    np.testing.assert_array_equal(ds.mesh_tokens(s["model_id"]), s["tokens"][ds.tok.pose_length + 2:-1])
    with pytest.raises(DataError, match=r"processed.*no readable processed mesh for model 'no-such-model'"):
        ds.mesh_tokens("no-such-model")


def test_lengths_are_the_real_lengths_at_any_tokenizer_resolution(processed_toy_world):
    """Preprocessing counts tokens at the default resolution (512); a resolution-64 run must not trust them."""
    cfg = _cfg(processed_toy_world, stage=2)
    cfg.tokenizer.resolution = 64
    cfg.model.max_seq_len = 10**6
    ds = ObjectDataset(cfg, "train")
    models = sorted({ds[i]["model_id"] for i in range(len(ds))})
    recorded = [ds._mesh(m).record["tokens"]["edgerunner"] for m in models]
    real = [len(ds.mesh_tokens(m)) for m in models]
    assert recorded != real  # the world has meshes whose count depends on the resolution
    np.testing.assert_array_equal(ds.lengths(), [len(ds[i]["tokens"]) for i in range(len(ds))])


def test_too_few_points_are_skipped_and_counted(processed_toy_world):
    ds = ObjectDataset(_cfg(processed_toy_world, min_object_points=10**7), "train")
    total = sum(len(x) for x in PackedReader(processed_toy_world).object_table("train")["inst_ids"])
    assert len(ds) == 0 and ds.skipped["too few valid points"] == total


def test_predicted_depth_and_masks_switches(processed_toy_world):
    gt = ObjectDataset(_cfg(processed_toy_world), "train")
    pred = ObjectDataset(_cfg(processed_toy_world, depth="pred", masks="pred"), "train")
    assert pred.skipped["no matching predicted mask"] >= 1  # the missed object / merged pair
    assert 0 < len(pred) <= len(gt)
    row, k = pred.items[0]
    sp, sg = pred[0], gt[gt.items.index((row, k))]
    assert not np.array_equal(sp["scene_points"], sg["scene_points"])  # scale/shift-perturbed depth


def test_collate_shares_images_and_pads(processed_toy_world):
    ds = ObjectDataset(_cfg(processed_toy_world, stage=2), "train")
    samples = [ds[i] for i in range(min(len(ds), 5))]
    batch = collate_objects(samples, ds.tok.pad_id)
    uids = [s["uid"] for s in samples]
    assert batch["images"].shape[0] == len(set(uids)) == batch["scene_points"].shape[0] == len(batch["normalization"])
    for i, s in enumerate(samples):
        j = int(batch["image_index"][i])
        np.testing.assert_allclose(batch["images"][j].numpy(), s["image"].transpose(2, 0, 1) / 255.0, atol=1e-7)
        n = len(s["tokens"])
        np.testing.assert_array_equal(batch["tokens"][i, :n].numpy(), s["tokens"])
        assert (batch["tokens"][i, n:] == ds.tok.pad_id).all()
        assert (batch["types"][i, n:] == int(TokenType.PAD)).all()
        assert batch["attention_mask"][i].sum() == n
    assert batch["object_points"].shape == (len(samples), SMALL["object_points"], 3)
    assert batch["tokens"].dtype.is_floating_point is False and str(batch["types"].dtype) == "torch.int8"


def test_scene_transform_round_trip_and_shift_clipping():
    rng = np.random.default_rng(3)
    p = rng.normal(size=(500, 3)) * [2, 1, 3] + [1, 0, 4]
    st = fit_scene_transform(p, 0.8, yaw=0.3, shift=np.array([5.0, -5.0, 0.1]))
    q = st.points(p)
    assert np.abs(q).max() <= 1 + 1e-9 and np.isclose(np.abs(q).max(), 1.0)  # clipped at the [-1, 1] wall
    np.testing.assert_allclose(st.inverse_points(q), p, atol=1e-9)
    np.testing.assert_allclose(transform_points(st.matrix(), p), q, atol=1e-9)


def test_inference_samples_one_per_predicted_mask(processed_toy_world):
    cfg = _cfg(processed_toy_world, depth="pred", masks="pred")
    ds = ObjectDataset(cfg, "test", targets=False)
    reader = PackedReader(processed_toy_world)
    uid = reader.object_table("test")["uid"][0]
    pm = reader.pred_masks(uid)
    assert len(ds) + ds.skipped["too few valid points"] == len(pm.objects)
    s = ds[0]
    ann = pm.objects[s["pred_index"]]
    assert s["inst_id"] == -1 and s["class_id"] == ann["class_id"] and s["score"] == ann["score"]
    assert s["tokens"].tolist() == [ds.tok.bos_id] and np.isnan(s["corners"]).all()
    # the points come from that predicted mask (pixels recovered from uv)
    st = ds._image_state(ds.items[0][0])
    h, w = st.valid.shape
    hp, wp = padded_size(h, w)
    cols = np.rint((s["object_uv"][:, 0] + 1) / 2 * wp - 0.5).astype(int)
    rows = np.rint((s["object_uv"][:, 1] + 1) / 2 * hp - 0.5).astype(int)
    assert pm.masks[s["pred_index"]][rows, cols].all()
    batch = collate_objects([ds[i] for i in range(len(ds))], ds.tok.pad_id)
    assert batch["tokens"].shape == (len(ds), 1) and batch["images"].shape[0] == 1


def test_bad_items_are_counted_not_fatal(processed_toy_world, tmp_path):
    root = tmp_path / "world"
    shutil.copytree(processed_toy_world, root)
    reader = PackedReader(root)
    uid = reader.object_table("train")["uid"][0]
    n_first = len(reader.object_table("train")["inst_ids"][0])
    (root / "pred" / "depth" / f"{uid}.png").unlink()  # one image loses its predicted depth
    model = reader.object_table("train")["model_ids"][1][0]
    (root / "processed" / f"{model}.json").write_text("{not json")  # one processed record is corrupt
    good = ObjectDataset(_cfg(processed_toy_world, depth="pred"), "train")
    ds = ObjectDataset(_cfg(root, depth="pred"), "train")
    assert ds.skipped["bad image"] == n_first
    assert ds.skipped["no processed mesh"] >= 1
    assert 0 < len(ds) < len(good)
    assert all(row != 0 for row, _ in ds.items)


def test_rows_with_bad_inst_ids_are_skipped_and_counted(processed_toy_world):
    good = ObjectDataset(_cfg(processed_toy_world), "train")
    reader = PackedReader(processed_toy_world)
    ids = reader.object_table("train")["inst_ids"]
    ids[0] = [ids[0][0]] * len(ids[0])  # every object of row 0 shares one instance
    ids[1] = [i + 1000 for i in ids[1]]  # row 1 stores panoptic ids, not instances
    ds = ObjectDataset(_cfg(processed_toy_world), "train", reader=reader)
    assert ds.skipped["bad image"] == len(ids[0]) + len(ids[1])
    assert ds.items == [(row, k) for row, k in good.items if row >= 2]
    inference = ObjectDataset(_cfg(processed_toy_world), "train", targets=False, reader=reader)
    assert inference.skipped["bad image"] == 2 and {row for row, _ in inference.items} >= {2}


def test_predicted_inputs_of_another_size_skip_the_image(toy_world, tmp_path):
    import cv2

    root = tmp_path / "root"
    root.mkdir()
    (root / "packed").symlink_to(toy_world / "packed")
    shutil.copytree(toy_world / "pred", root / "pred")
    cfg = _cfg(root, depth="pred", masks="pred")
    good = ObjectDataset(cfg, "train", targets=False)
    uid = good.reader.object_table("train")["uid"][0]
    path = root / "pred" / "depth" / f"{uid}.png"
    cv2.imwrite(str(path), cv2.imread(str(path), cv2.IMREAD_UNCHANGED)[::2, ::2])  # half size
    for targets in (False, True):
        ds = ObjectDataset(cfg, "train", targets=targets)
        assert ds.skipped["bad image"] == (1 if not targets else len(ds.reader.object_table("train")["inst_ids"][0]))
    ds = ObjectDataset(cfg, "train", targets=False)
    assert ds.items == [(row, k) for row, k in good.items if row != 0]


def test_mirrored_objects_are_skipped_and_counted(processed_toy_world):
    good = ObjectDataset(_cfg(processed_toy_world), "train")
    reader = PackedReader(processed_toy_world)
    row, k = good.items[0]
    t = np.asarray(reader.object_table("train")["transforms"][row][k])
    reader.object_table("train")["transforms"][row][k] = (t @ np.diag([-1.0, 1, 1, 1])).tolist()  # det < 0
    ds = ObjectDataset(_cfg(processed_toy_world), "train", reader=reader)
    assert ds.skipped["mirrored transform"] == 1
    assert ds.items == good.items[1:]


def test_pickles_small_and_equal_for_loader_workers(processed_toy_world):
    import pickle

    ds = ObjectDataset(_cfg(processed_toy_world), "train")
    first = ds[0]
    blob = pickle.dumps(ds)
    assert len(blob) < 2_000_000  # the per-image caches stay behind
    again = pickle.loads(blob)[0]
    for key in ("object_points", "scene_points", "tokens", "corners"):
        np.testing.assert_array_equal(first[key], again[key])


def test_objects_whose_mesh_vanishes_at_the_resolution_are_skipped_and_counted(processed_toy_world, tmp_path):
    """An empty `mesh` is a target EdgeRunner's grammar cannot produce (a mesh starts with BOM): not trained on."""
    import shutil

    import trimesh

    cfg = _cfg(processed_toy_world, stage=2)
    cfg.tokenizer.resolution = 64  # not preprocessing's settings: the lengths come from encoding
    good = ObjectDataset(cfg, "train")
    row, k = good.items[0]
    models = PackedReader(processed_toy_world).object_table("train")["model_ids"]
    gone = models[row][k]
    root = tmp_path / "world"  # the same rows; one processed mesh replaced by a triangle inside one 1/32 bin
    root.mkdir()
    for name in ("packed", "meta"):
        (root / name).symlink_to(processed_toy_world / name)
    shutil.copytree(processed_toy_world / cfg.data.processed_dir, root / cfg.data.processed_dir)
    tiny = trimesh.Trimesh([[0.001, 0.001, 0.001], [0.01, 0.001, 0.001], [0.001, 0.01, 0.001]], [[0, 1, 2]], process=False)
    tiny.export(root / cfg.data.processed_dir / f"{gone}.ply")
    cfg.data.root = str(root)
    ds = ObjectDataset(cfg, "train")
    assert len(ds.mesh_tokens(gone)) == 0
    lost = [(r, j) for r, j in good.items if models[r][j] == gone]
    assert ds.skipped["empty mesh at this resolution"] == len(lost) >= 1
    assert ds.items == [it for it in good.items if it not in lost]
    cfg.train.stage = 1  # the pose alone needs no mesh tokens
    assert "empty mesh at this resolution" not in ObjectDataset(cfg, "train").skipped
