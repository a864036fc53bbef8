"""The training loop: one process, torchrun/DDP on many, resumable and preemption-safe.

    pixarmesh train --config configs/toy/tiny.yaml
    torchrun --nproc_per_node 2 -m pixarmesh train --config configs/toy/tiny.yaml

What a step is: the global batch of the step (`sampler.global_batch_indices`, a function of the seed
and the step only) is split into micro-batches over ranks and accumulation steps; each micro-batch's
loss is its token mean (pose targets counted `train.pose_loss_weight` times, the first
`train.mesh_head_tokens` mesh targets of each sequence `train.mesh_head_weight` times; the logged
losses stay plain means, plus `head_loss` when the head is weighted), gradients are averaged over
micro-batches (DDP averages over ranks, the accumulation divides by its count), clipped to
`grad_clip`, and AdamW steps with the scheduled lr.
Before each micro-batch the torch RNG is reseeded from (seed, step, micro-batch index), so random
choices inside the model (face-count dropout) do not depend on the world size, and resuming at a
step needs no RNG state: 1 process and 2 processes, and an interrupted and an uninterrupted run,
compute the same thing.

Stages are config, not code paths: the data layer builds `<bos> pose <sep>` targets for stage 1 (plus
the first `train.stage1_mesh_tokens` mesh tokens) and full sequences for stage 2; stage 2 starts from
`train.init_from` (strictly loaded). A run directory that already has checkpoints resumes from the
newest readable one instead.

The stages, in the order `train` runs them: `setup_run` builds the run (data, batch plan, model,
optimizer, resume state, loader); then per step `train_step` (the micro-batch loop, returning the
step's scalars), `_log_step`, `_validate_and_sample` and `_checkpoint`.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
from torch.nn.parallel import DistributedDataParallel

from pixarmesh.config import config_to_dict, save_config
from pixarmesh.data.batching import BatchPlan, micro_batches, padding_fraction
from pixarmesh.errors import UserError
from pixarmesh.models.precision import autocast, autocast_dtype
from pixarmesh.schema import Config
from pixarmesh.train.checkpoint import CheckpointManager, load_state_into, read_weights
from pixarmesh.train.distributed import DistInfo, cleanup_distributed, init_distributed
from pixarmesh.train.optim import build_optimizer, lr_at, set_lr
from pixarmesh.train.preemption import PreemptionFlag

__all__ = ["TrainingData", "ObjectTrainingData", "TrainResult", "train", "setup_run", "train_step", "micro_seed",
           "validate", "write_val_samples"]


class TrainingData(Protocol):
    """What the trainer needs from a split of the data layer."""

    lengths: np.ndarray  # (N,) token length of each sample (for length-aware batching)

    def __len__(self) -> int: ...

    def sample(self, index: int, epoch: int) -> dict: ...  # deterministic per (seed, epoch, index)

    def collate(self, samples: list[dict]) -> dict: ...  # the batch contract of DESIGN/models


@dataclass
class TrainResult:
    step: int  # optimizer steps done
    stopped_early: str | None  # the signal or reason that stopped the run, None when it finished
    history: list[dict] = field(default_factory=list)  # logged scalars, one dict per logged step
    run_dir: Path | None = None


def objective(out: dict, pose_loss_weight: float = 1.0, mesh_head_weight: float = 1.0) -> torch.Tensor:
    """The loss a micro-batch minimizes: the token mean, with pose targets counted `pose_loss_weight`
    times and the mesh-head targets (``out["head_loss"]``, see `segment_losses`) `mesh_head_weight` times.

    At weights 1 this is `out["loss"]` itself; otherwise, with w_p, w_h the weights,
    (w_p·Σ pose nll + Σ mesh nll + (w_h - 1)·Σ head nll) / (w_p·n_pose + n_mesh + (w_h - 1)·n_head).
    """
    if pose_loss_weight == 1.0 and mesh_head_weight == 1.0:
        return out["loss"]
    n_pose, n_mesh = out["pose_tokens"], out["mesh_tokens"]
    total = pose_loss_weight * out["pose_loss"] * n_pose + out["mesh_loss"] * n_mesh
    count = pose_loss_weight * n_pose + n_mesh
    if mesh_head_weight != 1.0:
        if "head_loss" not in out:
            raise ValueError("mesh_head_weight needs the head loss: call the model with mesh_head > 0")
        total = total + (mesh_head_weight - 1.0) * out["head_loss"] * out["head_tokens"]
        count = count + (mesh_head_weight - 1.0) * out["head_tokens"]
    return total / count.clamp(min=1)


def micro_seed(seed: int, step: int, micro_index: int) -> int:
    """Torch seed for one micro-batch: independent of world size and of interruptions."""
    return (seed * 1_000_003 + step * 10_007 + micro_index) % (2**63 - 1)


class _StepBatches(torch.utils.data.Sampler):
    """Yields this rank's micro-batches as lists of (epoch, index), step by step from `start`."""

    def __init__(self, plan: BatchPlan, rank: int, start: int, stop: int, lengths: np.ndarray | None):
        self.plan, self.rank, self.start, self.stop, self.lengths = plan, rank, start, stop, lengths

    def __iter__(self):
        for step in range(self.start, self.stop):
            epoch, micro = micro_batches(self.plan, step, self.rank, self.lengths)
            for m in micro:
                yield [(epoch, int(i)) for i in m]

    def __len__(self) -> int:
        return (self.stop - self.start) * self.plan.accumulation


class _ByEpochIndex(torch.utils.data.Dataset):
    def __init__(self, data: TrainingData):
        self.data = data

    def __len__(self):
        return len(self.data)

    def __getitem__(self, key):
        epoch, index = key
        return self.data.sample(index, epoch)


def _to_device(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}


def _memory_mb(device: torch.device) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    try:
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    except ImportError:  # not on every platform
        return float("nan")


def _load_initial_weights(model: torch.nn.Module, cfg: Config) -> None:
    path = cfg.train.init_from
    state = read_weights(path)
    load_state_into(model, state, source=f"init_from {path}")


def _build_model(cfg: Config, tokenizer):
    from pixarmesh.models.pixarmesh import build_model

    return build_model(cfg, tokenizer)


class ObjectTrainingData:
    """`TrainingData` over the data layer's per-object dataset of one split."""

    def __init__(self, cfg: Config, split: str, tokenizer, train: bool | None = None):
        from pixarmesh.data.dataset import ObjectDataset

        self.dataset = ObjectDataset(cfg, split, train=train, tokenizer=tokenizer)
        self.pad_id = tokenizer.pad_id
        self.lengths = self.dataset.lengths()
        if len(self.dataset) == 0:
            processed = Path(cfg.data.root) / cfg.data.processed_dir
            raise ValueError(f"{cfg.data.root} [{split}]: no usable objects (skipped: {dict(self.dataset.skipped)}); "
                             f"processed meshes are read from {processed} (`pixarmesh preprocess "
                             f"{Path(cfg.data.root) / 'meshes'} --out {processed}` writes them)")

    def __len__(self) -> int:
        return len(self.dataset)

    def sample(self, index: int, epoch: int) -> dict:
        if self.dataset.epoch != epoch:
            self.dataset.set_epoch(epoch)
        return self.dataset[index]

    def collate(self, samples: list[dict]) -> dict:
        from pixarmesh.data.collate import collate_objects

        return collate_objects(samples, self.pad_id)


def _default_data(cfg: Config, split: str, tokenizer) -> TrainingData:
    return ObjectTrainingData(cfg, split, tokenizer)


@dataclass
class _Run:
    """What a training run holds between its steps, built once by `setup_run`."""

    cfg: Config
    dist: DistInfo
    run_dir: Path
    tokenizer: object
    val_data: TrainingData | None
    plan: BatchPlan
    lengths: np.ndarray  # (N,) token length of each training sample
    model: torch.nn.Module
    net: torch.nn.Module  # the model as stepped: DDP-wrapped and/or compiled
    optimizer: torch.optim.Optimizer
    ckpts: CheckpointManager
    start: int  # the first step to train: the resumed checkpoint's step, else 0
    best_val: float  # the best validation loss so far (inf before the first)
    batches: Iterator[dict]  # this rank's micro-batches, from step `start` on
    mesh_head: int  # mesh-head tokens the model reports a loss for (0 when the head is not weighted)
    amp: torch.dtype | None  # autocast dtype, None for fp32


@dataclass
class _Log:
    """Where a run reports: the progress bar and TensorBoard on rank 0, and the history every rank returns."""

    progress: object | None
    writer: object | None
    history: list[dict]

    def line(self, text: str) -> None:
        _log_line(self.progress, text)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
        if self.progress is not None:
            self.progress.close()


def train(cfg: Config, data: TrainingData | None = None, val_data: TrainingData | None = None,
          tokenizer=None, dist: DistInfo | None = None,
          on_step: Callable[[int, dict], None] | None = None) -> TrainResult:
    """Train (or resume) the model `cfg` describes in `cfg.train.run_dir`.

    `data` / `val_data` default to the configured dataset's train / val splits. `on_step(step, scalars)`
    runs on every rank after each optimizer step (tests use it to interrupt a run).
    """
    t = cfg.train
    own_dist = dist is None
    dist = dist or init_distributed(timeout_minutes=t.dist_timeout_minutes)
    run = setup_run(cfg, data, val_data, tokenizer, dist)
    log = _Log(progress=_progress(dist, run.start, t.max_steps),
               writer=_writer(run.run_dir) if dist.is_main else None, history=[])
    flag = PreemptionFlag()
    result = TrainResult(step=run.start, stopped_early=None, history=log.history, run_dir=run.run_dir)
    if run.start >= t.max_steps and dist.is_main:  # a finished run: say so rather than exit silently
        log.line(f"nothing to train: {run.run_dir} is already at step {run.start} of train.max_steps "
                 f"{t.max_steps} (raise train.max_steps to train further)")
    try:
        for step in range(run.start, t.max_steps):
            scalars = train_step(run, step)
            done = result.step = step + 1
            _log_step(run, log, done, scalars)
            val_loss = _validate_and_sample(run, log, done)
            if on_step is not None:
                on_step(done, scalars)
            preempted = _any_rank(flag.requested, dist)
            _checkpoint(run, done, val_loss, preempted)
            if preempted:
                result.stopped_early = flag.signal_name
                break
    finally:
        flag.restore()
        log.close()
        if own_dist:
            cleanup_distributed()
    return result


def setup_run(cfg: Config, data: TrainingData | None, val_data: TrainingData | None, tokenizer,
              dist: DistInfo) -> _Run:
    """Build the run: data, batch plan, model, optimizer, resume state (or `init_from`) and the loader."""
    from pixarmesh.tokenizers import tokenizer_from_config

    t = cfg.train
    run_dir = Path(t.run_dir)
    if run_dir.exists() and not run_dir.is_dir():  # fail now, not after the data and the model are built
        raise UserError(f"train.run_dir {run_dir} is a file, not a folder; choose another run_dir")
    tokenizer = tokenizer or tokenizer_from_config(cfg.tokenizer)
    data = data if data is not None else _default_data(cfg, cfg.data.train_split, tokenizer)
    if val_data is None and t.val_every > 0:
        try:
            val_data = _default_data(cfg, cfg.data.val_split, tokenizer)
        except (ValueError, KeyError, FileNotFoundError) as e:  # the data layer's errors name the file
            warnings.warn(f"no validation during training: {e}", stacklevel=3)
    plan = BatchPlan(num_samples=len(data), global_batch=t.global_batch_size, micro_batch=t.micro_batch_size,
                     world_size=dist.world_size, seed=t.seed, bucket_window=t.bucket_window)
    lengths = np.asarray(data.lengths)

    torch.manual_seed(t.seed)
    model = _build_model(cfg, tokenizer).to(dist.device)
    model.decoder.gradient_checkpointing = t.grad_checkpointing
    ckpts = CheckpointManager(run_dir, keep_last=t.keep_last)
    optimizer = build_optimizer(model, t)
    start, best_val = _resume_or_init(model, optimizer, ckpts, cfg)
    if dist.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
        save_config(cfg, run_dir / "config.yaml")
    loader = torch.utils.data.DataLoader(
        _ByEpochIndex(data), batch_sampler=_StepBatches(plan, dist.rank, start, t.max_steps, lengths),
        collate_fn=data.collate, num_workers=cfg.data.num_workers,
        generator=torch.Generator().manual_seed(t.seed),  # never draw from the global RNG
        pin_memory=dist.device.type == "cuda")
    return _Run(cfg=cfg, dist=dist, run_dir=run_dir, tokenizer=tokenizer, val_data=val_data, plan=plan,
                lengths=lengths, model=model, net=_wrap(model, dist, t.compile), optimizer=optimizer, ckpts=ckpts,
                start=start, best_val=best_val, batches=iter(loader),
                mesh_head=t.mesh_head_tokens if t.mesh_head_weight != 1.0 else 0,  # head loss only when weighted
                amp=autocast_dtype(t.precision, dist.device))


def _resume_or_init(model: torch.nn.Module, optimizer: torch.optim.Optimizer, ckpts: CheckpointManager,
                    cfg: Config) -> tuple[int, float]:
    """Load the newest readable checkpoint, else `train.init_from`; return (start step, best val loss)."""
    resumed = ckpts.latest_valid()
    if resumed is None:
        if cfg.train.init_from:
            _load_initial_weights(model, cfg)
        return 0, math.inf
    load_state_into(model, resumed.weights, source=f"checkpoint {resumed.path}")
    optimizer.load_state_dict(resumed.training_state["optimizer"])
    return resumed.step, resumed.meta.get("metrics", {}).get("best_val_loss", math.inf)


def _wrap(model: torch.nn.Module, dist: DistInfo, compile_model: bool) -> torch.nn.Module:
    """The model as the steps call it: in DDP over several processes, compiled when asked."""
    net = model
    if dist.distributed:
        net = DistributedDataParallel(model, device_ids=[dist.device.index] if dist.device.type == "cuda" else None)
    if compile_model:
        net = torch.compile(net)
    return net


def train_step(run: _Run, step: int) -> dict:
    """One optimizer step: the micro-batch loop, clipping and AdamW; returns the step's scalars.

    The logged losses are per-micro-batch means averaged over the accumulation, summed on the device in
    float64 with the token count and read once per step, so micro-batches never wait for the GPU.
    """
    t, dist, plan = run.cfg.train, run.dist, run.plan
    t0 = time.perf_counter()
    lr = lr_at(step, t)
    set_lr(run.optimizer, lr)
    run.net.train()
    logged = ["loss", "pose_loss", "mesh_loss", *(["head_loss"] if run.mesh_head else [])]
    acc = torch.zeros(len(logged) + 1, dtype=torch.float64, device=dist.device)  # (K + 1,)
    _, micro = micro_batches(plan, step, dist.rank, run.lengths)
    for a in range(plan.accumulation):
        batch = _to_device(next(run.batches), dist.device)
        torch.manual_seed(micro_seed(t.seed, step, a * dist.world_size + dist.rank))
        sync = a == plan.accumulation - 1 or not dist.distributed
        with (contextlib.nullcontext() if sync else run.net.no_sync()), autocast(run.amp, dist.device):
            out = run.net(batch, mesh_head=run.mesh_head)
        (objective(out, t.pose_loss_weight, t.mesh_head_weight) / plan.accumulation).backward()
        acc += torch.stack([*(out[k].detach().double() / plan.accumulation for k in logged),
                            (batch["types"] != 0).sum().double()])
    norm = torch.nn.utils.clip_grad_norm_(run.model.parameters(), t.grad_clip)
    run.optimizer.step()
    run.optimizer.zero_grad(set_to_none=True)
    *means, tokens, grad_norm = torch.cat([acc, norm.detach().double().reshape(1)]).tolist()  # one sync
    return {**_reduce(dict(zip(logged, means, strict=True)), dist), "lr": lr, "grad_norm": grad_norm,
            "tokens_per_s": tokens * dist.world_size / max(1e-9, time.perf_counter() - t0),
            "padding_fraction": padding_fraction(run.lengths, micro), "memory_mb": _memory_mb(dist.device)}


def _log_step(run: _Run, log: _Log, done: int, scalars: dict) -> None:
    """Advance the progress bar; every `train.log_every` steps (and at the end) record and print the scalars."""
    t = run.cfg.train
    if log.progress is not None:
        log.progress.update(1)
        log.progress.set_postfix(loss=f"{scalars['loss']:.4f}", lr=f"{scalars['lr']:.2e}")
    if done % t.log_every == 0 or done == t.max_steps:
        log.history.append({"step": done, **scalars})
        if log.writer is not None:
            for k, v in scalars.items():
                log.writer.add_scalar(f"train/{k}", v, done)
            log.line(f"step {done}/{t.max_steps} loss {scalars['loss']:.4f} pose {scalars['pose_loss']:.4f} "
                     f"mesh {scalars['mesh_loss']:.4f} lr {scalars['lr']:.2e} grad {scalars['grad_norm']:.2f} "
                     f"tok/s {scalars['tokens_per_s']:.0f}")


def _validate_and_sample(run: _Run, log: _Log, done: int) -> float | None:
    """Every `train.val_every` steps (and at the end): the validation loss, and rank 0's generated samples."""
    t = run.cfg.train
    if run.val_data is None or t.val_every <= 0 or not (done % t.val_every == 0 or done == t.max_steps):
        return None
    val_loss = validate(run.model, run.val_data, run.cfg, run.dist)
    if log.writer is not None:
        log.writer.add_scalar("val/loss", val_loss, done)
    log.history.append({"step": done, "val_loss": val_loss})
    if run.dist.is_main:
        log.line(f"step {done}/{t.max_steps} val_loss {val_loss:.4f}")
        if t.val_samples > 0:
            write_val_samples(run.model, run.val_data, run.cfg, run.tokenizer, run.dist,
                              run.run_dir / "samples" / f"step_{done:08d}")
    return val_loss


def _checkpoint(run: _Run, done: int, val_loss: float | None, preempted: bool) -> None:
    """Save on the `train.save_every` grid, at the end, when preempted, and at every new best validation loss."""
    t = run.cfg.train
    is_best = val_loss is not None and val_loss < run.best_val
    if done % t.save_every == 0 or done == t.max_steps or preempted or is_best:
        run.best_val = min(run.best_val, val_loss) if val_loss is not None else run.best_val
        _save(run.ckpts, run.model, run.optimizer, done, run.dist, run.cfg,
              {"best_val_loss": run.best_val, **({"val_loss": val_loss} if val_loss is not None else {})}, is_best)


@torch.no_grad()
def validate(model: torch.nn.Module, data: TrainingData, cfg: Config, dist: DistInfo, max_batches: int = 8) -> float:
    """Mean loss over the first `max_batches` micro-batches of `data` (epoch 0, fixed order)."""
    model.eval()
    mb = cfg.train.micro_batch_size
    amp = autocast_dtype(cfg.train.precision, dist.device)
    losses = []
    for start in range(0, min(len(data), max_batches * mb), mb):
        batch = data.collate([data.sample(i, 0) for i in range(start, min(len(data), start + mb))])
        with autocast(amp, dist.device):
            losses.append(float(model(_to_device(batch, dist.device))["loss"]))
    return float(np.mean(losses)) if losses else float("nan")


# the 12 triangles of a box whose 8 corners are in the DESIGN corner order (see geometry/boxes.py)
_BOX_FACES = np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6], [0, 5, 1], [0, 4, 5],
                       [3, 2, 6], [3, 6, 7], [0, 3, 7], [0, 7, 4], [1, 5, 6], [1, 6, 2]])


def _write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    from pixarmesh.io import atomic_write_text

    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in np.asarray(vertices, np.float64)]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(faces, np.int64)]
    atomic_write_text(path, "\n".join(lines) + "\n")


@torch.no_grad()
def write_val_samples(model: torch.nn.Module, data: TrainingData, cfg: Config, tokenizer, dist: DistInfo,
                      out: Path) -> list[Path]:
    """Generate the first `train.val_samples` validation objects; write OBJs beside their GT.

    Generation runs in the training precision (`train.precision`, see `models.precision`).

    Per object k: `{k:02d}_box_pred.obj` / `_box_gt.obj` (the pose as a box in the normalized scene
    frame) and, in stage 2, `{k:02d}_mesh_pred.obj` / `_mesh_gt.obj` (the canonical mesh). A generation
    that failed writes `{k:02d}_error.txt` with its reason instead of the prediction.
    """
    from pixarmesh.io import atomic_write_text
    from pixarmesh.models.generate import SamplingConfig, generate_objects
    from pixarmesh.tokenizers.sequence import parse_object_sequence

    model.eval()
    n = min(cfg.train.val_samples, len(data))
    samples = [data.sample(i, 0) for i in range(n)]
    batch = data.collate(samples)
    stage1 = cfg.train.stage == 1
    cap = min(cfg.model.max_seq_len - 1, cfg.train.val_max_new_tokens)  # rank 0 samples while the others wait
    with autocast(autocast_dtype(cfg.train.precision, dist.device), dist.device):
        out_objects = generate_objects(model, _to_device(batch, dist.device), tokenizer,
                                       SamplingConfig(max_new_tokens=cap), stage1=stage1)
    written = []
    for k, (gen, sample) in enumerate(zip(out_objects, samples, strict=True)):
        tokens = np.asarray(sample["tokens"])
        want = parse_object_sequence(tokenizer, tokens, stage1=stage1)
        pairs = [("box_gt", want.corners, _BOX_FACES)]
        if gen.corners is not None:
            pairs.append(("box_pred", gen.corners, _BOX_FACES))
        if not stage1:
            pairs.append(("mesh_gt", *tokenizer.decode(want.mesh_tokens)))
            if gen.vertices is not None:
                pairs.append(("mesh_pred", gen.vertices, gen.faces))
        for name, v, f in pairs:
            path = out / f"{k:02d}_{name}.obj"
            _write_obj(path, v, f)
            written.append(path)
        if gen.error:
            atomic_write_text(out / f"{k:02d}_error.txt", gen.error + "\n")
    model.train()
    return written


def _reduce(values: dict, dist: DistInfo) -> dict:
    """Mean of scalar values over ranks (for logging)."""
    if not dist.distributed:
        return values
    t = torch.tensor(list(values.values()), device=dist.device, dtype=torch.float64)
    torch.distributed.all_reduce(t)
    return dict(zip(values, (t / dist.world_size).tolist(), strict=True))


def _any_rank(flag: bool, dist: DistInfo) -> bool:
    """True on every rank when any rank was asked to stop (so all save and exit together)."""
    if not dist.distributed:
        return flag
    t = torch.tensor([int(flag)], device=dist.device)
    torch.distributed.all_reduce(t, op=torch.distributed.ReduceOp.MAX)
    return bool(t.item())


def _save(ckpts: CheckpointManager, model, optimizer, step: int, dist: DistInfo, cfg: Config,
          metrics: dict, is_best: bool) -> None:
    if dist.is_main:
        state = {"step": step, "optimizer": optimizer.state_dict(), "world_size": dist.world_size,
                 "config": config_to_dict(cfg)}
        ckpts.save(step, model.state_dict(), state, metrics=metrics, is_best=is_best)
    if dist.distributed:
        torch.distributed.barrier()


def _log_line(progress, text: str) -> None:
    """One line of the training log on rank 0 (above the progress bar when there is one)."""
    if progress is not None:
        progress.write(text)
    else:
        print(text, flush=True)


def _writer(run_dir: Path):
    from torch.utils.tensorboard import SummaryWriter

    return SummaryWriter(str(run_dir / "tensorboard"))


def _progress(dist: DistInfo, start: int, stop: int):
    if not dist.is_main or os.environ.get("PIXARMESH_NO_PROGRESS"):
        return None
    from pixarmesh.progress import progress_bar

    return progress_bar(stop, "train", "step", initial=start)


def write_history(result: TrainResult, path: Path) -> None:
    """Logged scalars as JSON lines (for benchmarks and the demo)."""
    from pixarmesh.io import atomic_write_text

    atomic_write_text(path, "".join(json.dumps(h) + "\n" for h in result.history))
