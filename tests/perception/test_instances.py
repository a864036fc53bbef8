"""Grounded-SAM rules: the prompt and its token classes, thresholds, best-mask selection, the pixel rule,
and the tiny random GroundingDINO + SAM end to end (shapes, dtypes, every rule holding on the output)."""

from __future__ import annotations

import numpy as np
import pytest

from pixarmesh.data.schema import CLASS_NAMES
from pixarmesh.perception.instances import (
    InstanceSettings,
    build_prompt,
    detect,
    detections_from_logits,
    drop_small,
    mask_box,
    segment_instances,
    select_masks,
    token_classes,
)
from pixarmesh.perception.nms import box_iou


def test_prompt_spans_name_each_class():
    text, spans = build_prompt()
    assert text == "cabinet. bed. chair. sofa. table. desk. dresser. lamp. nightstand. bookshelf."
    assert sorted(spans) == list(range(1, 11))
    for cid, (s, e) in spans.items():
        assert text[s:e] == CLASS_NAMES[cid] and text[e] == "."


def test_token_classes_with_the_tiny_tokenizer(tiny_models):
    text, spans = build_prompt()
    tok = tiny_models.detector.processor.tokenizer
    enc = tok(text, return_offsets_mapping=True)
    words = tok.convert_ids_to_tokens(enc["input_ids"])
    tc = token_classes(enc["offset_mapping"], spans)
    by_token = dict(zip(words, tc.tolist(), strict=True))
    assert words[0] == "[CLS]" and words[-1] == "[SEP]" and tc[0] == 0 and tc[-1] == 0
    assert by_token["."] == 0 and by_token["cabinet"] == 1 and by_token["lamp"] == 8
    # "nightstand" and "bookshelf" are two word pieces each, both carrying the class
    assert [c for w, c in zip(words, tc, strict=True) if w in ("night", "##stand")] == [9, 9]
    assert [c for w, c in zip(words, tc, strict=True) if w in ("book", "##shelf")] == [10, 10]
    # the processor feeds the model exactly these ids
    img = np.zeros((40, 50, 3), np.uint8)
    ids = tiny_models.detector.processor(images=img, text=text, return_tensors="pt")["input_ids"][0].tolist()
    assert ids == enc["input_ids"]


def _logit(p):
    return float(np.log(p / (1 - p)))


def test_detections_from_logits_thresholds_and_classes():
    # tokens: 0 [CLS], 1 "chair" (3), 2 ".", 3 "night" (9), 4 "##stand" (9), 5 ".", 6 [SEP], 7 padding
    token_class = np.array([0, 3, 0, 9, 9, 0, 0, 0])
    probs = np.full((5, 8), 0.01)
    probs[0, 1] = 0.9             # chair 0.9 -> kept as chair
    probs[1, 4] = 0.6             # "##stand" 0.6 -> nightstand
    probs[1, 1] = 0.5             # chair 0.5 < 0.6
    probs[2, 1] = 0.29            # below the box threshold: dropped
    probs[3, 2] = 0.99            # only a separator is confident: not a furniture match -> dropped
    probs[4, 3] = 0.31            # nightstand just above 0.3 -> kept
    logits = np.vectorize(_logit)(probs)
    logits[:, 7] = -np.inf        # padding
    boxes = np.array([[0.5, 0.5, 0.2, 0.4]] * 5)  # cx, cy, w, h
    d = detections_from_logits(logits, boxes, token_class, height=100, width=200)
    assert d.class_ids.tolist() == [3, 9, 9]
    np.testing.assert_allclose(d.scores, [0.9, 0.6, 0.31])
    np.testing.assert_allclose(d.boxes[0], [80, 30, 120, 70])  # x = (0.5 -+ 0.1) * 200, y = (0.5 -+ 0.2) * 100
    # a higher text threshold than box threshold applies to the class's own token probability
    d2 = detections_from_logits(logits, boxes, token_class, 100, 200, InstanceSettings(text_threshold=0.65))
    assert d2.class_ids.tolist() == [3]
    # boxes leaving the image are clipped to it
    d3 = detections_from_logits(logits[:1], np.array([[0.05, 0.95, 0.3, 0.3]]), token_class, 100, 200)
    np.testing.assert_allclose(d3.boxes[0], [0, 80, 40, 100])


def test_select_masks_keeps_the_highest_predicted_iou():
    h, w = 4, 5
    cand = np.zeros((2, 3, h, w), bool)
    cand[0, 0, 0, 0] = True
    cand[0, 1, :2] = True
    cand[0, 2] = True
    cand[1, 0, 3, 4] = True
    cand[1, 2, 1:3, 1:3] = True
    ious = np.array([[0.2, 0.9, 0.5], [0.7, 0.1, 0.7]])  # prompt 1: a tie -> the first of the two
    masks, scores = select_masks(cand, ious)
    assert masks.shape == (2, h, w) and masks.dtype == bool
    np.testing.assert_array_equal(masks[0], cand[0, 1])
    np.testing.assert_array_equal(masks[1], cand[1, 0])
    np.testing.assert_allclose(scores, [0.9, 0.7])
    with pytest.raises(ValueError, match="do not match"):
        select_masks(cand, ious[:, :2])


def test_drop_small_at_1000_pixels_and_mask_box():
    masks = np.zeros((3, 40, 50), bool)
    masks[0].reshape(-1)[:999] = True    # 999 pixels: dropped
    masks[1].reshape(-1)[:1000] = True   # exactly 1000: kept
    masks[2, 5:40, 10:50] = True          # 1400: kept
    assert drop_small(masks, 1000).tolist() == [1, 2]
    assert mask_box(masks[2]) == [10, 5, 49, 39]  # inclusive [x0, y0, x1, y1]
    assert mask_box(masks[1]) == [0, 0, 49, 19]
    with pytest.raises(ValueError):
        mask_box(np.zeros((3, 3), bool))


@pytest.mark.slow
def test_tiny_grounded_sam_outputs_follow_the_rules(tiny_models):
    rng = np.random.default_rng(0)
    img = (rng.random((60, 80, 3)) * 255).astype(np.uint8)
    settings = InstanceSettings(min_pixels=200)
    dets = detect(img, tiny_models.detector, settings)
    assert dets.boxes.shape == (len(dets), 4) and dets.boxes.dtype == np.float64 and len(dets) > 0
    assert ((dets.boxes >= 0) & (dets.boxes <= [80, 60, 80, 60])).all()
    assert (dets.scores > 0.3).all() and set(dets.class_ids.tolist()) <= set(range(1, 11))
    iou = box_iou(dets.boxes, dets.boxes)
    np.fill_diagonal(iou, 0)
    assert iou.max(initial=0) <= 0.8  # agnostic NMS
    same = dets.class_ids[:, None] == dets.class_ids[None, :]
    assert (iou[same] <= 0.6).all()  # per-class NMS
    inst = segment_instances(img, tiny_models.detector, tiny_models.segmenter, settings)
    k = len(inst)
    assert inst.masks.shape == (k, 60, 80) and inst.masks.dtype == bool
    assert inst.class_ids.dtype == np.int64 and inst.scores.shape == (k,) and inst.boxes.shape == (k, 4)
    assert (inst.masks.reshape(k, -1).sum(1) >= 200).all()
    assert (np.diff(inst.scores) <= 0).all()
    assert inst.counts["detections"] == len(dets) and inst.counts["masks"] == k
    assert inst.counts["small_masks"] == len(dets) - k
    # with an impossible pixel count everything is dropped, and the shapes stay consistent
    none = segment_instances(img, tiny_models.detector, tiny_models.segmenter, InstanceSettings(min_pixels=10 ** 6))
    assert none.masks.shape == (0, 60, 80) and none.counts["small_masks"] == len(dets)
