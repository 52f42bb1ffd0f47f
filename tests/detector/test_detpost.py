"""Post-processing on hand-made network outputs, and the two output encodings."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard_model import detpost
from onboard_model.detpost import Detection, postprocess

N = detpost.NUM_ANCHORS


def make_output(*boxes: tuple[int, float, float, float, float, int, float]) -> np.ndarray:
    """(17, 1344) output, all scores 0 except the given (anchor, cx, cy, w, h, class, score)."""
    out = np.zeros((17, N), dtype=np.float32)
    out[:4] = 10.0
    for anchor, cx, cy, w, h, cls, score in boxes:
        out[:4, anchor] = (cx, cy, w, h)
        out[4 + cls, anchor] = score
    return out


def test_nothing_above_threshold():
    assert postprocess(np.zeros((17, N), dtype=np.float32)) == []
    # The threshold is strict, as the firmware's `max > 153`.
    assert postprocess(make_output((5, 50, 50, 20, 20, 3, 0.2))) == []
    kept = postprocess(
        make_output((5, 50, 50, 20, 20, 3, np.nextafter(np.float32(0.2), np.float32(1))))
    )
    assert [d.anchor for d in kept] == [5]


def test_overlapping_boxes_are_suppressed_across_classes():
    out = make_output(
        (100, 50, 50, 40, 40, 1, 0.6),
        (200, 52, 50, 40, 40, 4, 0.7),  # IoU with the first ≈ 0.9, another class
        (300, 150, 150, 40, 40, 1, 0.3),
    )
    dets = postprocess(out)
    assert [(d.anchor, d.class_id) for d in dets] == [(200, 4), (300, 1)]
    assert dets[0].confidence == pytest.approx(0.7)
    assert (dets[0].x1, dets[0].y1, dets[0].x2, dets[0].y2) == (32, 30, 72, 70)


def test_iou_of_exactly_the_threshold_is_kept():
    # [0,20]x[0,10] against [0,10]x[0,10]: intersection 100, union 200, IoU 0.5 (not > 0.5).
    out = make_output((1, 10, 5, 20, 10, 0, 0.9), (2, 5, 5, 10, 10, 0, 0.8))
    assert [d.anchor for d in postprocess(out)] == [1, 2]
    # Slightly more overlap is suppressed.
    out = make_output((1, 10, 5, 20, 10, 0, 0.9), (2, 5.5, 5, 11, 10, 0, 0.8))
    assert [d.anchor for d in postprocess(out)] == [1]


def test_ties_go_to_the_lowest_anchor():
    out = make_output(
        (900, 100, 100, 30, 30, 2, 0.5),
        (40, 101, 100, 30, 30, 5, 0.5),  # same score, overlaps: the lower anchor wins
        (41, 200, 30, 30, 30, 6, 0.5),
    )
    assert [d.anchor for d in postprocess(out)] == [40, 41]


def test_class_ties_take_the_first_class():
    out = make_output((7, 100, 100, 30, 30, 9, 0.4))
    out[4 + 3, 7] = 0.4
    assert postprocess(out)[0].class_id == 3


def test_greedy_suppression_is_sequential():
    # A suppresses B; B would have suppressed C, but B is gone, so C survives.
    out = make_output(
        (10, 100, 100, 40, 40, 0, 0.9),
        (11, 115, 100, 60, 40, 0, 0.8),  # x [85, 145]: IoU with A [80, 120] = 0.54
        (12, 130, 100, 40, 40, 0, 0.7),  # x [110, 150]: IoU with A 0.14, with B 0.54
    )
    dets = postprocess(out)
    iou_b = detpost.iou_one_to_many(
        np.array([85.0, 80, 145, 120]), np.array([[80.0, 80, 120, 120], [110.0, 80, 150, 120]])
    )
    assert (iou_b > 0.5).all()
    assert [d.anchor for d in dets] == [10, 12]


def test_more_than_five_candidates_keep_the_five_best_in_order():
    boxes = [
        (a, 20 + 40 * (a % 6), 20 + 40 * (a // 6), 20, 20, a % 13, 0.3 + 0.01 * a)
        for a in range(12)
    ]
    dets = postprocess(make_output(*boxes))
    assert [d.anchor for d in dets] == [11, 10, 9, 8, 7]
    assert all(a.confidence > b.confidence for a, b in zip(dets, dets[1:], strict=False))
    assert len(postprocess(make_output(*boxes), max_boxes=10)) == 10


def test_shape_handling():
    out = make_output((3, 50, 50, 20, 20, 1, 0.5))
    assert postprocess(out[None]) == postprocess(out)
    with pytest.raises(ValueError):
        postprocess(np.zeros((4, N)))
    bad = out.copy()
    bad[0, 3] = np.nan
    assert postprocess(bad) == []
    nan_score = make_output((3, 50, 50, 20, 20, 1, 0.5), (9, 150, 50, 20, 20, 2, 0.6))
    nan_score[4 + 5, 9] = np.nan
    assert [d.anchor for d in postprocess(nan_score, firmware_quantized=True)] == [3]


@pytest.mark.parametrize("seed", range(25))
def test_agrees_with_opencv_nms(seed: int):
    rng = np.random.default_rng(seed)
    out = np.zeros((17, N), dtype=np.float32)
    out[0:2] = rng.uniform(0, 256, size=(2, N))
    out[2:4] = rng.uniform(5, 120, size=(2, N))
    out[4:] = rng.uniform(0, 0.35, size=(13, N))
    dets = postprocess(out, max_boxes=N)
    best = out[4:].max(axis=0)
    x1, y1 = out[0] - out[2] / 2, out[1] - out[3] / 2
    rects = [
        (float(a), float(b), float(c), float(d))
        for a, b, c, d in zip(x1, y1, out[2], out[3], strict=True)
    ]
    ref = cv2.dnn.NMSBoxes(rects, best.astype(float).tolist(), 0.2, 0.5)
    assert [d.anchor for d in dets] == [int(i) for i in np.asarray(ref).reshape(-1)]
    assert [d.anchor for d in postprocess(out)] == [int(i) for i in np.asarray(ref).reshape(-1)[:5]]


def test_firmware_quantized_threshold_and_ties():
    # 0.2005 passes the float threshold but quantizes to 153 (25.46 -> 25), which the
    # firmware's `> 153` rejects; 0.2016 quantizes to 154 and passes.
    out = make_output((1, 30, 30, 20, 20, 0, 0.2005), (2, 90, 90, 20, 20, 0, 0.2016))
    assert [d.anchor for d in postprocess(out)] == [2, 1]
    assert [d.anchor for d in postprocess(out, firmware_quantized=True)] == [2]
    assert detpost.score_threshold_q(0.2) == 153
    # 0.5001 and 0.5003 share the uint8 score 192: the lower anchor wins in quantized mode.
    out = make_output((600, 100, 100, 30, 30, 1, 0.5003), (300, 101, 100, 30, 30, 1, 0.5001))
    assert postprocess(out)[0].anchor == 600
    q = postprocess(out, firmware_quantized=True)
    assert [d.anchor for d in q] == [300]
    assert q[0].confidence == pytest.approx(64 * 0.00787402, rel=1e-6)
    assert q[0].cx == pytest.approx(4.14939484 * 24, rel=1e-6)  # 101 px -> 24.34 -> 24


def test_mcl_rows_scale_y_to_the_192_row_image():
    d = Detection(class_id=10, confidence=0.5, cx=100, cy=128, w=40, h=64)
    rows = detpost.mcl_rows([d])
    assert rows.dtype == np.float32
    assert rows.tolist() == [[10, 80, 72, 120, 120, 0.5]]
    edge = Detection(class_id=2, confidence=0.25, cx=10.5, cy=20, w=41, h=30)
    ref = detpost.mcl_rows([edge], reference_integer=True)
    # left = int(-10) clamped to 0 after width = 41 was taken: x2 = 41, not 31.
    assert ref.tolist() == [[2, 0, 3, 41, 25, 0.25]]
    window = detpost.mcl_rows([d], x_scale=0.8, y_scale=0.8)
    assert np.allclose(window, [[10, 64, 76.8, 96, 128, 0.5]], rtol=0, atol=1e-5)
    row = detpost.mcl_detection_row([d, edge], 1234.0)
    assert row.shape == (62,) and row[0] == 1234 and row[1] == 2
    assert np.array_equal(row[2:8], rows[0]) and not row[14:].any()


def test_results_encoding_known_values():
    unit = float(detpost.BOX_SCALE_PX)  # the firmware's float32 constants, as float64
    conf_unit = float(detpost.CONFIDENCE_SCALE)
    d = Detection(7, conf_unit * 63.5, cx=unit * 10, cy=100.0, w=unit * 30.5, h=600)
    block = detpost.encode_results_boxes([d])
    assert block.dtype == np.int8 and block.shape == (5, 6)
    # 100 px = 24.1 units -> 24; exactly 30.5 units rounds half up -> 31 (gap_roundnorm);
    # 600 px saturates at 127; a confidence of exactly 63.5 units -> 64.
    assert block[0].tolist() == [10, 24, 31, 127, 64, 7]
    assert detpost.encode_results_boxes([Detection(0, 0.3, -unit * 2.5, 0, 0, 0)])[0, 0] == -2
    assert not block[1:].any()
    assert detpost.results_boxes_bytes([d]) == block.tobytes()
    with pytest.raises(ValueError):
        detpost.encode_results_boxes([d] * 6)
    with pytest.raises(ValueError):
        detpost.encode_results_boxes([Detection(1, float("nan"), 1, 2, 3, 4)])
    with pytest.raises(ValueError):
        detpost.encode_results_boxes([Detection(200, 0.5, 1, 2, 3, 4)])


@settings(max_examples=200, deadline=None)
@given(
    coords=st.lists(st.floats(-531.0, 526.0), min_size=4, max_size=4),
    score=st.floats(0.0, 1.0),
    cls=st.integers(0, 12),
)
def test_results_encoding_round_trip_within_quantization(coords, score, cls):
    d = Detection(cls, score, *coords)
    back = detpost.decode_results_boxes(detpost.encode_results_boxes([d]))
    half_box = float(detpost.BOX_SCALE_PX) / 2 + 1e-4
    half_conf = float(detpost.CONFIDENCE_SCALE) / 2 + 1e-6
    if score * 127 < 0.5:  # quantizes to value 0: reads back as an empty row
        assert back == []
        return
    (r,) = back
    assert r.class_id == cls
    assert abs(r.confidence - score) <= half_conf
    for got, want in zip((r.cx, r.cy, r.w, r.h), coords, strict=True):
        assert abs(got - want) <= half_box


def test_decode_results_boxes_inputs():
    block = np.zeros((5, 6), dtype=np.int8)
    block[2] = (10, 20, 5, 6, 40, 3)
    (d,) = detpost.decode_results_boxes(block.tobytes())
    assert d.class_id == 3 and d.cx == pytest.approx(41.4939484, rel=1e-6)
    assert d.confidence == pytest.approx(40 * 0.00787402, rel=1e-6)
    with pytest.raises(ValueError):
        detpost.decode_results_boxes(bytes(29))
    with pytest.raises(ValueError):
        detpost.decode_results_boxes(block.astype(np.int16))


def test_firmware_live_rows_reproduce_the_c():
    block = np.zeros((5, 6), dtype=np.int8)
    block[0] = (30, 20, 10, 4, 50, 10)
    block[1] = (5, 5, 5, 5, 127, 1)
    rows = detpost.firmware_live_rows(block, 1)
    assert rows.shape == (1, 6) and rows.dtype == np.float32
    s = np.float32(4.14939484)
    x, y, w, h = (s * np.float32(v) for v in (30, 20, 10, 4))
    # y1 is y - w/2 (the firmware's defect), and w, h stand where x2, y2 should be.
    assert rows[0].tolist() == [10.0, x - w / 2, y - w / 2, w, h, np.float32(0.00787402) * 50]


def test_results_frame_round_trip():
    spi = pytest.importorskip("protocol.spi")
    dets = [
        Detection(10, 0.3, 200.0, 110.0, 90.0, 220.0),
        Detection(7, 0.25, 190.0, 140.0, 55.0, 110.0),
    ]
    frame = detpost.to_results_frame(dets, (1.5, -2.0, 0.25))
    decoded = spi.decode_frame(frame.encode())
    assert isinstance(decoded, spi.ResultsFrame)
    assert detpost.from_results_frame(decoded) == detpost.decode_results_boxes(
        detpost.encode_results_boxes(dets)
    )
    assert decoded.encode()[2:32] == detpost.results_boxes_bytes(dets)
