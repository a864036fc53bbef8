"""NMS rules on hand-made boxes: IoU values, suppression order, class-agnostic 0.8 then per-class 0.6."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pixarmesh.perception.nms import box_iou, grounded_nms, nms, per_class_nms


def test_box_iou_hand_worked():
    a = np.array([[0, 0, 10, 10]])
    b = np.array([[5, 0, 15, 10],  # overlap 5x10 = 50, union 150
                  [0, 0, 10, 10],  # identical
                  [20, 20, 30, 30],  # disjoint
                  [0, 0, 10, 8],  # inside: 80 / 100
                  [3, 3, 3, 9]])  # zero area
    np.testing.assert_allclose(box_iou(a, b), [[50 / 150, 1.0, 0.0, 0.8, 0.0]])
    assert box_iou(np.zeros((0, 4)), b).shape == (0, 5)


def test_nms_keeps_by_score_and_drops_above_threshold():
    boxes = np.array([[0, 0, 10, 10],     # 0: score .5
                      [0, 0, 10, 9],      # 1: score .9, IoU with 0 = 0.9
                      [0, 0, 10, 8],      # 2: score .7, IoU with 1 = 80/90 = 0.889, with 0 = 0.8
                      [50, 50, 60, 60]])  # 3: far away
    scores = np.array([0.5, 0.9, 0.7, 0.1])
    # at 0.85: 1 kept; 0 (0.9) and 2 (0.889) suppressed by 1; 3 kept
    assert nms(boxes, scores, 0.85).tolist() == [1, 3]
    # at 0.895: 1 kept; 0 (0.9 > 0.895) dropped; 2 (0.889) kept; 3 kept
    assert nms(boxes, scores, 0.895).tolist() == [1, 2, 3]
    # IoU exactly at the threshold is kept (strictly greater suppresses): 2 vs 0 is exactly 0.8
    assert nms(boxes[[0, 2]], np.array([0.9, 0.8]), 0.8).tolist() == [0, 1]
    # equal scores: the lower index wins
    assert nms(boxes[[0, 1]], np.array([0.5, 0.5]), 0.5).tolist() == [0]
    assert nms(np.zeros((0, 4)), np.zeros(0), 0.5).tolist() == []
    with pytest.raises(ValueError, match="2 boxes but 1 scores"):
        nms(boxes[:2], scores[:1], 0.5)


def test_per_class_nms_only_same_class_suppresses():
    boxes = np.array([[0, 0, 10, 10], [0, 0, 10, 9], [0, 0, 10, 9.5]])
    scores = np.array([0.9, 0.8, 0.7])
    classes = np.array([3, 3, 4])
    # 1 overlaps 0 with IoU 0.9 (same class): dropped; 2 is another class: kept though it overlaps both
    assert per_class_nms(boxes, scores, classes, 0.6).tolist() == [0, 2]


def test_grounded_nms_two_stages_hand_worked():
    # A chair detected twice (IoU 0.9), and the same region also called "sofa" (IoU 0.85 with the best
    # chair box); a second sofa overlapping the first sofa with IoU 0.7; a lamp elsewhere.
    boxes = np.array([
        [0, 0, 100, 100],    # 0 chair .95
        [0, 0, 100, 90],     # 1 chair .60  IoU(0,1) = 0.9  -> dropped by the agnostic pass
        [0, 0, 100, 85],     # 2 sofa  .80  IoU(0,2) = 0.85 -> dropped by the agnostic pass
        [200, 0, 300, 100],  # 3 sofa  .70
        [200, 0, 300, 70],   # 4 sofa  .65  IoU(3,4) = 0.7: kept by 0.8, dropped by per-class 0.6
        [0, 0, 100, 75],     # 5 chair .50  IoU(0,5) = 0.75: kept by 0.8, dropped by per-class 0.6
        [0, 0, 100, 70],     # 6 lamp  .40  IoU(0,6) = 0.7: kept by 0.8, other class -> kept
        [500, 500, 510, 510],  # 7 lamp .30 alone
    ], float)
    scores = np.array([0.95, 0.60, 0.80, 0.70, 0.65, 0.50, 0.40, 0.30])
    classes = np.array([3, 3, 4, 4, 4, 3, 8, 8])
    # agnostic 0.8: visit 0 (keep), 2 (0.85 > .8 drop), 3 (keep), 4 (0.7 keep), 1 (0.9 drop),
    # 5 (0.75 keep; vs 3 and 4: 0), 6 (0.7 vs 0, vs 5: 70/75 = 0.933 > 0.8 -> drop), 7 (keep)
    assert nms(boxes, scores, 0.8).tolist() == [0, 3, 4, 5, 7]
    # then per class 0.6: chairs {0, 5}: 5 dropped (0.75); sofas {3, 4}: 4 dropped (0.7); lamp 7 kept
    assert grounded_nms(boxes, scores, classes).tolist() == [0, 3, 7]
    # the order matters: per-class first would keep the lamp 6 (no other lamp overlaps it)
    assert 6 in per_class_nms(boxes, scores, classes, 0.6).tolist()


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2 ** 31 - 1), st.integers(1, 25), st.floats(0.1, 0.9))
def test_nms_properties_on_random_boxes(seed, n, thr):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 50, (n, 2))
    boxes = np.concatenate([xy, xy + rng.uniform(1, 30, (n, 2))], axis=1)
    scores = rng.random(n)
    keep = nms(boxes, scores, thr)
    iou = box_iou(boxes, boxes)
    kept = set(keep.tolist())
    assert (np.diff(scores[keep]) <= 0).all()
    for i in keep:  # kept boxes never overlap each other above the threshold
        assert all(iou[i, j] <= thr for j in keep if j != i)
    for i in set(range(n)) - kept:  # every dropped box overlaps a kept, higher-scored box above it
        assert any(iou[i, j] > thr and scores[j] >= scores[i] for j in keep)
    classes = rng.integers(0, 3, n)
    both = grounded_nms(boxes, scores, classes, 0.8, thr)
    assert set(both.tolist()) <= set(nms(boxes, scores, 0.8).tolist())
