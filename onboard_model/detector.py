"""The ground-side PicoYOLO detector: onnxruntime on the CPU, the GAP9's pre- and
post-processing (:mod:`onboard_model.imageprep`, :mod:`onboard_model.detpost`).

:class:`Detector` holds one inference session, created once. :class:`DetectorWorker` runs a
detector off the caller's thread with one frame in flight: frames offered while it is busy
are dropped and counted, never queued, so a slow inference cannot delay the caller.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

from onboard_model import detpost
from onboard_model.detpost import Detection
from onboard_model.imageprep import NET_SIZE, ImageError
from onboard_model.map import CLASS_NAMES

log = logging.getLogger(__name__)

DEFAULT_MODEL = "picoyolo.onnx"
_PIXEL_SCALE = np.float32(255.0)


def default_model_bytes() -> bytes:
    """The packaged PicoYOLO model (``onboard_model/data/picoyolo.onnx``)."""
    return resources.files("onboard_model").joinpath("data", DEFAULT_MODEL).read_bytes()


class Detector:
    """PicoYOLO (or a compatible ONNX detector) with the firmware's post-processing.

    ``model`` is a path, the model's bytes, or None for the packaged ``picoyolo.onnx``.
    ``threads`` sets onnxruntime's intra-op thread count (1 = the caller's thread only).
    The session is created here, once; :meth:`detect` may be called from any thread.
    """

    def __init__(
        self,
        model: str | Path | bytes | None = None,
        *,
        threads: int = 1,
        class_names: Sequence[str] = CLASS_NAMES,
        threshold: float = detpost.SCORE_THRESHOLD,
        iou_threshold: float = detpost.IOU_THRESHOLD,
        max_boxes: int = detpost.MAX_BOXES,
        firmware_quantized: bool = False,
    ) -> None:
        if threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        if model is None:
            source: bytes | str = default_model_bytes()
            self.model_name = DEFAULT_MODEL
        elif isinstance(model, bytes):
            source = model
            self.model_name = "<bytes>"
        else:
            source = str(model)
            self.model_name = Path(model).name
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        # With one thread the spinning pool threads would only steal CPU from everyone else.
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        self.session = ort.InferenceSession(source, opts, providers=["CPUExecutionProvider"])
        self.threads = threads
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        if len(inputs) != 1 or len(outputs) < 1:
            raise ValueError("the detector model must have one input and an output")
        self.input_name = inputs[0].name
        self.output_name = outputs[0].name
        shape = inputs[0].shape
        if len(shape) != 4 or shape[1] != 3 or shape[2] != NET_SIZE or shape[3] != NET_SIZE:
            raise ValueError(f"expected a [1, 3, 256, 256] input, the model has {shape}")
        out_shape = outputs[0].shape
        n_classes = out_shape[1] - 4 if isinstance(out_shape[1], int) else len(class_names)
        if n_classes != len(class_names):
            raise ValueError(f"the model has {n_classes} classes, {len(class_names)} names given")
        self.class_names: tuple[str, ...] = tuple(class_names)
        self.threshold = threshold
        self.iou_threshold = iou_threshold
        self.max_boxes = max_boxes
        self.firmware_quantized = firmware_quantized

    def infer(self, rgb: np.ndarray) -> np.ndarray:
        """Raw network output ``(4 + classes, anchors)`` float32 for a 256×256×3 uint8 RGB
        input (fed as pixel / 255, NCHW)."""
        rgb = np.asarray(rgb)
        if rgb.shape != (NET_SIZE, NET_SIZE, 3) or rgb.dtype != np.uint8:
            raise ImageError(
                f"network input must be uint8 (256, 256, 3) RGB, got {rgb.dtype} {rgb.shape}"
            )
        chw = rgb.transpose(2, 0, 1)[None].astype(np.float32)
        chw /= _PIXEL_SCALE
        return self.session.run([self.output_name], {self.input_name: chw})[0][0]

    def postprocess(self, output: np.ndarray, *, threshold: float | None = None) -> list[Detection]:
        return detpost.postprocess(
            output,
            threshold=self.threshold if threshold is None else threshold,
            iou_threshold=self.iou_threshold,
            max_boxes=self.max_boxes,
            firmware_quantized=self.firmware_quantized,
        )

    def detect(self, rgb: np.ndarray, *, threshold: float | None = None) -> list[Detection]:
        """Detections (at most ``max_boxes``, best first) in network-input pixels."""
        return self.postprocess(self.infer(rgb), threshold=threshold)

    def class_name(self, class_id: int) -> str:
        return self.class_names[class_id] if 0 <= class_id < len(self.class_names) else "?"


# --- off-thread worker -------------------------------------------------------------------------


@dataclass(frozen=True)
class DetectorResult:
    """One processed frame. ``error`` is set (and ``detections`` empty) if it failed."""

    tag: Any
    detections: tuple[Detection, ...]
    submitted_ns: int  # time.monotonic_ns() when the frame was accepted
    finished_ns: int
    error: BaseException | None = None

    @property
    def latency_ns(self) -> int:
        return self.finished_ns - self.submitted_ns


@dataclass
class WorkerStats:
    submitted: int = 0  # frames offered
    accepted: int = 0
    dropped: int = 0  # offered while a frame was in flight
    processed: int = 0
    errors: int = 0


@dataclass
class _Slot:
    frame: Any
    tag: Any
    submitted_ns: int


@dataclass
class DetectorWorker:
    """Runs ``detector`` on a background thread, one frame at a time.

    :meth:`submit` never blocks: it hands the frame over if the worker is idle, otherwise
    drops it and counts it. ``prepare`` (run on the worker thread) turns a submitted frame
    into the 256×256×3 network input; by default frames already are network inputs. Each
    frame's :class:`DetectorResult` goes to ``on_result``, called on the worker thread; an
    exception there is logged and does not stop the worker.
    """

    detector: Detector
    on_result: Callable[[DetectorResult], None]
    prepare: Callable[[Any], np.ndarray] | None = None
    name: str = "detector-worker"
    _lock: threading.Condition = field(default_factory=threading.Condition, init=False, repr=False)
    _slot: _Slot | None = field(default=None, init=False, repr=False)
    _busy: bool = field(default=False, init=False, repr=False)
    _stopping: bool = field(default=False, init=False, repr=False)
    _thread: threading.Thread | None = field(default=None, init=False, repr=False)
    _stats: WorkerStats = field(default_factory=WorkerStats, init=False, repr=False)

    def start(self) -> DetectorWorker:
        with self._lock:
            if self._thread is not None:
                raise RuntimeError("worker already started")
            self._stopping = False
            self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
            self._thread.start()
        return self

    def submit(self, frame: Any, tag: Any = None) -> bool:
        """Offer a frame; True if accepted, False if dropped because one is in flight."""
        now = time.monotonic_ns()
        with self._lock:
            if self._thread is None or self._stopping:
                raise RuntimeError("worker is not running")
            self._stats.submitted += 1
            if self._busy or self._slot is not None:
                self._stats.dropped += 1
                return False
            self._slot = _Slot(frame, tag, now)
            self._stats.accepted += 1
            self._lock.notify_all()
            return True

    @property
    def stats(self) -> WorkerStats:
        """A snapshot of the counters."""
        with self._lock:
            return WorkerStats(**vars(self._stats))

    @property
    def dropped(self) -> int:
        with self._lock:
            return self._stats.dropped

    @property
    def busy(self) -> bool:
        with self._lock:
            return self._busy or self._slot is not None

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Block until no frame is in flight; False on timeout."""
        with self._lock:
            return self._lock.wait_for(lambda: not self._busy and self._slot is None, timeout)

    def stop(self, timeout: float | None = 5.0) -> None:
        """Finish the frame in flight (if any), then end the thread."""
        with self._lock:
            thread = self._thread
            self._stopping = True
            self._lock.notify_all()
        if thread is not None:
            thread.join(timeout)
            if thread.is_alive():
                log.warning("%s did not stop within %.1f s", self.name, timeout or 0.0)
        with self._lock:
            self._thread = None

    def __enter__(self) -> DetectorWorker:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        while True:
            with self._lock:
                self._lock.wait_for(lambda: self._slot is not None or self._stopping)
                if self._slot is None:  # stopping and nothing left to do
                    return
                slot, self._slot, self._busy = self._slot, None, True
            error: BaseException | None = None
            detections: tuple[Detection, ...] = ()
            try:
                rgb = self.prepare(slot.frame) if self.prepare else slot.frame
                detections = tuple(self.detector.detect(rgb))
            except Exception as exc:  # a bad frame must not kill the worker
                error = exc
                log.warning("detector failed on frame %r: %s", slot.tag, exc)
            result = DetectorResult(
                slot.tag, detections, slot.submitted_ns, time.monotonic_ns(), error
            )
            try:
                self.on_result(result)
            except Exception:
                log.exception("detector result callback failed")
            with self._lock:
                self._stats.processed += 1
                if error is not None:
                    self._stats.errors += 1
                self._busy = False
                self._lock.notify_all()
