"""The training loop: interrupted == uninterrupted, 2-process DDP == 1 process, stage 2 from stage 1."""

from __future__ import annotations

import os
import signal
import socket
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from pixarmesh.config import load_config
from pixarmesh.tokenizers import build_tokenizer
from pixarmesh.train.checkpoint import WeightLoadError, read_weights
from pixarmesh.train.synthetic import SyntheticObjects
from pixarmesh.train.trainer import train

REPO = Path(__file__).resolve().parents[2]
os.environ["PIXARMESH_NO_PROGRESS"] = "1"


def tiny_cfg(run_dir: Path, **train_overrides):
    overrides = [f"train.run_dir={run_dir}", "train.max_steps=6", "train.global_batch_size=4",
                 "train.micro_batch_size=2", "train.warmup_steps=2", "train.lr=1e-3", "train.log_every=1",
                 "train.save_every=100", "train.val_every=0", "data.num_workers=0",
                 "model.encoder_width=32", "model.num_latents=8", "model.n_embd=32", "model.max_seq_len=256",
                 "model.max_faces=16", "tokenizer.resolution=16"]
    overrides += [f"train.{k}={v}" for k, v in train_overrides.items()]
    return load_config(REPO / "configs/toy/tiny.yaml", overrides)


def data_for(cfg, stage=2):
    tok = build_tokenizer("edgerunner", resolution=cfg.tokenizer.resolution)
    return tok, SyntheticObjects(tok, count=24, stage=stage)


def test_interrupted_and_resumed_equals_uninterrupted(tmp_path):
    cfg_a = tiny_cfg(tmp_path / "a")
    tok, data = data_for(cfg_a)
    full = train(cfg_a, data, tokenizer=tok)
    assert full.step == 6 and full.stopped_early is None

    cfg_b = tiny_cfg(tmp_path / "b")

    def preempt_at_3(step, _):
        if step == 3:
            os.kill(os.getpid(), signal.SIGTERM)  # the real signal path: save and exit cleanly

    first = train(cfg_b, data, tokenizer=tok, on_step=preempt_at_3)
    assert (first.step, first.stopped_early) == (3, "SIGTERM")
    assert read_weights(tmp_path / "b").keys() == read_weights(tmp_path / "a").keys()
    second = train(cfg_b, data, tokenizer=tok)
    assert second.step == 6
    wa, wb = read_weights(tmp_path / "a"), read_weights(tmp_path / "b")
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    losses_a = [h["loss"] for h in full.history if "loss" in h]
    losses_b = [h["loss"] for h in first.history + second.history if "loss" in h]
    assert losses_a == losses_b
    assert load_config(tmp_path / "b" / "config.yaml") == cfg_b  # the resolved config, reloadable


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_worker(rank: int, world: int, port: int, run_dir: str, out: str) -> None:
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), PIXARMESH_NO_PROGRESS="1")
    torch.set_num_threads(1)
    cfg = tiny_cfg(Path(run_dir), max_steps=4)
    tok, data = data_for(cfg)
    res = train(cfg, data, tokenizer=tok)
    if rank == 0:
        torch.save([h["loss"] for h in res.history if "loss" in h], out)


@pytest.mark.slow
def test_two_process_ddp_matches_one_process(tmp_path):
    cfg = tiny_cfg(tmp_path / "single", max_steps=4)
    tok, data = data_for(cfg)
    single = train(cfg, data, tokenizer=tok)  # micro 2 x accumulation 2 x world 1
    mp.start_processes(_ddp_worker, args=(2, _free_port(), str(tmp_path / "ddp"), str(tmp_path / "loss.pt")),
                       nprocs=2, join=True, start_method="spawn")  # micro 2 x accumulation 1 x world 2
    w1, w2 = read_weights(tmp_path / "single"), read_weights(tmp_path / "ddp")
    for k in w1:  # reduction order differs; 1e-5 is 1% of one Adam step at lr 1e-3
        torch.testing.assert_close(w2[k], w1[k], rtol=1e-4, atol=1e-5)
    ddp_losses = torch.load(tmp_path / "loss.pt")
    single_losses = [h["loss"] for h in single.history if "loss" in h]
    assert ddp_losses == pytest.approx(single_losses, rel=1e-4)


def test_a_finished_run_says_there_is_nothing_to_train(tmp_path, capsys):
    cfg = tiny_cfg(tmp_path / "f", max_steps=2)
    tok, data = data_for(cfg)
    train(cfg, data, tokenizer=tok)
    capsys.readouterr()
    again = train(cfg, data, tokenizer=tok)
    assert again.step == 2
    assert f"nothing to train: {tmp_path / 'f'} is already at step 2 of train.max_steps 2" in capsys.readouterr().out


def test_stage2_starts_from_stage1_weights_strictly(tmp_path):
    s1 = tiny_cfg(tmp_path / "s1", stage=1, max_steps=2)
    tok, data1 = data_for(s1, stage=1)
    train(s1, data1, tokenizer=tok)
    stage1 = read_weights(tmp_path / "s1")
    # lr 0: stage 2's weights stay exactly what it was initialized with
    s2 = tiny_cfg(tmp_path / "s2", stage=2, max_steps=1, lr=0.0, min_lr=0.0,
                  init_from=str(tmp_path / "s1" / "checkpoints" / "last"))
    _, data2 = data_for(s2, stage=2)
    train(s2, data2, tokenizer=tok)
    stage2 = read_weights(tmp_path / "s2")
    assert all(torch.equal(stage1[k], stage2[k]) for k in stage1)
    wider = load_config(REPO / "configs/toy/tiny.yaml", [
        f"train.run_dir={tmp_path / 's3'}", "train.max_steps=1", "train.global_batch_size=4",
        "train.micro_batch_size=2", "train.val_every=0", "data.num_workers=0", "model.encoder_width=32",
        "model.num_latents=8", "model.n_embd=48", "model.max_seq_len=256", "model.max_faces=16",
        "tokenizer.resolution=16", f"train.init_from={tmp_path / 's1'}"])
    with pytest.raises(WeightLoadError, match="shape mismatch"):
        train(wider, data2, tokenizer=tok)


def test_validation_writes_generated_objects_beside_their_gt(tmp_path):
    import trimesh

    from pixarmesh.geometry.mesh import face_key_set
    from pixarmesh.tokenizers.sequence import parse_object_sequence

    cfg = tiny_cfg(tmp_path / "v", max_steps=2, val_every=2, val_samples=2)
    tok, data = data_for(cfg)
    train(cfg, data, val_data=data, tokenizer=tok)
    out = tmp_path / "v" / "samples" / "step_00000002"
    for k in range(2):
        want = parse_object_sequence(tok, data.sample(k, 0)["tokens"].numpy())
        box = trimesh.load(out / f"{k:02d}_box_gt.obj", process=False)
        assert len(box.faces) == 12 and np.allclose(box.vertices, want.corners, atol=1e-6)
        assert abs(box.volume) > 0  # a closed box, not a jumble of corners
        mesh = trimesh.load(out / f"{k:02d}_mesh_gt.obj", process=False)
        v, f = tok.decode(want.mesh_tokens)
        assert face_key_set(np.round(mesh.vertices, 5), mesh.faces) == face_key_set(np.round(v, 5), f)
        # the prediction of an untrained model: written when it parsed, else its reason
        assert (out / f"{k:02d}_mesh_pred.obj").exists() or (out / f"{k:02d}_error.txt").exists()


@pytest.mark.parametrize("precision,want", [("bf16", torch.bfloat16), ("fp32", None), ("auto", None)])
def test_validation_samples_generate_in_the_training_precision(tmp_path, monkeypatch, precision, want):
    from pixarmesh.models import generate
    from pixarmesh.models.pixarmesh import build_model
    from pixarmesh.train.distributed import DistInfo
    from pixarmesh.train.trainer import write_val_samples

    cfg = tiny_cfg(tmp_path, precision=precision, val_samples=2)
    tok, data = data_for(cfg)
    seen, caps = [], []

    def spy(model, batch, tokenizer, sampling, stage1=False):
        seen.append(torch.get_autocast_dtype("cpu") if torch.is_autocast_enabled("cpu") else None)
        caps.append(sampling.max_new_tokens)
        return [generate.GeneratedObject(np.zeros(1, np.int64), None, None, None, "stub")] * 2

    monkeypatch.setattr(generate, "generate_objects", spy)
    model, dist = build_model(cfg, tok), DistInfo(0, 1, 0, torch.device("cpu"))
    write_val_samples(model, data, cfg, tok, dist, tmp_path / "s")
    assert seen == [want]  # auto on a CPU: fp32, as the training steps
    short = tiny_cfg(tmp_path, precision=precision, val_samples=2, val_max_new_tokens=40)
    write_val_samples(model, data, short, tok, dist, tmp_path / "s")
    assert caps == [cfg.model.max_seq_len - 1, 40]  # the smaller of max_seq_len - 1 and the cap


def test_the_collective_timeout_reaches_init_process_group(tmp_path, monkeypatch):
    from datetime import timedelta

    from pixarmesh.train import distributed

    seen = {}

    class Stop(Exception):
        pass

    def spy(**kwargs):
        seen.update(kwargs)
        raise Stop

    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setattr(distributed.dist, "is_initialized", lambda: False)
    monkeypatch.setattr(distributed.dist, "init_process_group", spy)
    cfg = tiny_cfg(tmp_path, dist_timeout_minutes=90)
    tok, data = data_for(cfg)
    with pytest.raises(Stop):
        train(cfg, data, tokenizer=tok)
    assert seen["timeout"] == timedelta(minutes=90) and seen["world_size"] == 2
    assert tiny_cfg(tmp_path).train.dist_timeout_minutes == 30  # the default: half an hour


def test_pose_loss_weight_changes_the_step_but_not_the_logged_loss(tmp_path):
    runs = {}
    for w in (1.0, 5.0):
        cfg = tiny_cfg(tmp_path / f"w{w}", max_steps=1, pose_loss_weight=w)
        tok, data = data_for(cfg)
        runs[w] = (train(cfg, data, tokenizer=tok), read_weights(tmp_path / f"w{w}"))
    (plain, wa), (weighted, wb) = runs[1.0], runs[5.0]
    # the same batch and the same starting weights: the logged (plain-mean) losses agree ...
    assert [h["loss"] for h in plain.history if "loss" in h] == [h["loss"] for h in weighted.history if "loss" in h]
    # ... but the weighted objective moved the weights differently
    assert any(not torch.equal(wa[k], wb[k]) for k in wa)


def test_mesh_head_weight_changes_the_step_and_weight_one_is_the_plain_run(tmp_path):
    settings = {"plain": {}, "head_w1": {"mesh_head_tokens": 2},
                "head_w5": {"mesh_head_tokens": 2, "mesh_head_weight": 5.0}}
    runs = {}
    for name, extra in settings.items():
        cfg = tiny_cfg(tmp_path / name, max_steps=1, **extra)
        tok, data = data_for(cfg)
        runs[name] = (train(cfg, data, tokenizer=tok), read_weights(tmp_path / name))
    logged = {n: [h["loss"] for h in r.history if "loss" in h] for n, (r, _) in runs.items()}
    assert logged["plain"] == logged["head_w1"] == logged["head_w5"]  # the logged loss is the plain mean
    w_plain, w_one, w_five = (runs[n][1] for n in settings)
    assert all(torch.equal(w_plain[k], w_one[k]) for k in w_plain)  # weight 1: the head is not weighted
    assert any(not torch.equal(w_plain[k], w_five[k]) for k in w_plain)
    first = {n: next(h for h in r.history if "loss" in h) for n, (r, _) in runs.items()}
    assert "head_loss" in first["head_w5"] and "head_loss" not in first["plain"]  # logged when weighted
    assert 0 < first["head_w5"]["head_loss"] < float("inf")


def test_bf16_training_on_the_cpu_follows_fp32_closely_but_not_exactly(tmp_path):
    """The GPU's bf16 autocast path, run on the CPU: the matmuls really run in bf16 (the losses differ
    from fp32), the loss stays fp32 and the run tracks fp32 within bf16's precision."""
    runs = {}
    for precision in ("fp32", "bf16"):
        cfg = tiny_cfg(tmp_path / precision, precision=precision)
        tok, data = data_for(cfg)
        runs[precision] = [h["loss"] for h in train(cfg, data, tokenizer=tok).history if "loss" in h]
    a, b = np.array(runs["fp32"]), np.array(runs["bf16"])
    assert len(a) == len(b) == 6 and np.isfinite(b).all()
    assert not np.array_equal(a, b)
    np.testing.assert_allclose(b, a, rtol=2e-2)
    assert b[-1] < b[0]  # it learns


def test_a_new_best_validation_is_saved_even_off_the_save_grid(tmp_path, monkeypatch):
    import json

    import pixarmesh.train.trainer as trainer

    losses = iter([5.0, 4.0, 1.0, 3.0, 2.5, 2.0])
    monkeypatch.setattr(trainer, "validate", lambda *a, **k: next(losses))
    cfg = tiny_cfg(tmp_path / "run", val_every=1, save_every=2, val_samples=0, keep_last=10)
    tok, data = data_for(cfg)
    train(cfg, data, val_data=data, tokenizer=tok)
    best = (tmp_path / "run" / "checkpoints" / "best").resolve()
    assert best.name == "step_00000003"  # the 1.0 of step 3, between the saves at 2 and 4
    assert json.loads((best / "meta.json").read_text())["metrics"]["best_val_loss"] == 1.0
    last = json.loads((tmp_path / "run" / "checkpoints" / "last" / "meta.json").read_text())
    assert last["metrics"]["best_val_loss"] == 1.0


def test_every_stage_of_a_step_resumes_and_reruns_to_the_same_weights(tmp_path):
    """Validation, weighted losses, accumulation and off-grid best saves: interrupted == straight == rerun.

    The straight run and its rerun share a seed, the interrupted one stops by SIGTERM at step 3 and
    resumes; a run with another seed must differ, so equal weights are not an accident of the setup.
    """
    extra = dict(pose_loss_weight=3.0, mesh_head_tokens=2, mesh_head_weight=4.0, val_every=2, val_samples=0,
                 save_every=5, keep_last=10)

    def run(name, seed=0, on_step=None, resume=False):
        cfg = tiny_cfg(tmp_path / name, seed=seed, **extra)
        tok, data = data_for(cfg)
        first = train(cfg, data, val_data=data, tokenizer=tok, on_step=on_step)
        history = first.history + (train(cfg, data, val_data=data, tokenizer=tok).history if resume else [])
        return read_weights(tmp_path / name), [(h["step"], h.get("loss"), h.get("val_loss")) for h in history]

    def stop_at_3(step, _):
        if step == 3:
            os.kill(os.getpid(), signal.SIGTERM)

    straight, rerun = run("straight"), run("rerun")
    resumed, other_seed = run("resumed", on_step=stop_at_3, resume=True), run("seed1", seed=1)
    for got in (rerun, resumed):
        assert got[1] == straight[1]  # every logged training and validation loss, step by step
        assert all(torch.equal(got[0][k], straight[0][k]) for k in straight[0])
    assert any(not torch.equal(other_seed[0][k], straight[0][k]) for k in straight[0])
    best = lambda name: (tmp_path / name / "checkpoints" / "best").resolve().name  # noqa: E731
    assert best("resumed") == best("straight")
