"""The ground-side detector in the bridge: camera images -> PicoYOLO -> the model's fuse step.

:class:`DetectorStage` is a core-loop processor. It takes the camera images the CPX decoder
produces (NINA streamer ``ImageBuffer``: raw Bayer 8/10-bit, JPEG, RGB888; stock AI-deck
``AideckImage``: raw Bayer 8-bit or JPEG), runs the detector (:mod:`onboard_model.detector`,
the GAP9's pre- and post-processing) and emits one :class:`GroundDetections` message per
inferred image, stamped with the *image's* host and device times (not the time inference
finished), so sinks record and publish it at the image's position in time.

Two ways to run, same messages:

* **threaded** (live sessions, the core loop runs on its own thread): images go to one
  :class:`~onboard_model.detector.DetectorWorker` thread; an image arriving while one is in
  flight is dropped and counted, never queued. The worker hands its result back with
  ``CoreLoop.post``, so the detections re-enter the loop in order with the decoded stream and
  the loop thread never waits for onnxruntime (ToF processing is never delayed by a slow
  frame).
* **synchronous** (replay, which drives ``CoreLoop.process`` directly and has no loop
  thread to read posted messages): each image is inferred inline and its detections follow
  it immediately. Nothing is dropped, and a replay gives the same decoded stream every time.

Fusion with ``--detector ground``: when a :class:`GroundDetections` message passes through
the loop, this stage calls ``ModelStage.fuse_detections(msg, rows, t_ms)`` with the MCL rows
of the boxes, and the model must then not fuse RESULTS boxes (``ModelConfig.fuse_results =
False``; :meth:`DetectorStages.model_config` sets it). ``onboard`` fuses RESULTS boxes (the
model's default), ``off`` fuses neither (ToF only).

Wiring (``groundstation run`` / ``replay``)::

    det = detector_stages(args, synchronous=is_replay)
    cfg.model = det.model_config(cfg.model)
    session = Session(cfg, sinks=det.sinks, processors=det.processors)
    det.attach(session.loop, session.model)

Geometry: the MCL's camera model is a 256x192 image of the full field of view. A raw Bayer
frame at least 512 columns wide is binned by the firmware's 512x512 window, so a network
pixel is 0.8 MCL pixels on both axes (``detpost.GAP9_WINDOW_TO_MCL_SCALE``); JPEG, RGB and
narrow raw frames are stretched from the full view, so x is kept and y scaled by 192/256.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from groundstation.messages import Decoded
from onboard_model import detpost
from onboard_model.detpost import Detection
from onboard_model.map import CLASS_NAMES
from protocol import aideck, streamer

if TYPE_CHECKING:  # onnxruntime is imported only when a detector is made
    from groundstation.core import CoreLoop
    from groundstation.model_stage import ModelConfig, ModelStage
    from onboard_model.detector import Detector, DetectorResult, DetectorWorker

log = logging.getLogger(__name__)

DETECTOR_MODES = ("ground", "onboard", "off")
MCL_W = float(detpost.MCL_IMAGE_WIDTH)
MCL_H = float(detpost.MCL_IMAGE_HEIGHT)
_LATENCY_WINDOW = 1024  # per-frame latencies kept for the summary's percentiles


@dataclass(frozen=True, eq=False)
class GroundDetections:
    """What the ground detector found in one camera image.

    ``detections`` are in 256x256 network-input pixels, best first (at most 5, like the
    GAP9); ``rows`` are the MCL's ``(n, 6)`` float32 fuse rows ``(class, x1, y1, x2, y2,
    confidence)`` in its 256x192 image (see the module doc for the scales). ``image_index``
    counts the images the stage saw (dropped ones included), ``frame_id`` / ``t_gap9_us``
    are the streamer image's (None for the stock AI-deck stream)."""

    detections: tuple[Detection, ...]
    rows: np.ndarray
    image_index: int
    frame_id: int | None
    t_gap9_us: int | None
    image_width: int
    image_height: int
    x_scale: float
    y_scale: float
    source: str = "ground"

    def class_name(self, class_id: int) -> str:
        return CLASS_NAMES[class_id] if 0 <= class_id < len(CLASS_NAMES) else str(class_id)


def is_camera_image(payload: object) -> bool:
    return isinstance(payload, streamer.ImageBuffer | aideck.AideckImage)


def image_geometry(payload: object) -> tuple[int, int, float, float]:
    """(width, height, x_scale, y_scale) of a camera image: how network-input pixels map to
    the MCL's 256x192 image for the way :func:`onboard_model.imageprep.network_input_from_image`
    prepares it (firmware window binning or a stretch of the full view)."""
    if isinstance(payload, streamer.ImageBuffer):
        w, h = payload.width, payload.height
        raw = payload.format == streamer.ImageFormat.RAW_BAYER_BGGR
    elif isinstance(payload, aideck.AideckImage):
        w, h = payload.header.width, payload.header.height
        raw = int(payload.header.format) != 1
    else:
        raise TypeError(f"not a camera image: {type(payload).__name__}")
    if raw and w >= 2 * detpost.NET_INPUT_SIZE:
        s = detpost.GAP9_WINDOW_TO_MCL_SCALE
        return w, h, s, s
    return w, h, 1.0, detpost.MCL_Y_SCALE


def fuse_rows(dets: tuple[Detection, ...], x_scale: float, y_scale: float) -> np.ndarray:
    """MCL rows of ``dets``, clipped to the 256x192 image (a binned window's boxes can reach
    y 205). Like the mock's GAP9, boxes touching both the right and bottom edges are kept
    off the cell past the firmware's range grid (``compute_average_range`` reads one past
    it for x2 >= 236 and y2 >= 189)."""
    rows = detpost.mcl_rows(dets, x_scale=x_scale, y_scale=y_scale)
    if rows.shape[0] == 0:
        return rows
    rows[:, 1:5] = np.clip(rows[:, 1:5], 0.0, [MCL_W, MCL_H, MCL_W, MCL_H])
    edge = rows[:, 3] >= 236.0
    rows[edge, 4] = np.minimum(rows[edge, 4], 188.5)
    rows[edge, 2] = np.minimum(rows[edge, 2], rows[edge, 4])
    return rows


@dataclass
class _Frame:
    msg: Decoded
    index: int
    seen_ns: int
    geometry: tuple[int, int, float, float]


@dataclass
class DetectorCounters:
    frames_in: int = 0  # camera images seen
    submitted: int = 0  # handed to the detector
    dropped: int = 0  # arrived while a frame was in flight (threaded mode)
    inferred: int = 0  # detector runs that produced a result
    errors: int = 0  # images the detector could not read (bad size, corrupt JPEG...)
    boxes: int = 0  # boxes in all results
    fused: int = 0  # results handed to the model's fuse step
    post_failures: int = 0  # results that could not be posted (no loop attached)


class DetectorStage:
    """Core-loop processor running the ground detector on camera images (module doc).

    ``detector`` is an :class:`onboard_model.detector.Detector` (made lazily with
    ``threads`` intra-op threads and ``model`` if None). ``model`` is the session's
    :class:`ModelStage` (None: detections are only recorded/published), ``fuse`` whether to
    feed it. ``post`` is ``CoreLoop.post`` for threaded mode (:meth:`attach` sets both later).
    """

    def __init__(
        self,
        detector: Detector | None = None,
        *,
        model: ModelStage | None = None,
        post: Callable[[Decoded], None] | None = None,
        synchronous: bool = False,
        fuse: bool = True,
        threads: int = 1,
        model_path: str | None = None,
    ) -> None:
        if threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        if detector is None:
            from onboard_model.detector import Detector

            detector = Detector(model_path, threads=threads)
        self.detector = detector
        self.model = model
        self.post = post
        self.synchronous = synchronous
        self.fuse = fuse
        self.counters = DetectorCounters()
        self._lock = threading.Lock()
        self._worker: DetectorWorker | None = None
        self._pending: dict[int, int] = {}  # image_index -> monotonic ns it was seen
        self._latency_ns: deque[int] = deque(maxlen=_LATENCY_WINDOW)  # seen -> back in loop
        self._infer_ns: deque[int] = deque(maxlen=_LATENCY_WINDOW)  # worker: prep+detect
        self._images = 0

    def attach(self, loop: CoreLoop | None = None, model: ModelStage | None = None) -> None:
        """Bind the session's loop (its ``post``) and model once the Session made them."""
        if loop is not None:
            self.post = loop.post
        if model is not None:
            self.model = model

    # processor ----------------------------------------------------------------------------
    def on_message(self, msg: Decoded) -> list[Decoded]:
        p = msg.payload
        if is_camera_image(p):
            return self._on_image(msg)
        if isinstance(p, GroundDetections) and p.source == "ground":
            return self._on_detections(msg, p)
        return []

    def _on_image(self, msg: Decoded) -> list[Decoded]:
        now = time.monotonic_ns()
        index = self._images
        self._images += 1
        with self._lock:
            self.counters.frames_in += 1
        try:
            geometry = image_geometry(msg.payload)
        except TypeError:
            return []
        frame = _Frame(msg, index, now, geometry)
        if self.synchronous:
            return self._run_inline(frame)
        worker = self._ensure_worker()
        if worker.submit(msg.payload, frame):
            with self._lock:
                self.counters.submitted += 1
                self._pending[index] = now
        else:
            with self._lock:
                self.counters.dropped += 1
        return []

    def _run_inline(self, frame: _Frame) -> list[Decoded]:
        from onboard_model.imageprep import network_input_from_image

        with self._lock:
            self.counters.submitted += 1
        t0 = time.monotonic_ns()
        try:
            dets = tuple(self.detector.detect(network_input_from_image(frame.msg.payload)))
        except Exception as exc:  # noqa: BLE001 - a bad image must not stop the loop
            self._count_error(frame, exc)
            return []
        self._infer_ns.append(time.monotonic_ns() - t0)
        out = self._message(frame, dets)
        with self._lock:
            self._latency_ns.append(time.monotonic_ns() - frame.seen_ns)
        return [out, *self._fuse(out)]

    def _ensure_worker(self) -> DetectorWorker:
        if self._worker is None:
            from onboard_model.detector import DetectorWorker
            from onboard_model.imageprep import network_input_from_image

            self._worker = DetectorWorker(
                self.detector, self._on_result, prepare=network_input_from_image
            ).start()
        return self._worker

    def _on_result(self, result: DetectorResult) -> None:
        """Worker thread: turn a result into a message and post it to the loop."""
        frame: _Frame = result.tag
        if result.error is not None:
            self._count_error(frame, result.error)
            with self._lock:
                self._pending.pop(frame.index, None)
            return
        self._infer_ns.append(result.latency_ns)
        out = self._message(frame, result.detections)
        if self.post is None:
            with self._lock:
                self.counters.post_failures += 1
                self._pending.pop(frame.index, None)
            log.warning("ground detections made with no core loop attached (dropped)")
            return
        self.post(out)

    def _message(self, frame: _Frame, dets: tuple[Detection, ...]) -> Decoded:
        w, h, sx, sy = frame.geometry
        p = frame.msg.payload
        frame_id = p.frame_id if isinstance(p, streamer.ImageBuffer) else None
        t_gap9 = p.t_gap9_us if isinstance(p, streamer.ImageBuffer) else None
        payload = GroundDetections(
            dets, fuse_rows(dets, sx, sy), frame.index, frame_id, t_gap9, w, h, sx, sy
        )
        with self._lock:
            self.counters.inferred += 1
            self.counters.boxes += len(dets)
        m = frame.msg
        return Decoded(m.t_host_ns, m.link, payload, m.t_device_host_ns, m.tick_ms, "detector")

    def _count_error(self, frame: _Frame, exc: BaseException) -> None:
        with self._lock:
            self.counters.errors += 1
            first = self.counters.errors == 1
        if first:
            log.warning("ground detector failed on image %d: %s (logged once)", frame.index, exc)

    def _on_detections(self, msg: Decoded, p: GroundDetections) -> list[Decoded]:
        """A posted result back in the loop (threaded mode): fuse it here, in stream order."""
        with self._lock:
            seen = self._pending.pop(p.image_index, None)
            if seen is not None:
                self._latency_ns.append(time.monotonic_ns() - seen)
        return self._fuse(msg)

    def _fuse(self, msg: Decoded) -> list[Decoded]:
        p = msg.payload
        assert isinstance(p, GroundDetections)
        if not self.fuse or self.model is None:
            return []
        with self._lock:
            self.counters.fused += 1
        # The MCL only keeps t_ms as the time of the last camera result; the image carries
        # no STM32 tick, so use the tick of the ToF grid it is fused with.
        t_ms = msg.tick_ms
        if t_ms is None:
            t_ms = getattr(self.model.mcl, "last_tof_tick_ms", 0) or 0
        return self.model.fuse_detections(msg, p.rows, float(t_ms))

    # lifecycle ----------------------------------------------------------------------------
    def wait_idle(self, timeout: float | None = None) -> bool:
        """True once no frame is in flight (threaded mode; always True otherwise)."""
        return self._worker.wait_idle(timeout) if self._worker is not None else True

    @property
    def busy(self) -> bool:
        return self._worker.busy if self._worker is not None else False

    def stop(self, timeout: float | None = 5.0) -> None:
        """Finish the frame in flight and end the worker thread (idempotent)."""
        worker, self._worker = self._worker, None
        if worker is not None:
            worker.stop(timeout)

    def summary(self) -> dict[str, object]:
        """Counters and latencies (ms; ``latency`` is image seen by the loop -> detections
        back in the loop, ``inference`` is pre-processing + network + post-processing)."""
        with self._lock:
            c = vars(self.counters).copy()
            lat = np.array(self._latency_ns, dtype=np.float64) / 1e6
            inf = np.array(self._infer_ns, dtype=np.float64) / 1e6
        out: dict[str, object] = {"mode": "synchronous" if self.synchronous else "threaded", **c}
        for name, a in (("latency_ms", lat), ("inference_ms", inf)):
            if a.size:
                out[name] = {
                    "median": round(float(np.median(a)), 3),
                    "p90": round(float(np.percentile(a, 90)), 3),
                    "max": round(float(a.max()), 3),
                    "n": int(a.size),
                }
        return out


class _StopOnClose:
    """A sink whose ``close`` (the core loop's stop) ends the detector's worker thread."""

    def __init__(self, stage: DetectorStage) -> None:
        self.stage = stage

    def on_raw(self, pkt: object) -> None:
        pass

    def on_message(self, msg: Decoded) -> None:
        pass

    def close(self) -> None:
        self.stage.stop()


@dataclass
class DetectorStages:
    """What a Session needs for one ``--detector`` choice (see the module doc's wiring)."""

    mode: str
    stage: DetectorStage | None = None
    processors: list[Any] = field(default_factory=list)
    sinks: list[Any] = field(default_factory=list)

    def model_config(self, config: ModelConfig | None) -> ModelConfig | None:
        """``config`` with ``fuse_results`` set for the mode: only ``onboard`` fuses RESULTS
        boxes (None stays None: no model)."""
        if config is None:
            return None
        return replace(config, fuse_results=self.mode == "onboard")

    def attach(self, loop: CoreLoop, model: ModelStage | None) -> None:
        if self.stage is not None:
            self.stage.attach(loop, model)

    def summary(self) -> dict[str, object] | None:
        return self.stage.summary() if self.stage is not None else None


def add_detector_arguments(parser: argparse.ArgumentParser) -> None:
    """``--detector ground|onboard|off`` (default onboard), ``--detector-threads N`` and
    ``--detector-model M.onnx``."""
    parser.add_argument(
        "--detector",
        choices=DETECTOR_MODES,
        default="onboard",
        help="what feeds the model's camera fuse: the drone's RESULTS boxes (onboard, the "
        "default), PicoYOLO on the received images (ground), or nothing (off)",
    )
    parser.add_argument(
        "--detector-threads",
        type=int,
        default=1,
        metavar="N",
        help="onnxruntime threads of the ground detector (default 1)",
    )
    parser.add_argument(
        "--detector-model",
        metavar="M.onnx",
        default=None,
        help="ONNX detector for --detector ground (default: the packaged picoyolo.onnx)",
    )


def detector_stages(
    args: argparse.Namespace,
    model: ModelStage | None = None,
    *,
    synchronous: bool = False,
    detector: Detector | None = None,
) -> DetectorStages:
    """The processors and sinks for ``args.detector`` (from :func:`add_detector_arguments`).

    ``model`` may be given now or bound later with :meth:`DetectorStages.attach` (the
    Session makes its ModelStage and loop itself). ``synchronous=True`` for replay (no loop
    thread: inference inline, nothing dropped). ``ground`` gives one :class:`DetectorStage`
    in ``processors`` and a sink that stops its worker when the loop stops; the other modes
    give nothing. Raises SystemExit on a bad ``--detector-threads``.
    """
    mode = getattr(args, "detector", "onboard") or "onboard"
    if mode not in DETECTOR_MODES:
        raise SystemExit(f"--detector must be one of {', '.join(DETECTOR_MODES)}")
    if mode != "ground":
        return DetectorStages(mode)
    threads = getattr(args, "detector_threads", None)
    threads = 1 if threads is None else int(threads)
    if threads < 1:
        raise SystemExit("--detector-threads must be at least 1")
    stage = DetectorStage(
        detector,
        model=model,
        synchronous=synchronous,
        threads=threads,
        model_path=getattr(args, "detector_model", None),
    )
    return DetectorStages(mode, stage, [stage], [_StopOnClose(stage)])
