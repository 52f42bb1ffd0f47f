"""The onnxruntime detector on the real sample frame, and the off-thread worker."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from onboard_model import detpost
from onboard_model.detector import Detector, DetectorResult, DetectorWorker
from onboard_model.imageprep import ImageError, bin_bayer_bggr, load_network_input

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample_gap9_input_256x256_rgb.bin"
CHAIR, DRAWERS = 10, 7


@pytest.fixture(scope="module")
def detector() -> Detector:
    return Detector()


@pytest.fixture(scope="module")
def sample() -> np.ndarray:
    return load_network_input(SAMPLE, "gap9-rgb")


def remosaic(rgb: np.ndarray, rows: int = 512) -> np.ndarray:
    """A BGGR frame (640 wide) whose firmware binning is ``rgb`` again: every 2×2 block holds
    the pixel's 8-bit values shifted up to 10 bits, plus low bits the binning must drop."""
    frame = np.zeros((rows, 640), dtype=np.uint16)
    r, g, b = (rgb[..., k].astype(np.uint16) << 2 for k in range(3))
    n = min(rows // 2, 256)
    frame[0 : 2 * n : 2, 0:512:2] = b[:n] | 1
    frame[0 : 2 * n : 2, 1:512:2] = g[:n] | 3
    frame[1 : 2 * n : 2, 0:512:2] = g[:n] | 2
    frame[1 : 2 * n : 2, 1:512:2] = r[:n] | 3
    return frame


def test_sample_frame_yields_chair_and_drawers(detector: Detector, sample: np.ndarray):
    dets = detector.detect(sample)
    classes = {d.class_id for d in dets}
    assert {CHAIR, DRAWERS} <= classes
    assert 1 <= len(dets) <= detpost.MAX_BOXES
    assert all(d.confidence > 0.2 for d in dets)
    assert [d.confidence for d in dets] == sorted((d.confidence for d in dets), reverse=True)
    # The README's numbers for this frame: drawers ≈ 0.32, chair ≈ 0.30.
    best = {c: max(d.confidence for d in dets if d.class_id == c) for c in (CHAIR, DRAWERS)}
    assert best[DRAWERS] == pytest.approx(0.32, abs=0.01)
    assert best[CHAIR] == pytest.approx(0.30, abs=0.01)
    assert detector.class_name(CHAIR) == "chair" and detector.class_name(DRAWERS) == "drawers"


def test_raw_output_shape_and_pixel_scaling(detector: Detector, sample: np.ndarray):
    out = detector.infer(sample)
    assert out.shape == (17, detpost.NUM_ANCHORS) and out.dtype == np.float32
    # Fed as pixel / 255 in NCHW: the same as running the session by hand.
    manual = detector.session.run(
        None, {detector.input_name: (sample.transpose(2, 0, 1)[None] / 255.0).astype(np.float32)}
    )[0][0]
    assert np.allclose(out, manual, atol=1e-5)


def test_firmware_quantized_mode_and_threshold_override(detector: Detector, sample: np.ndarray):
    q = Detector(firmware_quantized=True).detect(sample)
    assert {CHAIR, DRAWERS} <= {d.class_id for d in q}
    assert all(
        (d.confidence / 0.00787402) == pytest.approx(round(d.confidence / 0.00787402)) for d in q
    )
    assert detector.detect(sample, threshold=0.9) == []


def test_bayer_path_feeds_the_same_network_input(detector: Detector, sample: np.ndarray):
    frame = remosaic(sample)
    binned = bin_bayer_bggr(frame, firmware_aliasing=False)
    assert np.array_equal(binned, sample)
    aliased = bin_bayer_bggr(frame)
    assert np.array_equal(aliased[1:], sample[1:])
    dets = detector.detect(aliased)
    assert {CHAIR, DRAWERS} <= {d.class_id for d in dets}
    # A VGA frame has no rows 480..511: the bottom 16 output rows go black.
    vga = bin_bayer_bggr(remosaic(sample, rows=480))
    assert (vga[240:] == 0).all() and np.array_equal(vga[1:240], sample[1:240])


def test_session_options_and_class_names():
    two = Detector(threads=2)
    assert two.session.get_session_options().intra_op_num_threads == 2
    assert two.session.get_providers() == ["CPUExecutionProvider"]
    assert len(two.class_names) == 13 and two.class_names[10] == "chair"
    with pytest.raises(ValueError):
        Detector(threads=0)
    with pytest.raises(ValueError):
        Detector(class_names=("a", "b"))


def test_model_from_path_and_bad_input(detector: Detector, sample: np.ndarray):
    from onboard_model import detector as detector_module

    path = Path(detector_module.__file__).parent / "data" / "picoyolo.onnx"
    by_path = Detector(path)
    assert by_path.model_name == "picoyolo.onnx"
    assert by_path.detect(sample) == detector.detect(sample)
    with pytest.raises(ImageError):
        detector.infer(sample[:128])
    with pytest.raises(ImageError):
        detector.infer(sample.astype(np.float32))


# --- DetectorWorker ----------------------------------------------------------------------------


def test_worker_drops_and_counts_frames_while_busy(detector: Detector, sample: np.ndarray):
    entered, release = threading.Event(), threading.Event()
    results: list[DetectorResult] = []
    got = threading.Event()

    def prepare(frame: np.ndarray) -> np.ndarray:
        entered.set()
        assert release.wait(10)
        return frame

    def on_result(r: DetectorResult) -> None:
        results.append(r)
        got.set()

    with DetectorWorker(detector, on_result, prepare=prepare) as worker:
        assert worker.submit(sample, tag="first")
        assert entered.wait(10)  # the worker holds the first frame
        assert worker.busy
        assert [worker.submit(sample, tag=i) for i in range(3)] == [False] * 3
        assert worker.dropped == 3
        release.set()
        assert got.wait(10) and worker.wait_idle(10)
        assert [r.tag for r in results] == ["first"]
        assert {CHAIR, DRAWERS} <= {d.class_id for d in results[0].detections}
        assert results[0].error is None and results[0].latency_ns > 0
        # Idle again: the next frame is accepted.
        got.clear()
        assert worker.submit(sample, tag="second")
        assert got.wait(10) and worker.wait_idle(10)
        stats = worker.stats
    assert (stats.submitted, stats.accepted, stats.dropped, stats.processed) == (5, 2, 3, 2)
    assert [r.tag for r in results] == ["first", "second"]
    with pytest.raises(RuntimeError):
        worker.submit(sample)


def test_worker_survives_bad_frames_and_callback_errors(detector: Detector, sample: np.ndarray):
    results: list[DetectorResult] = []
    calls = 0

    def on_result(r: DetectorResult) -> None:
        nonlocal calls
        calls += 1
        results.append(r)
        if calls == 2:
            raise RuntimeError("callback bug")

    worker = DetectorWorker(detector, on_result).start()
    try:
        assert worker.submit(np.zeros((3, 3), dtype=np.uint8), tag="bad")
        assert worker.wait_idle(10)
        assert worker.submit(sample, tag="raises-in-callback")
        assert worker.wait_idle(10)
        assert worker.submit(sample, tag="after")
        assert worker.wait_idle(10)
    finally:
        worker.stop()
    assert [r.tag for r in results] == ["bad", "raises-in-callback", "after"]
    assert isinstance(results[0].error, ImageError) and results[0].detections == ()
    assert results[2].error is None and results[2].detections
    assert worker.stats.errors == 1 and worker.stats.processed == 3


def test_worker_stop_finishes_the_frame_in_flight(detector: Detector, sample: np.ndarray):
    results: list[DetectorResult] = []
    worker = DetectorWorker(detector, results.append).start()
    assert worker.submit(sample, tag=1)
    worker.stop()
    assert [r.tag for r in results] == [1] and results[0].detections
    with pytest.raises(RuntimeError):
        worker.submit(sample)
    # It can be started again after a stop.
    worker.start()
    assert worker.submit(sample, tag=2)
    worker.stop()
    assert [r.tag for r in results] == [1, 2]
