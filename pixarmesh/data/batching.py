"""Deterministic, length-aware batch order: which samples each rank sees at each optimizer step.

The trainer uses it; it lives in the data layer because it is a property of the data order, not of
the optimization.

The order is a pure function of (seed, step): epoch e is a permutation of the dataset seeded by
(seed, e), cut into global batches of `global_batch` samples; global batch k of the run is batch
k mod per_epoch of epoch k // per_epoch. Resuming at step s therefore needs nothing but s, and the
same global batch is seen whatever the world size and accumulation split.

Length-aware batching: the permutation is cut into windows of `bucket_window` global batches; inside
a window samples are sorted by token length before being cut into global batches (then the batches
are shuffled), and inside a global batch the micro-batches are consecutive runs of that sorted order,
so each micro-batch holds sequences of similar length and little padding.

A global batch is split into `accum x world` micro-batches; micro-batch j = a * world + r goes to
rank r at accumulation step a, so rank r's a-th micro-batch is the same samples as accumulation step
(a * world + r) of a single-process run with world x accum steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["BatchPlan", "global_batch_indices", "micro_batches", "padding_fraction"]


@dataclass(frozen=True)
class BatchPlan:
    num_samples: int  # dataset size
    global_batch: int  # samples per optimizer step
    micro_batch: int  # samples per forward pass on one rank
    world_size: int  # ranks
    seed: int
    bucket_window: int = 50  # global batches sorted by length together (0 or 1: no bucketing)

    def __post_init__(self):
        if self.num_samples < self.global_batch:
            raise ValueError(f"dataset has {self.num_samples} samples, fewer than one global batch "
                             f"({self.global_batch}); lower train.global_batch_size")
        if self.global_batch % (self.micro_batch * self.world_size):
            raise ValueError(f"global batch {self.global_batch} is not a multiple of micro batch "
                             f"{self.micro_batch} x world size {self.world_size}")

    @property
    def batches_per_epoch(self) -> int:
        return self.num_samples // self.global_batch  # the incomplete tail of an epoch is dropped

    @property
    def accumulation(self) -> int:
        return self.global_batch // (self.micro_batch * self.world_size)


def _epoch_order(plan: BatchPlan, epoch: int, lengths: np.ndarray | None) -> np.ndarray:
    """(batches_per_epoch, global_batch) sample indices of one epoch."""
    rng = np.random.default_rng([plan.seed, epoch])
    perm = rng.permutation(plan.num_samples)[: plan.batches_per_epoch * plan.global_batch]
    batches = perm.reshape(plan.batches_per_epoch, plan.global_batch)
    if lengths is None or plan.bucket_window <= 1:
        return batches
    out = []
    for start in range(0, len(batches), plan.bucket_window):
        window = batches[start : start + plan.bucket_window].reshape(-1)
        window = window[np.argsort(lengths[window], kind="stable")]
        out.append(window.reshape(-1, plan.global_batch))
    batches = np.concatenate(out)
    return batches[rng.permutation(len(batches))]


def global_batch_indices(plan: BatchPlan, step: int, lengths: np.ndarray | None = None) -> tuple[int, np.ndarray]:
    """(epoch, (global_batch,) sample indices) of optimizer step `step`."""
    epoch, k = divmod(step, plan.batches_per_epoch)
    return epoch, _epoch_order(plan, epoch, lengths)[k]


def micro_batches(plan: BatchPlan, step: int, rank: int, lengths: np.ndarray | None = None
                  ) -> tuple[int, list[np.ndarray]]:
    """(epoch, this rank's `accumulation` micro-batches of sample indices) for step `step`."""
    epoch, batch = global_batch_indices(plan, step, lengths)
    chunks = batch.reshape(plan.accumulation * plan.world_size, plan.micro_batch)
    return epoch, [chunks[a * plan.world_size + rank] for a in range(plan.accumulation)]


def padding_fraction(lengths: np.ndarray, micro: list[np.ndarray]) -> float:
    """Share of padded positions when each micro-batch is padded to its longest sequence."""
    real = sum(int(lengths[m].sum()) for m in micro)
    padded = sum(int(lengths[m].max()) * len(m) for m in micro)
    return 1.0 - real / padded if padded else 0.0
