"""DetectorStage with a real onnxruntime detector: off-thread inference, drops, the fuse."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from groundstation.core import CoreLoop
from groundstation.detector_stage import (
    DetectorStage,
    GroundDetections,
    add_detector_arguments,
    detector_stages,
    fuse_rows,
    image_geometry,
)
from groundstation.messages import Decoded, ModelPose, OnboardPose, Status
from groundstation.model_stage import ModelConfig, ModelStage
from groundstation.packets import Link
from onboard_model import detpost
from onboard_model.map import SemanticMap
from protocol import aideck, spi, streamer

from .conftest import BlockingDetector, ListSink, image_msg, sample_image, wait_for

pytestmark = pytest.mark.timeout(60)


class SpyModel:
    """A real ModelStage that records what reaches its fuse step."""

    def __init__(self, fuse_results: bool = False) -> None:
        cfg = ModelConfig(particle_num=256, fuse_results=fuse_results)
        self.stage = ModelStage.create(SemanticMap.lab(), cfg)
        self.fused: list[tuple[np.ndarray, float]] = []
        self.mcl = self.stage.mcl

    def fuse_detections(self, msg: Decoded, rows: np.ndarray, t_ms: float) -> list[Decoded]:
        self.fused.append((np.array(rows), t_ms))
        return self.stage.fuse_detections(msg, rows, t_ms)

    def on_message(self, msg: Decoded) -> list[Decoded]:
        return self.stage.on_message(msg)


def _tof(tick: int = 100) -> Decoded:
    odo = spi.Odometry(0.0, 0.0, 0.9, 0.0, 0.0, 0.0)
    frame = spi.TofMeasurementFrame(tick, odo, tuple([1500] * 88))
    return Decoded(0, Link.CRTP, frame, None, tick, "appchannel")


def test_a_busy_worker_drops_frames_and_never_blocks_the_loop(detector):
    blocking = BlockingDetector(detector)
    stage = DetectorStage(blocking)  # type: ignore[arg-type]
    sink = ListSink()
    loop = CoreLoop([sink], processors=[stage])
    stage.attach(loop)
    loop.start()
    try:
        loop.post(image_msg(1))
        assert blocking.entered.wait(10.0)  # frame 1 is in flight, held in the detector
        for k in range(2, 7):
            loop.post(image_msg(k))
        loop.post(Decoded(0, Link.CRTP, Status({"marker": 1})))
        # the loop thread went on past all five images while the worker was stuck
        assert sink.wait(lambda s: s.of(Status), 10.0)
        assert stage.busy and not sink.of(GroundDetections)
        c = stage.counters
        assert (c.frames_in, c.submitted, c.dropped, c.inferred) == (6, 1, 5, 0)
        blocking.release.set()
        assert sink.wait(lambda s: s.of(GroundDetections), 10.0)
        assert stage.wait_idle(10.0)
        # the worker is free again: the next frame is inferred, not dropped
        loop.post(image_msg(7))
        assert sink.wait(lambda s: len(s.of(GroundDetections)) == 2, 10.0)
    finally:
        blocking.release.set()
        loop.stop()
        stage.stop()
    assert blocking.calls == 2
    dets = sink.of(GroundDetections)
    assert [m.payload.frame_id for m in dets] == [1, 7]
    assert [m.payload.image_index for m in dets] == [0, 6]
    s = stage.summary()
    assert (s["frames_in"], s["dropped"], s["inferred"]) == (7, 5, 2)
    assert s["boxes"] == 10 and s["latency_ms"]["n"] == 2


def test_posted_detections_keep_the_images_stamps_and_reach_the_fuse(detector):
    model = SpyModel()
    stage = DetectorStage(detector, model=model.stage)  # type: ignore[arg-type]
    stage.model = model  # type: ignore[assignment] - the spy around the real stage
    sink = ListSink()
    loop = CoreLoop([sink], processors=[model, stage])
    stage.attach(loop)
    loop.start()
    try:
        loop.post(_tof(100))
        img = image_msg(3, t_ns=123_456_789)
        loop.post(img)
        assert sink.wait(lambda s: s.of(ModelPose) and s.of(GroundDetections), 10.0)
    finally:
        loop.stop()
        stage.stop()
    (det,) = sink.of(GroundDetections)
    assert det.t_host_ns == img.t_host_ns and det.t_device_host_ns == img.t_device_host_ns
    assert det.link == Link.CPX and det.via == "detector"
    p = det.payload
    assert (p.frame_id, p.t_gap9_us, p.x_scale, p.y_scale) == (3, 1_600_000, 1.0, 0.75)
    assert {d.class_id for d in p.detections} >= {7, 10}  # drawers and a chair
    ((rows, t_ms),) = model.fused
    assert np.array_equal(rows, p.rows) and t_ms == 100.0  # the ToF grid's tick
    assert np.array_equal(rows, fuse_rows(p.detections, 1.0, 0.75))
    assert rows.shape == (len(p.detections), 6)
    # the fuse's pose comes after the detections, stamped like them
    order = [type(m.payload) for m in sink.messages]
    assert order.index(GroundDetections) < len(order) - 1 - order[::-1].index(ModelPose)
    assert stage.counters.fused == 1


def test_synchronous_mode_fuses_inline_and_is_repeatable(detector):
    outs = []
    for _ in range(2):
        model = SpyModel()
        stage = DetectorStage(detector, model=model, synchronous=True)  # type: ignore[arg-type]
        model.on_message(_tof(100))
        out = stage.on_message(image_msg(1, t_ns=5))
        assert isinstance(out[0].payload, GroundDetections)
        assert any(isinstance(m.payload, ModelPose) for m in out[1:])
        assert len(model.fused) == 1
        outs.append(out)
    a, b = (o[0].payload for o in outs)
    assert a.detections == b.detections and np.array_equal(a.rows, b.rows)
    assert outs[0][1].payload == outs[1][1].payload  # the same fused pose


def test_unreadable_images_are_counted_not_fatal(detector):
    stage = DetectorStage(detector, synchronous=True)
    bad = streamer.ImageBuffer(64, 48, 1, streamer.ImageFormat.JPEG, 1, 0, 0, 0, b"\xff\xd8no")
    assert stage.on_message(Decoded(0, Link.CPX, bad)) == []
    assert stage.counters.errors == 1 and stage.counters.inferred == 0
    # threaded: the worker survives the bad frame and infers the next one
    sink = ListSink()
    threaded = DetectorStage(detector)
    loop = CoreLoop([sink], processors=[threaded])
    threaded.attach(loop)
    loop.start()
    try:
        loop.post(Decoded(0, Link.CPX, bad))
        assert threaded.wait_idle(10.0)
        assert wait_for(lambda: threaded.counters.errors == 1)
        loop.post(image_msg(2))
        assert sink.wait(lambda s: s.of(GroundDetections), 10.0)
    finally:
        loop.stop()
        threaded.stop()


def test_geometry_follows_how_the_image_is_prepared():
    vga = streamer.ImageBuffer(640, 480, 2, streamer.ImageFormat.RAW_BAYER_BGGR, 0, 0, 0, 0,
                               bytes(640 * 480 * 2))  # fmt: skip
    s = detpost.GAP9_WINDOW_TO_MCL_SCALE
    assert image_geometry(vga) == (640, 480, s, s)  # the firmware's 512x512 window
    assert image_geometry(sample_image()) == (256, 256, 1.0, 0.75)  # stretched full view
    hdr = aideck.AideckImageHeader(324, 244, 1, aideck.AideckFormat.RAW, 324 * 244)
    assert image_geometry(aideck.AideckImage(hdr, bytes(324 * 244))) == (324, 244, 1.0, 0.75)
    jpg = aideck.AideckImageHeader(640, 480, 1, aideck.AideckFormat.JPEG, 10)
    assert image_geometry(aideck.AideckImage(jpg, bytes(10)))[2:] == (1.0, 0.75)


def test_fuse_rows_stay_inside_the_mcl_image():
    d = detpost.Detection(4, 0.5, cx=200.0, cy=220.0, w=120.0, h=60.0)
    (row,) = fuse_rows((d,), 1.0, 0.8)  # x2 260 and y2 200 before clipping
    assert row[3] == 256.0 and row[4] <= 188.5 and row[2] <= row[4]
    assert fuse_rows((), 1.0, 0.75).shape == (0, 6)


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_detector_arguments(p)
    return p.parse_args(list(argv))


def test_arguments_and_stages_per_mode(detector):
    assert _args().detector == "onboard" and _args().detector_threads == 1
    base = ModelConfig(particle_num=64)
    for mode, fuse in (("onboard", True), ("off", False)):
        st = detector_stages(_args("--detector", mode))
        assert st.stage is None and st.processors == [] and st.sinks == []
        assert st.model_config(base).fuse_results is fuse
    st = detector_stages(_args("--detector", "ground", "--detector-threads", "2"), synchronous=True)
    assert isinstance(st.stage, DetectorStage) and st.processors == [st.stage]
    assert st.stage.synchronous and st.stage.detector.threads == 2
    assert st.model_config(base).fuse_results is False and st.model_config(None) is None
    with pytest.raises(SystemExit):
        detector_stages(_args("--detector", "ground", "--detector-threads", "0"))
    # the stop sink ends the worker thread when the loop stops
    st = detector_stages(_args("--detector", "ground"), detector=detector)
    loop = CoreLoop(st.sinks, processors=st.processors)
    st.attach(loop, None)
    loop.start()
    loop.post(image_msg(1))
    assert st.stage is not None
    assert wait_for(lambda: st.stage.counters.submitted == 1)
    loop.stop()
    assert st.stage._worker is None and not st.stage.busy


def test_with_ground_detections_the_model_does_not_fuse_results_boxes():
    frame = spi.ResultsFrame(
        boxes=(spi.Box(30, 25, 10, 20, 100, 7),) + (spi.Box(0, 0, 0, 0, 0, 0),) * 4,
        pose=spi.Pose(0.0, 0.0, 0.0),
    )
    msg = Decoded(0, Link.CRTP, frame, None, None, "appchannel")
    for fuse_results, poses in ((True, 1), (False, 0)):
        model = ModelStage.create(SemanticMap.lab(), ModelConfig(256, fuse_results=fuse_results))
        model.on_message(_tof(100))
        out = model.on_message(msg)
        assert sum(isinstance(m.payload, ModelPose) for m in out) == poses
        assert any(isinstance(m.payload, OnboardPose) for m in out)  # still compared
