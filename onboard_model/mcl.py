"""The onboard MCL filter (``OnboardMcl``) with its two drivers over the same kernels.

* ``offline(inputs)`` reproduces the firmware's file-driven loop ``test_sequential_from_file``
  (sequential build, FORMAT.md §6) and yields every event: init, predict, correct, fuse,
  resample. It is golden-checked against the C traces event by event.
* ``on_tof`` / ``on_detections`` are the live driver: one call per TOF_MEASUREMENT frame and
  per camera result, as ``update_tof_async`` / ``update_camera_async`` in smcl.c. Two
  profiles (DESIGN 6): ``intended`` applies the offline loop's semantics frame by frame,
  ``deployed`` reproduces the published live path with its defects (docs/firmware-defects.md).

How a live stream maps onto the offline loop (docs/onboard-model.md): feeding the offline rows
as ToF frames in row order (ranges in whole millimetres, odometry x, y, z, roll, pitch, yaw)
and each detection row right after the ToF frame of the row at which the offline loop fuses
it (``offline_schedule``) reproduces the offline events exactly in the ``intended`` profile.
"""

from __future__ import annotations

import copy
import hashlib
import math
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from . import kernels as K
from .kernels import F32, MclConstants

__all__ = [
    "Event",
    "RowLog",
    "EVENT_KINDS",
    "PROFILES",
    "OnboardMcl",
    "offline_schedule",
    "live_frames",
    "LiveFrame",
    "detection_rows_from_results",
    "particles_sha256",
    "RESULTS_BOX_SCALE",
    "RESULTS_CONF_SCALE",
]

#: Event kinds in the order of the trace legend (FORMAT.md §5: 0 init ... 4 resample).
EVENT_KINDS: tuple[str, ...] = ("init", "predict", "correct", "fuse", "resample")
PROFILES: tuple[str, ...] = ("intended", "deployed")

#: postprocess() in smcl.c: box fields are int8 network outputs times this (256-px input).
RESULTS_BOX_SCALE = F32(4.14939484)
#: ... and the confidence is (score - 128) times this.
RESULTS_CONF_SCALE = F32(0.00787402)

_INF = F32(np.inf)
_MM_PER_M = F32(1000.0)


def particles_sha256(particles: np.ndarray) -> str:
    """FORMAT.md §5 hash: N records of four little-endian binary32 (x, y, theta, w)."""
    return hashlib.sha256(np.ascontiguousarray(particles, dtype="<f4").tobytes()).hexdigest()


@dataclass(frozen=True)
class Event:
    """One filter event, as in the golden traces (FORMAT.md §5).

    ``prediction`` and ``cmd`` hold binary32 values (as Python floats, exactly). ``aux`` is the
    masked count for a correct, detNum for a fuse, the swapped flag for a resample, else 0.
    The particle array after the event is kept as a private snapshot; ``sha256()`` hashes it
    only when asked.
    """

    kind: str
    row: int
    det_row: int
    rng: int
    prediction: tuple[float, float, float] | None
    cmd: tuple[float, float, float] | None
    aux: int
    _particles: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def kind_index(self) -> int:
        return EVENT_KINDS.index(self.kind)

    @property
    def particles(self) -> np.ndarray:
        """The (N, 4) float32 particle array right after the event (read-only copy)."""
        if self._particles is None:
            raise ValueError("this event carries no particle snapshot")
        view = self._particles.view()
        view.flags.writeable = False
        return view

    def sha256(self) -> str:
        """FORMAT.md §5 hash of the particles after the event (computed on each call)."""
        return particles_sha256(self.particles)


def _f32_tuple(values) -> tuple[float, float, float]:
    return tuple(float(F32(v)) for v in values)  # type: ignore[return-value]


def detection_rows_from_results(boxes, profile: str = "intended") -> np.ndarray:
    """Fuse slots (class, a, b, c, d, conf) from RESULTS boxes, as the GAP9 computes them.

    ``boxes`` is (k, 6) int8 in the RESULTS frame order (x, y, w, h, confidence, class), x and
    y the box centre, all in units of RESULTS_BOX_SCALE px. In the ``deployed`` profile the
    slots are what postprocess() writes, (x - w/2, y - w/2, w, h), which fuse then reads as
    (x1, y1, x2, y2); in ``intended`` they are the box corners (x - w/2, y - h/2, x + w/2,
    y + h/2).
    """
    b = np.asarray(boxes, dtype=np.int8).reshape(-1, 6).astype(F32)
    x, y, w, h = (RESULTS_BOX_SCALE * b[:, i] for i in range(4))
    conf = RESULTS_CONF_SCALE * b[:, 4]
    cls = b[:, 5]
    half_w = w / F32(2)
    if profile == "deployed":
        cols = (cls, x - half_w, y - half_w, w, h, conf)
    elif profile == "intended":
        half_h = h / F32(2)
        cols = (cls, x - half_w, y - half_h, x + half_w, y + half_h, conf)
    else:
        raise ValueError(f"unknown profile {profile!r}")
    return np.stack(cols, axis=1).astype(F32)


def _camera_time(detections: np.ndarray, index: int) -> np.float32:
    # Guard (FORMAT §9): a detection row past the end reads as +infinity.
    return F32(detections[index, 0]) if index < detections.shape[0] else _INF


def offline_schedule(inputs: Mapping[str, np.ndarray]) -> list[tuple[str, int]]:
    """The order in which the offline loop consumes rows: ("tof", i) and ("det", d) items.

    ("det", d) follows ("tof", i) when detection row d is fused at row i. Detection rows the
    loop skips (stamped before the first scan row, or never within 66 ms of a scan row) do
    not appear. This is the live order that reproduces the offline events.
    """
    scan = np.asarray(inputs["scan"], F32)
    dets = np.asarray(inputs["detections"], F32).reshape(-1, 62)
    out: list[tuple[str, int]] = []
    cam = 0
    t_cam = _camera_time(dets, cam)
    if scan.shape[0]:
        while t_cam - scan[0, 0] < 0:
            cam += 1
            t_cam = _camera_time(dets, cam)
    for i in range(scan.shape[0]):
        out.append(("tof", i))
        if abs(t_cam - scan[i, 0]) < F32(66.0):
            out.append(("det", cam))
            cam += 1
            t_cam = _camera_time(dets, cam)
    return out


@dataclass(frozen=True)
class LiveFrame:
    """One live input derived from an offline case (``live_frames``): a ToF frame
    (``kind == "tof"``: tick_ms, odometry, ranges_mm) or a camera result (``"det"``: t_ms,
    rows, det_row). Feed it with ``OnboardMcl.feed``."""

    kind: str
    index: int  # scan row or detection row
    t_ms: float
    odometry: np.ndarray | None = None  # (6,) float32: x, y, z, roll, pitch, yaw
    ranges_mm: np.ndarray | None = None  # (88,) int64
    rows: np.ndarray | None = None  # (n, 6) float32 detection slots


def live_frames(inputs: Mapping[str, np.ndarray]) -> Iterator[LiveFrame]:
    """The live stream equivalent to an offline case (docs/onboard-model.md §4.2): each scan
    row as a ToF frame (metres back to whole millimetres), each fused detection row right
    after the ToF frame of the row at which the offline loop fuses it."""
    odom = np.asarray(inputs["odom"], F32).reshape(-1, 7)
    scan = np.asarray(inputs["scan"], F32).reshape(-1, 89)
    dets = np.asarray(inputs["detections"], F32).reshape(-1, 62)
    mm = np.rint(scan[:, 1:].astype(np.float64) * 1000.0).astype(np.int64)
    for kind, i in offline_schedule(inputs):
        if kind == "tof":
            yield LiveFrame("tof", i, float(odom[i, 0]), odometry=odom[i, 1:7], ranges_mm=mm[i])
        else:
            n = min(max(int(dets[i, 1]), 0), K.MAX_DETECT_NUM)
            rows = dets[i, 2 : 2 + 6 * n].reshape(n, 6)
            yield LiveFrame("det", i, float(dets[i, 0]), rows=rows)


@dataclass
class RowLog:
    """Per-row diagnostics of an offline run, as the trace's row_* arrays (FORMAT §5):
    gate 1 if the height gate passed, trigger 1 if predict ran, masked the masked count when
    the correct block was entered (else -1), fused the detection row fused (else -1)."""

    gate: np.ndarray
    trigger: np.ndarray
    masked: np.ndarray
    fused: np.ndarray

    @classmethod
    def empty(cls, rows: int) -> RowLog:
        return cls(
            gate=np.zeros(rows, np.int8),
            trigger=np.zeros(rows, np.int8),
            masked=np.full(rows, -1, np.int16),
            fused=np.full(rows, -1, np.int32),
        )


class OnboardMcl:
    """The firmware's semantic MCL, bit-exact (sequential build).

    ``map``: a SemanticMap (default: the lab map). ``particle_num``: PARTICLE_NUM. ``seed``:
    the initial ``random_int``. ``profile``: ``intended`` or ``deployed`` (live driver only;
    ``offline`` always follows the file-driven loop). ``timer``: optional benchmark hook
    ``(kind, ns)``. ``snapshots``: keep the particles in every event (for ``Event.sha256``).
    """

    def __init__(
        self,
        map=None,  # noqa: A002 - the name other callers use
        particle_num: int = 4096,
        seed: int = 13,
        profile: str = "intended",
        timer: Callable[[str, int], None] | None = None,
        snapshots: bool = True,
    ) -> None:
        if profile not in PROFILES:
            raise ValueError(f"profile must be one of {PROFILES}, got {profile!r}")
        if particle_num < 1:
            raise ValueError("particle_num must be >= 1")
        if map is None:
            from .map import SemanticMap

            map = SemanticMap.lab()
        self.map = map
        self.constants = MclConstants.from_map(map)
        self.particle_num = int(particle_num)
        self.seed = int(seed) & 0xFFFFFFFF
        self.profile = profile
        # Optional benchmark hook: called with (kernel kind, nanoseconds) after each kernel.
        self._timer = timer
        # Each event keeps a copy of the particles (64 KiB at 4096) so that it can be hashed
        # later; long live runs that never hash can switch this off.
        self.snapshots = bool(snapshots)
        self.init_event = self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, *, offline: bool = False) -> Event:
        """Re-initialise (init_uniform from the seed) and return the init event."""
        self._rng = self.seed
        t0 = time.perf_counter_ns()
        self._cur, self._rng = K.init_uniform(self.constants, self.particle_num, self._rng)
        self._tick("init", t0)
        self._nxt = np.zeros_like(self._cur)
        self._update_trig()
        self._init_odom = True
        self._p_prev = np.zeros(3, dtype=F32)
        self._deployed = self.profile == "deployed" and not offline
        self._ranges = np.zeros(88, dtype=F32)  # input_scan_live + 1: zero until a frame
        self._det61 = np.zeros(61, dtype=F32)  # detection_input_live
        self._tof_frames = 0
        self._camera_results = 0
        self.last_detection_t_ms: float | None = None
        self.last_tof_tick_ms: int | None = None
        if self._deployed:
            # init_system(): init_uniform only; step = fusion = 0 and pred is zero-initialised.
            self._step, self._fusion = 0, 0
            self._pred: tuple[float, float, float] = (0.0, 0.0, 0.0)
            return self._event("init", -1, -1, None, None, 0)
        self._step, self._fusion = 1, 2
        self._pred = self._get_prediction()
        return self._event("init", -1, -1, self._pred, None, 0)

    # What the filter's future does not depend on: shared read-only data, hooks, the resample
    # scratch buffer (fully rewritten before it is read) and per-step diagnostics.
    _NOT_STATE = frozenset(
        {"map", "constants", "_timer", "init_event", "snapshots", "_nxt", "_row_info"}
    )

    def clone(self) -> OnboardMcl:
        """An independent copy of the filter's state (particles, RNG, odometry, ranges...),
        sharing the map and its constants (never written). Per-event snapshots are off in
        the copy: clones are for trying a branch (HIL fuse points), not for tracing."""
        twin = copy.copy(self)
        for name, value in vars(self).items():
            if isinstance(value, np.ndarray):
                setattr(twin, name, value.copy())
            elif isinstance(value, tuple) and any(isinstance(v, np.ndarray) for v in value):
                setattr(twin, name, tuple(np.copy(v) for v in value))
            elif isinstance(value, list | dict):
                setattr(twin, name, copy.deepcopy(value))
        twin.snapshots = False
        return twin

    def state_digest(self) -> bytes:
        """SHA-256 over everything the filter's future depends on: two filters with equal
        digests give equal outputs for equal inputs."""
        h = hashlib.sha256()
        for name in sorted(vars(self)):
            if name in self._NOT_STATE:
                continue
            value = getattr(self, name)
            h.update(name.encode())
            if isinstance(value, np.ndarray):
                h.update(value.dtype.str.encode() + repr(value.shape).encode() + value.tobytes())
            elif isinstance(value, tuple) and any(isinstance(v, np.ndarray) for v in value):
                for v in value:
                    h.update(np.asarray(v).tobytes())
            else:
                h.update(repr(value).encode())
        return h.digest()

    @property
    def prediction(self) -> tuple[float, float, float]:
        """The last computed pose estimate (x, y, yaw), binary32 values."""
        return self._pred

    @property
    def particles(self) -> np.ndarray:
        """The active particle array (N, 4) float32 (a read-only view)."""
        view = self._cur.view()
        view.flags.writeable = False
        return view

    @property
    def rng_state(self) -> int:
        return int(self._rng)

    @property
    def last_ranges(self) -> np.ndarray:
        """The 88 ranges as the MCL reads them from the latest ToF frame (a read-only view;
        metres in ``intended``, shifted millimetres in ``deployed``; zero before a frame)."""
        view = self._ranges.view()
        view.flags.writeable = False
        return view

    def _event(self, kind, row, det_row, pred, cmd, aux) -> Event:
        snapshot = self._cur.copy() if self.snapshots else None
        return Event(kind, int(row), int(det_row), int(self._rng), pred, cmd, int(aux), snapshot)

    # ------------------------------------------------------------------ steps
    # (cosf, sinf) of the active headings are kept in step with the particles: recomputed
    # after init and predict, gathered after a resample (the headings are only copied).
    def _update_trig(self) -> None:
        self._trig = (K.cosf(self._cur[:, 2]), K.sinf(self._cur[:, 2]))

    def _get_prediction(self) -> tuple[float, float, float]:
        t0 = time.perf_counter_ns()
        pred = _f32_tuple(K.get_prediction(self._cur, self._trig))
        self._tick("get_prediction", t0)
        return pred

    def _tick(self, kind: str, t0: int) -> None:
        if self._timer is not None:
            self._timer(kind, time.perf_counter_ns() - t0)

    def _resample(self) -> int:
        t0 = time.perf_counter_ns()
        swapped, self._rng, src = K.resample(self._cur, self._nxt, self._rng)
        if swapped:
            self._cur, self._nxt = self._nxt, self._cur
            self._trig = (self._trig[0][src], self._trig[1][src])
        self._tick("resample", t0)
        return swapped

    def _tof_step(self, odom: np.ndarray, height: np.float32, ranges88: np.ndarray, row: int):
        """update_tof_async / steps 3a-3b of the offline loop. odom = (x, y, yaw) float32."""
        events: list[Event] = []
        self._row_info = [0, 0, -1]  # gate, trigger, masked (for RowLog)
        if K.MIN_HEIGHT <= height <= K.MAX_HEIGHT:
            self._row_info[0] = 1
            if self._init_odom:
                self._p_prev = odom.copy()
                self._init_odom = False
            else:
                d = self._p_prev - odom  # binary32, no angle wrapping (as the C)
                dist = math.sqrt(float(d[0] * d[0] + d[1] * d[1]))  # sqrt in double
                if dist > float(K.TRIGGER_DIST) or abs(float(d[2])) > float(K.TRIGGER_ANG):
                    self._row_info[1] = 1
                    cmd = K.backward(self._p_prev, odom)
                    t0 = time.perf_counter_ns()
                    self._rng, _ = K.predict(self.constants, self._cur, cmd, self._rng, self._trig)
                    self._update_trig()
                    self._tick("predict", t0)
                    self._p_prev = odom.copy()
                    self._step = 1
                    self._pred = self._get_prediction()
                    events.append(self._event("predict", row, -1, self._pred, _f32_tuple(cmd), 0))
        if self._step == 1 and self._fusion > 2:
            line, mask = K.mergeScans(self.constants, ranges88)
            masked = int(mask.sum()) & 0xFF  # uint8_t accumulator
            self._row_info[2] = masked
            if masked < K.MASK_TH:
                t0 = time.perf_counter_ns()
                K.correct(self.constants, self._cur, line, mask, self._trig)
                self._tick("correct", t0)
                events.append(self._event("correct", row, -1, None, None, masked))
                swapped = self._resample()
                self._step = 0
                self._pred = self._get_prediction()
                events.append(self._event("resample", row, -1, self._pred, None, swapped))
        return events

    def _fuse_step(self, ranges64: np.ndarray, det61: np.ndarray, row: int, det_row: int):
        """update_camera_async / step 3c of the offline loop."""
        grid = K.scan2XYZ(self.constants, ranges64)
        t0 = time.perf_counter_ns()
        det_num = K.fuse(self.constants, self._cur, grid, det61, self._trig)
        self._tick("fuse", t0)
        events = [self._event("fuse", row, det_row, None, None, det_num)]
        swapped = self._resample()
        self._pred = self._get_prediction()
        events.append(self._event("resample", row, det_row, self._pred, None, swapped))
        if not self._deployed:
            self._fusion = (self._fusion + 1) & 0xFFFF  # the published live path never does
        return events

    # ------------------------------------------------------------------ offline
    def offline(
        self, inputs: Mapping[str, np.ndarray], rows: RowLog | None = None
    ) -> Iterator[Event]:
        """Run test_sequential_from_file on ``inputs`` (odom, scan, detections; FORMAT §4)
        from a fresh init, yielding every event. Afterwards the filter holds the state at the
        end of the run (offline semantics); call ``reset()`` before live use. ``rows``, if
        given (``RowLog.empty(R)``), is filled with the per-row diagnostics."""
        odom = np.asarray(inputs["odom"], F32).reshape(-1, 7)
        scan = np.asarray(inputs["scan"], F32).reshape(-1, 89)
        dets = np.asarray(inputs["detections"], F32).reshape(-1, 62)
        yield self.reset(offline=True)
        cam = 0
        t_cam = _camera_time(dets, cam)
        if scan.shape[0]:
            while t_cam - scan[0, 0] < 0:
                cam += 1
                t_cam = _camera_time(dets, cam)
        for i in range(scan.shape[0]):
            pose = np.array([odom[i, 1], odom[i, 2], odom[i, 6]], dtype=F32)
            yield from self._tof_step(pose, odom[i, 3], scan[i, 1:89], i)
            if rows is not None:
                rows.gate[i], rows.trigger[i], rows.masked[i] = self._row_info
            if abs(t_cam - scan[i, 0]) < F32(66.0):
                if rows is not None:
                    rows.fused[i] = cam
                yield from self._fuse_step(scan[i, 1:65], dets[cam, 1:62], i, cam)
                cam += 1
                t_cam = _camera_time(dets, cam)

    # ------------------------------------------------------------------ live
    def on_tof(
        self, tick_ms: int, odometry: Sequence[float], ranges_mm: Sequence[int]
    ) -> list[Event]:
        """One TOF_MEASUREMENT frame: odometry (x, y, z, roll, pitch, yaw) and 88 ranges in mm
        (front 8x8 row-major, right, back, left). Returns the events it caused (possibly
        none). Raises ValueError on a malformed frame (wrong sizes, ranges not uint16)."""
        od = np.asarray(odometry, dtype=F32)
        mm = np.asarray(ranges_mm, dtype=np.float64)
        if od.shape != (6,):
            raise ValueError(f"odometry must be 6 floats, got shape {od.shape}")
        if mm.shape != (88,):
            raise ValueError(f"ranges_mm must be 88 values, got shape {mm.shape}")
        if not (np.all(mm >= 0) and np.all(mm <= 0xFFFF) and np.all(mm == np.floor(mm))):
            raise ValueError("ranges_mm must be uint16 values (whole millimetres)")
        row = self._tof_frames
        self.last_tof_tick_ms = int(tick_ms)
        self._tof_frames += 1
        if self._deployed:
            # spi_decode_tof_measurement: memcpy of the six floats to input_odom_live[0..5]
            # (the MCL reads [1], [2], [6] and [3]; [6] is never written, so 0) and the 88
            # ranges as float millimetres to input_scan_live[0..87], read from +1.
            pose = np.array([od[1], od[2], 0.0], dtype=F32)
            height = od[3]
            self._ranges = np.zeros(88, dtype=F32)
            self._ranges[:87] = mm[1:88].astype(F32)
        else:
            pose = np.array([od[0], od[1], od[5]], dtype=F32)
            height = od[2]
            self._ranges = mm.astype(F32) / _MM_PER_M  # binary32 division, as intended
        return self._tof_step(pose, height, self._ranges, row)

    def feed(self, frame: LiveFrame) -> list[Event]:
        """Apply one ``LiveFrame`` (on_tof or on_detections, labelled with its rows)."""
        if frame.kind == "tof":
            return self.on_tof(int(frame.t_ms), frame.odometry, frame.ranges_mm)
        if frame.kind == "det":
            return self.on_detections(frame.t_ms, frame.rows, det_row=frame.index)
        raise ValueError(f"unknown frame kind {frame.kind!r}")

    def on_detections(self, t_ms: float, rows, det_row: int | None = None) -> list[Event]:
        """One camera result: ``rows`` (n, 6) float32 slots (class, x1, y1, x2, y2, conf) in
        the 256x192 image (at most 10 used). Fuses with the latest ToF front grid, then
        resamples. ``det_row`` labels the events (default: the count of camera results)."""
        r = np.asarray(rows, dtype=F32).reshape(-1, 6)[: K.MAX_DETECT_NUM]
        if self._deployed:
            # postprocess() only rewrites detection_input_live when it keeps a box: with no
            # box the previous count and slots stay (stale) and are fused again.
            if r.shape[0]:
                self._det61[0] = F32(r.shape[0])
                self._det61[1 : 1 + 6 * r.shape[0]] = r.reshape(-1)
        else:
            self._det61 = np.zeros(61, dtype=F32)
            self._det61[0] = F32(r.shape[0])
            self._det61[1 : 1 + 6 * r.shape[0]] = r.reshape(-1)
        label = self._camera_results if det_row is None else int(det_row)
        self._camera_results += 1
        self.last_detection_t_ms = float(t_ms)
        return self._fuse_step(self._ranges[:64], self._det61, self._tof_frames - 1, label)
