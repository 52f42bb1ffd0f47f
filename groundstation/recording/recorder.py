"""McapRecorder: the session on disk (DESIGN 4, docs/recording.md).

Raw channels carry every ``RawPacket`` byte for byte and alone make a session replayable;
decoded channels carry Foxglove protobuf messages for viewing. Time conventions:

- ``log_time`` = nanoseconds since the Unix epoch, from one clock anchor per recording:
  ``anchor.epoch_ns + (t_host_ns - anchor.monotonic_ns)``. Foxglove therefore shows wall-clock
  times, yet every stamp keeps the monotonic clock's spacing (no NTP steps inside a file).
- ``publish_time`` = ``t_host_ns`` itself (host monotonic ns), exact, on every channel: replay
  rebuilds the identical ``RawPacket`` from it without any arithmetic.
- Timestamps inside the protobuf messages use the same epoch conversion as ``log_time``.

Crash safety: chunks are zstd-compressed and closed at least every ``flush_interval_s``
(default 0.5 s) by the writing threads and by a background flusher, and each closed chunk is
handed to the OS at once, so a killed process loses at most the chunk in progress. The file
is then truncated, not corrupt: ``groundstation recover`` rebuilds a valid file from the
complete chunks.

Thread safety: every public method may be called from any thread (one lock serialises them);
raw packets are written in call order, which is the core loop's queue order when the core
loop owns the recorder.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import logging
import os
import threading
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from groundstation import __version__
from groundstation.packets import Direction, Link, RawPacket
from groundstation.recording import schemas

if TYPE_CHECKING:
    from onboard_model.map import SemanticMap

log = logging.getLogger(__name__)

PROFILE = "cf-groundstation"
LIBRARY = f"cf-groundstation/{__version__}"
FORMAT_VERSION = "1"

# Schema-less channels whose message data is exactly RawPacket.data.
RAW_ENCODINGS: dict[Link, str] = {
    Link.CRTP: "cf-groundstation.raw.crtp",  # one CRTP packet: header byte + payload
    Link.CPX: "cf-groundstation.raw.cpx-tcp",  # bytes as read from the NINA TCP stream
    Link.SERIAL: "cf-groundstation.raw.serial",  # bytes as read from the serial port
}
RAW_TOPICS: dict[str, tuple[Link, Direction]] = {
    "/raw/crtp/rx": (Link.CRTP, Direction.RX),
    "/raw/crtp/tx": (Link.CRTP, Direction.TX),
    "/raw/cpx/rx": (Link.CPX, Direction.RX),
    "/raw/cpx/tx": (Link.CPX, Direction.TX),
    "/raw/serial/rx": (Link.SERIAL, Direction.RX),
}

# Decoded channels (topic -> protobuf type) for documentation and checks.
DECODED_TOPICS: dict[str, str] = {
    "/cf/odometry": "foxglove.Odometry",
    "/cf/tof": "foxglove.PointCloud",
    "/cf/image": "foxglove.CompressedImage",  # or foxglove.RawImage on /cf/image/raw
    "/cf/image/raw": "foxglove.RawImage",
    "/cf/detections": "foxglove.ImageAnnotations",
    "/cf/onboard/pose": "foxglove.PoseInFrame",
    "/model/pose": "foxglove.PoseInFrame",
    "/model/particles": "foxglove.PointCloud",
    "/map": "foxglove.Grid",
    "/tf": "foxglove.FrameTransforms",
}
STATUS_TOPIC = "/status"
DIVERGENCE_TOPIC = "/hil/divergence"

RECORDING_METADATA = "cf-groundstation.recording"


@dataclass(frozen=True, slots=True)
class ClockAnchor:
    """One simultaneous reading of the host's monotonic and wall clocks."""

    monotonic_ns: int
    epoch_ns: int

    @classmethod
    def now(cls) -> ClockAnchor:
        # Read the wall clock between two monotonic readings and use their midpoint, so the
        # pair is consistent to well under a microsecond.
        m0 = time.monotonic_ns()
        e = time.time_ns()
        m1 = time.monotonic_ns()
        return cls(monotonic_ns=(m0 + m1) // 2, epoch_ns=e)

    def to_epoch_ns(self, t_host_ns: int) -> int:
        return self.epoch_ns + (int(t_host_ns) - self.monotonic_ns)

    def to_monotonic_ns(self, epoch_ns: int) -> int:
        return self.monotonic_ns + (int(epoch_ns) - self.epoch_ns)


def metadata_strings(data: Mapping[str, Any]) -> dict[str, str]:
    """MCAP metadata is string -> string: strings pass through, anything else is JSON."""
    return {
        str(k): v if isinstance(v, str) else json.dumps(v, sort_keys=True, default=str)
        for k, v in data.items()
    }


class McapRecorder:
    """Writes one MCAP recording. Use as a context manager or call :meth:`close`.

    ``output`` is a path (created/truncated) or a binary stream opened for writing.
    ``anchor`` fixes the monotonic -> epoch conversion (default: read the clocks now); pass
    the original anchor when re-recording a replay so the times stay the same.
    """

    def __init__(
        self,
        output: str | os.PathLike | IO[bytes],
        *,
        anchor: ClockAnchor | None = None,
        flush_interval_s: float = 0.5,
        chunk_size: int = 2 * 1024 * 1024,
        compression: str = "zstd",
        fsync: bool = False,
        background_flush: bool = True,
        metadata: Mapping[str, Mapping[str, Any]] | None = None,
    ) -> None:
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": None}
        if compression not in comp:
            raise ValueError(f"compression must be one of {sorted(comp)}")
        if isinstance(output, (str, os.PathLike)):
            self.path: Path | None = Path(output)
            self._file: IO[bytes] = open(self.path, "wb")  # closed in close()
            self._owns_file = True
        else:
            self.path = None
            self._file = output
            self._owns_file = False
        self._writer = Writer(
            self._file,
            chunk_size=chunk_size,
            compression=comp[compression] or CompressionType.NONE,
        )
        self.anchor = anchor or ClockAnchor.now()
        self.flush_interval_s = float(flush_interval_s)
        self._fsync = fsync
        self._lock = threading.Lock()
        self._closed = False
        self._final_size = 0
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[str, int] = {}  # topic -> channel id
        self._channel_types: dict[str, str] = {}  # topic -> schema name or encoding
        self._raw_channel: dict[tuple[Link, Direction], int] = {}
        self._unflushed = 0
        self._last_flush = time.monotonic()
        self._map_ids: set[str] = set()
        self.counts: Counter[str] = Counter()  # messages per topic
        self.payload_bytes: Counter[str] = Counter()  # message bytes per topic
        self.flushes = 0

        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._writer.add_metadata(
            RECORDING_METADATA,
            metadata_strings(
                {
                    "format_version": FORMAT_VERSION,
                    "groundstation_version": __version__,
                    "anchor_monotonic_ns": str(self.anchor.monotonic_ns),
                    "anchor_epoch_ns": str(self.anchor.epoch_ns),
                    "log_time": "anchor_epoch_ns + (t_host_ns - anchor_monotonic_ns)",
                    "publish_time": "t_host_ns (host time.monotonic_ns)",
                    "started_utc": time.strftime(
                        "%Y-%m-%dT%H:%M:%SZ", time.gmtime(self.anchor.epoch_ns / 1e9)
                    ),
                }
            ),
        )
        for topic, (link, direction) in RAW_TOPICS.items():
            self._register_raw(topic, link, direction)
        for name, data in (metadata or {}).items():
            self._writer.add_metadata(name, metadata_strings(data))
        self._file.flush()

        self._stop = threading.Event()
        self._flusher: threading.Thread | None = None
        if background_flush:
            self._flusher = threading.Thread(
                target=self._flush_loop, name="mcap-flush", daemon=True
            )
            self._flusher.start()

    # registration -----------------------------------------------------------------------
    def _register_raw(self, topic: str, link: Link, direction: Direction) -> int:
        cid = self._writer.register_channel(
            topic=topic,
            message_encoding=RAW_ENCODINGS[link],
            schema_id=0,
            metadata={"link": str(link), "direction": str(direction)},
        )
        self._channels[topic] = cid
        self._channel_types[topic] = RAW_ENCODINGS[link]
        self._raw_channel[(link, direction)] = cid
        return cid

    def _protobuf_channel(self, topic: str, message: Any) -> int:
        name = type(message).DESCRIPTOR.full_name
        cid = self._channels.get(topic)
        if cid is not None:
            if self._channel_types[topic] != name:
                raise ValueError(f"{topic} carries {self._channel_types[topic]}, not {name}")
            return cid
        sid = self._schema_ids.get(name)
        if sid is None:
            sid = self._writer.register_schema(
                name=name,
                encoding=SchemaEncoding.Protobuf,
                data=build_file_descriptor_set(type(message)).SerializeToString(),
            )
            self._schema_ids[name] = sid
        cid = self._writer.register_channel(
            topic=topic, message_encoding=MessageEncoding.Protobuf, schema_id=sid
        )
        self._channels[topic] = cid
        self._channel_types[topic] = name
        return cid

    def _json_channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is not None:
            if self._channel_types[topic] != MessageEncoding.JSON:
                raise ValueError(f"{topic} carries {self._channel_types[topic]}, not JSON")
            return cid
        cid = self._writer.register_channel(
            topic=topic, message_encoding=MessageEncoding.JSON, schema_id=0
        )
        self._channels[topic] = cid
        self._channel_types[topic] = MessageEncoding.JSON
        return cid

    # writing ----------------------------------------------------------------------------
    def _add(self, topic: str, cid: int, t_host_ns: int, data: bytes) -> None:
        # Caller holds the lock.
        if self._closed:
            raise RuntimeError("recorder is closed")
        self._writer.add_message(
            channel_id=cid,
            log_time=self.anchor.to_epoch_ns(t_host_ns),
            data=data,
            publish_time=int(t_host_ns),
        )
        self.counts[topic] += 1
        self.payload_bytes[topic] += len(data)
        self._unflushed += 1
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self._flush_locked()

    def write_raw(self, pkt: RawPacket) -> None:
        """One raw packet on ``pkt.topic``; ``t_host_ns`` goes to publish_time unchanged."""
        with self._lock:
            cid = self._raw_channel.get((pkt.link, pkt.direction))
            if cid is None:  # e.g. /raw/serial/tx, not pre-registered
                cid = self._register_raw(pkt.topic, pkt.link, pkt.direction)
            self._add(pkt.topic, cid, pkt.t_host_ns, pkt.data)

    def write_protobuf(self, topic: str, t_host_ns: int, message: Any) -> None:
        """Any protobuf message (its type becomes the channel's schema)."""
        data = message.SerializeToString()
        with self._lock:
            cid = self._protobuf_channel(topic, message)
            self._add(topic, cid, t_host_ns, data)

    def write_json(self, topic: str, t_host_ns: int, obj: Any) -> None:
        """A JSON object on a schema-less ``json`` channel (status, HIL divergence...).
        Dataclasses become objects, enums their values, numpy scalars/arrays numbers/lists,
        bytes hex strings."""
        data = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_json_default)
        with self._lock:
            cid = self._json_channel(topic)
            self._add(topic, cid, t_host_ns, data.encode())

    def epoch_ns(self, t_host_ns: int) -> int:
        return self.anchor.to_epoch_ns(t_host_ns)

    def write_pose(
        self,
        topic: str,
        t_host_ns: int,
        x: float,
        y: float,
        yaw: float,
        *,
        z: float = 0.0,
        frame: str = "map",
    ) -> None:
        """A pose (yaw in radians) as foxglove.PoseInFrame: /model/pose, /cf/onboard/pose."""
        msg = schemas.pose_in_frame(self.epoch_ns(t_host_ns), x, y, yaw, z=z, frame=frame)
        self.write_protobuf(topic, t_host_ns, msg)

    def write_odometry(
        self,
        t_host_ns: int,
        x: float,
        y: float,
        z: float,
        roll: float,
        pitch: float,
        yaw: float,
        *,
        velocity: Sequence[float] | None = None,
        frame: str = "odom",
        body_frame: str = "base_link",
        topic: str = "/cf/odometry",
    ) -> None:
        """The STM32 state estimate (metres, radians) as foxglove.Odometry."""
        msg = schemas.odometry(
            self.epoch_ns(t_host_ns),
            x,
            y,
            z,
            roll,
            pitch,
            yaw,
            velocity=velocity,
            frame=frame,
            body_frame=body_frame,
        )
        self.write_protobuf(topic, t_host_ns, msg)

    def write_tof_points(
        self,
        t_host_ns: int,
        points: np.ndarray,
        *,
        frame: str = "base_link",
        extra: dict[str, np.ndarray] | None = None,
        topic: str = "/cf/tof",
    ) -> None:
        """ToF returns as foxglove.PointCloud: (N, 3) metres in ``frame``, optional float
        fields (e.g. ``{"range": r, "sensor": s}``)."""
        msg = schemas.point_cloud(self.epoch_ns(t_host_ns), points, frame=frame, extra=extra)
        self.write_protobuf(topic, t_host_ns, msg)

    def write_image(
        self,
        t_host_ns: int,
        data: bytes,
        *,
        format: str = "jpeg",
        width: int | None = None,
        height: int | None = None,
        encoding: str | None = None,
        frame: str = "camera",
        topic: str | None = None,
    ) -> None:
        """A camera frame. Compressed (``format`` "jpeg"/"png") -> foxglove.CompressedImage
        on /cf/image; raw (give ``encoding``, ``width``, ``height``) -> foxglove.RawImage on
        /cf/image/raw."""
        t_epoch = self.epoch_ns(t_host_ns)
        if encoding is not None:
            if width is None or height is None:
                raise ValueError("a raw image needs width and height")
            msg = schemas.raw_image(
                t_epoch, data, width=width, height=height, encoding=encoding, frame=frame
            )
            self.write_protobuf(topic or "/cf/image/raw", t_host_ns, msg)
        else:
            msg = schemas.compressed_image(t_epoch, data, format=format, frame=frame)
            self.write_protobuf(topic or "/cf/image", t_host_ns, msg)

    def write_detections(
        self, t_host_ns: int, boxes: Sequence[schemas.Box], *, topic: str = "/cf/detections"
    ) -> None:
        """Detection boxes (image pixels) as foxglove.ImageAnnotations."""
        self.write_protobuf(
            topic, t_host_ns, schemas.image_annotations(self.epoch_ns(t_host_ns), boxes)
        )

    def write_particles(
        self,
        t_host_ns: int,
        x: np.ndarray,
        y: np.ndarray,
        yaw: np.ndarray,
        weight: np.ndarray,
        *,
        frame: str = "map",
        topic: str = "/model/particles",
    ) -> None:
        """The particle set as foxglove.PointCloud with yaw and weight fields."""
        msg = schemas.particles(self.epoch_ns(t_host_ns), x, y, yaw, weight, frame=frame)
        self.write_protobuf(topic, t_host_ns, msg)

    def write_tf(
        self,
        t_host_ns: int,
        parent: str,
        child: str,
        x: float,
        y: float,
        z: float = 0.0,
        *,
        roll: float = 0.0,
        pitch: float = 0.0,
        yaw: float = 0.0,
        topic: str = "/tf",
    ) -> None:
        """One transform parent -> child as foxglove.FrameTransforms."""
        t_epoch = self.epoch_ns(t_host_ns)
        tf = schemas.frame_transform(
            t_epoch, parent, child, x, y, z, roll=roll, pitch=pitch, yaw=yaw
        )
        self.write_protobuf(topic, t_host_ns, schemas.frame_transforms([tf]))

    def write_map(
        self,
        semantic_map: SemanticMap,
        t_host_ns: int | None = None,
        *,
        frame: str = "map",
        topic: str = "/map",
    ) -> None:
        """The map as foxglove.Grid (default time: the anchor, i.e. recording start) and,
        once per distinct map, a ``map`` metadata record with its sha256 id."""
        t = self.anchor.monotonic_ns if t_host_ns is None else int(t_host_ns)
        sha = semantic_map.sha256
        if sha not in self._map_ids:
            self._map_ids.add(sha)
            x0, y0, x1, y1 = semantic_map.bounds
            self.add_metadata(
                "map",
                {
                    "id": sha,
                    "name": semantic_map.name,
                    "resolution": semantic_map.resolution,
                    "origin": [semantic_map.origin_x, semantic_map.origin_y],
                    "origin_yaw": semantic_map.origin_yaw,
                    "shape": list(semantic_map.grid.shape),
                    "bounds": [x0, y0, x1, y1],
                    "class_names": list(semantic_map.class_names),
                },
            )
        self.write_protobuf(topic, t, schemas.grid(self.epoch_ns(t), semantic_map, frame=frame))

    def add_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """A metadata record (e.g. ``links``, ``firmware``, ``model``); non-string values
        are stored as JSON."""
        with self._lock:
            if self._closed:
                raise RuntimeError("recorder is closed")
            self._writer.add_metadata(name, metadata_strings(data))

    # flushing and closing ---------------------------------------------------------------
    def _flush_locked(self) -> None:
        if self._unflushed:
            self._writer.flush()  # closes the chunk and flushes the stream
            self.flushes += 1
            self._unflushed = 0
            if self._fsync:
                os.fsync(self._file.fileno())
        self._last_flush = time.monotonic()

    def flush(self) -> None:
        """Close the chunk in progress and hand everything to the OS now."""
        with self._lock:
            if not self._closed:
                self._flush_locked()

    def _flush_loop(self) -> None:
        period = max(self.flush_interval_s / 4, 0.01)
        while not self._stop.wait(period):
            with self._lock:
                if self._closed:
                    return
                if time.monotonic() - self._last_flush >= self.flush_interval_s:
                    try:
                        self._flush_locked()
                    except Exception:  # disk full, closed stream: the writers will see it too
                        log.exception("background flush failed")
                        return

    @property
    def bytes_written(self) -> int:
        """Bytes handed to the file so far (the file size after the last flush)."""
        with self._lock:
            return self._final_size if self._closed else self._file.tell()

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Finish the file: last chunk, summary, indexes, footer. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._stop.set()
            try:
                self._writer.finish()
                self._file.flush()
                self._final_size = self._file.tell()
                if self._fsync:
                    os.fsync(self._file.fileno())
            finally:
                if self._owns_file:
                    self._file.close()
        if self._flusher is not None and self._flusher is not threading.current_thread():
            self._flusher.join(timeout=5)

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _json_default(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (bytes, bytearray)):
        return obj.hex()
    return str(obj)
