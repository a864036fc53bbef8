"""The batch order: a function of the step alone, identical across world sizes, length-bucketed."""

from __future__ import annotations

import numpy as np
import pytest

from pixarmesh.data.batching import BatchPlan, global_batch_indices, micro_batches, padding_fraction


def test_each_epoch_is_a_permutation_and_steps_are_reproducible():
    plan = BatchPlan(num_samples=103, global_batch=8, micro_batch=4, world_size=1, seed=5)
    assert plan.batches_per_epoch == 12
    seen = np.concatenate([global_batch_indices(plan, s)[1] for s in range(12)])
    assert len(set(seen.tolist())) == 96  # no repeats inside an epoch, the tail of 7 is dropped
    e1 = [global_batch_indices(plan, s)[1] for s in range(12, 24)]
    assert all(global_batch_indices(plan, 12 + i)[0] == 1 for i in range(12))
    assert not all(np.array_equal(a, b) for a, b in zip(e1, [global_batch_indices(plan, s)[1] for s in range(12)], strict=True))
    assert np.array_equal(global_batch_indices(plan, 17)[1], global_batch_indices(plan, 17)[1])


def test_ranks_and_accumulation_partition_the_same_global_batch():
    lengths = np.random.default_rng(0).integers(10, 500, size=64)
    one = BatchPlan(64, 16, 4, world_size=1, seed=1)
    two = BatchPlan(64, 16, 4, world_size=2, seed=1)
    for step in range(6):
        _, single = micro_batches(one, step, 0, lengths)  # 4 accumulation steps
        _, r0 = micro_batches(two, step, 0, lengths)  # 2 accumulation steps per rank
        _, r1 = micro_batches(two, step, 1, lengths)
        assert len(single) == 4 and len(r0) == len(r1) == 2
        for a in range(2):  # micro-batch a*world + r of the single run is rank r's a-th
            assert np.array_equal(r0[a], single[2 * a]) and np.array_equal(r1[a], single[2 * a + 1])


def test_length_bucketing_cuts_padding():
    lengths = np.random.default_rng(1).integers(20, 2000, size=4000)
    plain = BatchPlan(4000, 64, 8, 1, seed=0, bucket_window=0)
    bucketed = BatchPlan(4000, 64, 8, 1, seed=0, bucket_window=50)
    pad = [np.mean([padding_fraction(lengths, micro_batches(p, s, 0, lengths)[1]) for s in range(30)])
           for p in (plain, bucketed)]
    assert pad[1] < pad[0] / 5
    # bucketing reorders, it neither drops nor repeats samples within an epoch
    seen = np.concatenate([global_batch_indices(bucketed, s, lengths)[1] for s in range(bucketed.batches_per_epoch)])
    assert len(seen) == len(set(seen.tolist())) == 62 * 64


def test_plan_errors():
    with pytest.raises(ValueError, match="fewer than one global batch"):
        BatchPlan(10, 64, 8, 1, seed=0)
    with pytest.raises(ValueError, match="not a multiple"):
        BatchPlan(100, 64, 6, 2, seed=0)
    assert padding_fraction(np.array([3, 3, 1, 1]), [np.array([0, 1]), np.array([2, 3])]) == 0.0
    assert padding_fraction(np.array([4, 2]), [np.array([0, 1])]) == pytest.approx(0.25)
