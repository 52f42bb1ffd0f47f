"""ZenohPublisher: a core-loop sink that publishes the live session under ``cf/<name>/``.

Keys (DESIGN 5; payloads in docs/zenoh.md): ``pose`` (the ground model), ``onboard/pose``,
``odometry``, ``tof``, ``image``, ``detections``, ``particles``, ``hil/divergence``,
``status``. Small messages are JSON objects (encoding ``application/json``, SI units:
metres, radians, seconds); images and particle sets are bytes with a JSON attachment
describing them.

Time base: every payload's ``t`` is host time in **seconds since the Unix epoch**. It is
derived from the monotonic stamps the core loop carries (the device stamp mapped to host
time where the message has one, else the host receive time) plus one fixed offset taken
when the publisher starts, so ``t`` is as steady as the monotonic clock and comparable with
other machines' clocks to the accuracy of their NTP sync.

The model's pose is published on every update and, in between, re-published (with
``"repeat": true`` and its original ``t``) so that it arrives at ``pose_rate_hz`` (5 Hz by
default) at least, while ``connected()`` says the drone link is up.

Publishing never blocks the core loop: zenoh's default congestion control for puts drops
when a transport queue is full.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, is_dataclass

import numpy as np
import zenoh

from groundstation.detector_stage import GroundDetections
from groundstation.messages import (
    Decoded,
    HilDivergence,
    ModelParticles,
    ModelPose,
    OnboardPose,
    Status,
)
from groundstation.zenoh_bridge.config import key_prefix
from onboard_model.map import CLASS_NAMES
from protocol.aideck import AideckImage
from protocol.log import LogData
from protocol.spi import ResultsFrame, TofMeasurementFrame
from protocol.streamer import ImageBuffer, ImageFormat, ResultsBuffer

log = logging.getLogger(__name__)

KEYS = (
    "pose",
    "onboard/pose",
    "odometry",
    "tof",
    "image",
    "detections",
    "particles",
    "hil/divergence",
    "status",
)
_STATUS_LOG = {"pm.vbat": "vbat", "radio.rssi": "rssi", "supervisor.info": "supervisor_info"}
_IMAGE_FORMATS = {ImageFormat.RAW_BAYER_BGGR: "raw_bayer_bggr", ImageFormat.JPEG: "jpeg",
                  ImageFormat.RGB888: "rgb888"}  # fmt: skip


def _num(v: float) -> float | None:
    """JSON has no NaN/inf: those become null."""
    f = float(v)
    return f if math.isfinite(f) else None


def _range_m(mm: int) -> float | None:
    return None if mm <= 0 else mm / 1000.0  # 0 marks an invalid zone


class ZenohPublisher:
    def __init__(
        self,
        session: zenoh.Session,
        name: str = "cf",
        *,
        pose_rate_hz: float = 5.0,
        particles_rate_hz: float = 2.0,
        connected: Callable[[], bool] | None = None,
        epoch_offset_ns: int | None = None,
    ) -> None:
        if pose_rate_hz <= 0 or particles_rate_hz <= 0:
            raise ValueError("rates must be > 0")
        self.session = session
        self.prefix = key_prefix(name)
        self.pose_rate_hz = float(pose_rate_hz)
        self.particles_period_s = 1.0 / float(particles_rate_hz)
        self._connected = connected or (lambda: True)
        self._epoch_offset_ns = (
            time.time_ns() - time.monotonic_ns() if epoch_offset_ns is None else epoch_offset_ns
        )
        self._pubs: dict[str, zenoh.Publisher] = {}
        for key in KEYS:
            binary = key in ("image", "particles")
            enc = (
                zenoh.Encoding.APPLICATION_OCTET_STREAM
                if binary
                else zenoh.Encoding.APPLICATION_JSON
            )
            self._pubs[key] = session.declare_publisher(f"{self.prefix}/{key}", encoding=enc)
        self._lock = threading.Lock()
        self._last_pose: dict[str, object] | None = None
        self._last_pose_pub = 0.0  # time.monotonic() of the last pose put
        self._last_particles = -math.inf
        self._odo_values: dict[str, float] = {}
        self._drone_status: dict[str, object] = {}
        self._counters: dict[str, object] = {}
        self.published: dict[str, int] = dict.fromkeys(KEYS, 0)
        self.errors = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._repeat_pose, name="zenoh-pose", daemon=True)
        self._thread.start()

    # time ---------------------------------------------------------------------------------
    def t_of(self, msg: Decoded) -> float:
        """``t`` for a message: epoch seconds of its device stamp, else of its arrival."""
        ns = msg.t_device_host_ns if msg.t_device_host_ns is not None else msg.t_host_ns
        return (ns + self._epoch_offset_ns) / 1e9

    # sink ---------------------------------------------------------------------------------
    def on_raw(self, pkt: object) -> None:
        pass  # raw bytes are for the recorder; Zenoh carries the decoded view

    def on_message(self, msg: Decoded) -> None:
        p = msg.payload
        if isinstance(p, ModelPose):
            self._pose(msg, p)
        elif isinstance(p, LogData):
            self._log(msg, p)
        elif isinstance(p, OnboardPose):
            self._json("onboard/pose", {"t": self.t_of(msg), "x": _num(p.x), "y": _num(p.y),
                       "yaw": _num(p.yaw), "frame": "map", "source": p.source})  # fmt: skip
        elif isinstance(p, TofMeasurementFrame):
            self._tof(msg, p)
        elif isinstance(p, ResultsFrame):
            self._detections(msg, p, msg.via or "results")
        elif isinstance(p, ResultsBuffer):
            self._detections(msg, p.frame, "cpx", p.t_gap9_us)
        elif isinstance(p, GroundDetections):
            self._ground_detections(msg, p)
        elif isinstance(p, ImageBuffer):
            self._image(msg, p.pixels, {
                "width": p.width, "height": p.height, "bpp": p.bpp,
                "format": _IMAGE_FORMATS.get(p.format, str(int(p.format))),
                "frame_id": p.frame_id, "t_gap9_us": p.t_gap9_us,
            }, p.format == ImageFormat.JPEG)  # fmt: skip
        elif isinstance(p, AideckImage):
            h = p.header
            jpeg = int(h.format) == 1
            self._image(msg, p.data, {"width": h.width, "height": h.height, "bpp": h.depth,
                        "format": "jpeg" if jpeg else "raw", "frame_id": None,
                        "t_gap9_us": None}, jpeg)  # fmt: skip
        elif isinstance(p, ModelParticles):
            self._particles(msg, p)
        elif isinstance(p, HilDivergence):
            body = asdict(p) if is_dataclass(p) else {}
            body = {k: (_num(v) if isinstance(v, float) else v) for k, v in body.items()}
            self._json("hil/divergence", {"t": self.t_of(msg), **body})
        elif isinstance(p, Status):
            with self._lock:
                self._counters = dict(p.counters)
            self._status(msg)

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        for pub in self._pubs.values():
            try:
                pub.undeclare()
            except Exception:  # noqa: BLE001 - a closed session undeclares everything anyway
                pass
        self._pubs.clear()

    # publishers -----------------------------------------------------------------------------
    def _put(self, key: str, payload: bytes, **kwargs: object) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            return
        try:
            pub.put(payload, **kwargs)
            self.published[key] += 1
        except Exception:  # noqa: BLE001 - a closed session must not stop the core loop
            self.errors += 1
            if self.errors == 1:
                log.exception("zenoh put on %s failed (logged once)", key)

    def _json(self, key: str, body: dict[str, object]) -> None:
        self._put(key, json.dumps(body, allow_nan=False, separators=(",", ":")).encode())

    def _pose(self, msg: Decoded, p: ModelPose) -> None:
        body = {"t": self.t_of(msg), "x": _num(p.x), "y": _num(p.y), "yaw": _num(p.yaw),
                "frame": "map", "event": p.event, "tick_ms": p.tick_ms}  # fmt: skip
        with self._lock:
            self._last_pose = body
            self._last_pose_pub = time.monotonic()
        self._json("pose", body)

    def _repeat_pose(self) -> None:
        period = 1.0 / self.pose_rate_hz
        # Wake at twice the rate so a gap never reaches a whole period plus a wake-up.
        while not self._stop.wait(period / 2):
            with self._lock:
                body = self._last_pose
                due = time.monotonic() - self._last_pose_pub >= period * 0.9
                if body is None or not due:
                    continue
                self._last_pose_pub = time.monotonic()
            try:
                up = self._connected()
            except Exception:  # noqa: BLE001
                up = False
            if up:
                self._json("pose", {**body, "repeat": True})

    def _log(self, msg: Decoded, p: LogData) -> None:
        odo = False
        status = False
        for name, value in zip(p.names, p.values, strict=False):
            if name.startswith("stateEstimate."):
                self._odo_values[name[len("stateEstimate.") :]] = float(value)
                odo = True
            elif name in _STATUS_LOG:
                with self._lock:
                    self._drone_status[_STATUS_LOG[name]] = value
                status = True
        v = self._odo_values
        if odo and all(k in v for k in ("x", "y", "z")):
            self._json("odometry", {
                "t": self.t_of(msg), "x": _num(v["x"]), "y": _num(v["y"]), "z": _num(v["z"]),
                "roll": _num(math.radians(v.get("roll", 0.0))),
                "pitch": _num(math.radians(v.get("pitch", 0.0))),
                "yaw": _num(math.radians(v.get("yaw", 0.0))),
                "frame": "odom", "tick_ms": msg.tick_ms,
            })  # fmt: skip
        if status:
            self._status(msg)

    def _status(self, msg: Decoded) -> None:
        with self._lock:
            drone = dict(self._drone_status)
            counters = dict(self._counters)
        info = drone.get("supervisor_info")
        if isinstance(info, int | float):
            bits = int(info)
            drone["flying"] = bool(bits & 1 << 4)
            drone["locked"] = bool(bits & 1 << 6)
            drone["can_fly"] = bool(bits & 1 << 3)
        try:
            connected = bool(self._connected())
        except Exception:  # noqa: BLE001
            connected = False
        body = {"t": self.t_of(msg), "connected": connected, "drone": drone,
                "counters": counters}  # fmt: skip
        try:
            self._json("status", body)
        except (TypeError, ValueError):
            self._json("status", {"t": body["t"], "connected": connected, "drone": drone,
                                  "counters": json.loads(json.dumps(counters, default=str))})  # fmt: skip

    def _tof(self, msg: Decoded, p: TofMeasurementFrame) -> None:
        r = p.ranges_mm
        front = [[_range_m(r[row * 8 + col]) for col in range(8)] for row in range(8)]
        o = p.odometry
        self._json("tof", {
            "t": self.t_of(msg), "tick_ms": p.tick_ms,
            "front": front,
            "right": [_range_m(v) for v in r[64:72]],
            "back": [_range_m(v) for v in r[72:80]],
            "left": [_range_m(v) for v in r[80:88]],
            "odometry": {"x": _num(o.x), "y": _num(o.y), "z": _num(o.z)},
        })  # fmt: skip

    def _detections(self, msg: Decoded, frame: ResultsFrame, source: str,
                    t_gap9_us: int | None = None) -> None:  # fmt: skip
        boxes = []
        for b in frame.boxes_px():
            if b.w <= 0 or b.h <= 0:
                continue  # an empty slot of the five
            cid = int(b.class_id)
            boxes.append({
                "cx": _num(b.cx), "cy": _num(b.cy), "w": _num(b.w), "h": _num(b.h),
                "confidence": _num(b.confidence), "class_id": cid,
                "class": CLASS_NAMES[cid] if 0 <= cid < len(CLASS_NAMES) else None,
            })  # fmt: skip
        self._json("detections", {"t": self.t_of(msg), "source": source, "image_size": 256,
                                  "boxes": boxes, "t_gap9_us": t_gap9_us})  # fmt: skip

    def _ground_detections(self, msg: Decoded, p: GroundDetections) -> None:
        # The onboard payload's shape (box centre/size in 256-px network-input pixels), with
        # the image's time and frame id: ground and onboard boxes compare one to one.
        boxes = [{
            "cx": _num(d.cx), "cy": _num(d.cy), "w": _num(d.w), "h": _num(d.h),
            "confidence": _num(d.confidence), "class_id": int(d.class_id),
            "class": CLASS_NAMES[d.class_id] if 0 <= d.class_id < len(CLASS_NAMES) else None,
        } for d in p.detections]  # fmt: skip
        self._json("detections", {"t": self.t_of(msg), "source": p.source, "image_size": 256,
                                  "boxes": boxes, "t_gap9_us": p.t_gap9_us,
                                  "frame_id": p.frame_id})  # fmt: skip

    def _image(self, msg: Decoded, data: bytes, meta: dict[str, object], jpeg: bool) -> None:
        meta = {"t": self.t_of(msg), **meta, "size": len(data)}
        enc = zenoh.Encoding.IMAGE_JPEG if jpeg else zenoh.Encoding.APPLICATION_OCTET_STREAM
        self._put("image", bytes(data), encoding=enc,
                  attachment=json.dumps(meta, allow_nan=False).encode())  # fmt: skip

    def _particles(self, msg: Decoded, p: ModelParticles) -> None:
        now = time.monotonic()
        if now - self._last_particles < self.particles_period_s:
            return
        self._last_particles = now
        arr = np.ascontiguousarray(np.asarray(p.particles, dtype="<f4"))
        if arr.ndim != 2 or arr.shape[1] != 4:
            return
        meta = {"t": self.t_of(msg), "n": int(arr.shape[0]), "fields": ["x", "y", "yaw", "w"],
                "dtype": "<f4", "frame": "map"}  # fmt: skip
        self._put("particles", arr.tobytes(), attachment=json.dumps(meta).encode())
