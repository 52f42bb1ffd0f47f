"""The 210-byte frames the STM32 and the GAP9 exchange over SPI (DESIGN 2.1).

Every exchange is full duplex and exactly :data:`FRAME_SIZE` bytes; all fields are
little-endian. Byte 0 is ``'S'``, byte 1 the command (:class:`SpiCommand`).

TIMESTAMP (cmd 0, STM32 -> GAP9)::

    0 'S' | 1 0x00 | 2..5 tick_ms u32 | 6..9 checksum u32 = sum of bytes 2..5 | 209 'E'

  Bytes 10..208 are not part of the frame: the STM32 reuses one transmit buffer and only
  rewrites bytes 0..9 and 209, so they hold whatever the previous TOF_MEASUREMENT frame
  left there. The decoder ignores them; the encoder writes zeros.

TOF_MEASUREMENT (cmd 1, STM32 -> GAP9)::

    0 'S' | 1 0x01 | 2..5 tick_ms u32 | 6..29 x, y, z, roll, pitch, yaw f32
    | 30..205 88 x u16 ranges in mm (front 8x8 row-major, then right, back, left: 8 each)
    | 206..207 checksum u16 = sum of bytes 2..205 | 208 0x00 | 209 'E'

  The firmware stores the sum as a u32 at 206 and then overwrites byte 209 with ``'E'``;
  204 bytes sum to at most 52 020, so byte 208 (bits 16..23) is always zero and is checked.

RESULTS (cmd 2, GAP9 -> STM32, returned inside the exchange that follows)::

    0 'S' | 1 0x02 | 2..31 5 boxes x (x, y, w, h, confidence, class_id) int8
    | 32..43 pose x, y, yaw f32 | 44..208 zero | 209 0x00 or 'E'

  The GAP9 firmware (Nano-SMCL ``smcl.c``) builds this frame in a buffer it clears to zero
  after every exchange and writes only bytes 0..43: there is **no checksum** and no ``'E'``
  (byte 209 is 0). The STM32 (``spi_comm.c``) checks nothing but byte 1. Since the frame
  has no checksum, this decoder validates what the firmware does guarantee: ``'S'``, the
  command, byte 209 being 0 or ``'E'`` (DESIGN 2.1 writes ``'E'``; :attr:`ResultsFrame.trailer`
  keeps which), and bytes 44..208 being zero. A corrupted box or pose byte cannot be
  detected; see ``docs/protocol-gap9.md``.

  The frame carries no box count: slots the network did not fill keep the previous
  frame's boxes (the firmware never clears them), so consumers filter by confidence as
  the STM32 does (``confidence > 0.5``).

Floats are kept bit-exact: a field holds the Python float of the float32 on the wire, and
the encoder writes back the same 32 bits, NaN payloads (signalling or quiet) included.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum

from protocol.errors import ChecksumError, LengthError, MagicError, RangeError, TruncatedError

FRAME_SIZE = 210
START_BYTE = 0x53  # 'S'
END_BYTE = 0x45  # 'E'
NUM_RANGES = 88
NUM_BOXES = 5
BOX_FIELDS = 6
# Scale factors the firmware uses, as the float32 constants its C code writes.
BOX_UNIT_PX = struct.unpack("<f", struct.pack("<f", 4.14939484))[0]
CONFIDENCE_UNIT = struct.unpack("<f", struct.pack("<f", 0.00787402))[0]
NETWORK_INPUT_PX = 256

_TICK_OFF = 2
_ODOM_OFF = 6
_RANGES_OFF = 30
_TOF_CHECKSUM_OFF = 206
_BOXES_OFF = 2
_POSE_OFF = 32
_RESULTS_END = 44
_END_OFF = FRAME_SIZE - 1

_ZERO_PAD = bytes(FRAME_SIZE)
_RANGES_STRUCT = struct.Struct(f"<{NUM_RANGES}H")
_BOXES_STRUCT = struct.Struct(f"<{NUM_BOXES * BOX_FIELDS}b")


class SpiCommand(IntEnum):
    TIMESTAMP = 0
    TOF_MEASUREMENT = 1
    RESULTS = 2


# --- bit-exact float32 <-> Python float ------------------------------------------------
# struct converts through the C float<->double casts, which quiet a signalling NaN. The
# frames are recorded and replayed byte for byte, so NaNs are converted by hand instead.


def f32_from_bits(bits: int) -> float:
    """The Python float holding the float32 with these 32 bits (NaN payload kept)."""
    if (bits & 0x7F800000) == 0x7F800000 and (bits & 0x007FFFFF):
        sign = (bits >> 31) & 1
        mantissa = bits & 0x007FFFFF
        return struct.unpack("<d", struct.pack("<Q", sign << 63 | 0x7FF << 52 | mantissa << 29))[0]
    return struct.unpack("<f", struct.pack("<I", bits))[0]


def f32_to_bits(value: float) -> int:
    """The 32 bits of ``value`` rounded to float32; a NaN from :func:`f32_from_bits` keeps
    its payload. Raises ValueError if the value overflows float32."""
    if value != value:
        bits64 = struct.unpack("<Q", struct.pack("<d", value))[0]
        sign = bits64 >> 63
        mantissa = (bits64 >> 29) & 0x007FFFFF
        if mantissa == 0:  # a double NaN whose payload lives only in the low bits
            mantissa = 0x00400000
        return sign << 31 | 0x7F800000 | mantissa
    try:
        return struct.unpack("<I", struct.pack("<f", value))[0]
    except OverflowError as exc:
        raise ValueError(f"{value!r} does not fit in a float32") from exc


def unpack_f32(data: bytes | memoryview, offset: int, count: int) -> tuple[float, ...]:
    values = struct.unpack_from(f"<{count}f", data, offset)
    if any(v != v for v in values):
        words = struct.unpack_from(f"<{count}I", data, offset)
        values = tuple(f32_from_bits(w) for w in words)
    return values


def pack_f32(values: tuple[float, ...] | list[float], field: str) -> bytes:
    try:
        if any(v != v for v in values):
            return struct.pack(f"<{len(values)}I", *(f32_to_bits(v) for v in values))
        return struct.pack(f"<{len(values)}f", *values)
    except (OverflowError, struct.error, TypeError) as exc:
        raise ValueError(f"{field}: {exc}") from exc


def _f32(value: float) -> float:
    """Round a Python float to float32 the way C's (float) cast does."""
    return struct.unpack("<f", struct.pack("<f", value))[0]


# --- messages -----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class TimestampFrame:
    """STM32 tick (ms, ``xTaskGetTickCount``), sent every 10 ms."""

    tick_ms: int

    COMMAND = SpiCommand.TIMESTAMP

    def encode(self) -> bytes:
        _check_u32(self.tick_ms, "tick_ms")
        buf = bytearray(FRAME_SIZE)
        buf[0] = START_BYTE
        buf[1] = SpiCommand.TIMESTAMP
        struct.pack_into("<I", buf, _TICK_OFF, self.tick_ms)
        struct.pack_into("<I", buf, 6, sum(buf[2:6]))
        buf[_END_OFF] = END_BYTE
        return bytes(buf)


@dataclass(frozen=True, slots=True)
class Odometry:
    """The STM32 state estimate: metres and degrees, as ``stateEstimate.*`` (float32)."""

    x: float
    y: float
    z: float
    roll: float
    pitch: float
    yaw: float

    def as_tuple(self) -> tuple[float, float, float, float, float, float]:
        return (self.x, self.y, self.z, self.roll, self.pitch, self.yaw)


@dataclass(frozen=True, slots=True)
class TofMeasurementFrame:
    """One ToF scan with the state estimate of the moment (15 Hz).

    ``ranges_mm`` holds 88 distances: indices 0..63 the front sensor 8x8 row-major, then 8
    each from the middle row of the right, back and left sensors.
    """

    tick_ms: int
    odometry: Odometry
    ranges_mm: tuple[int, ...]

    COMMAND = SpiCommand.TOF_MEASUREMENT

    def encode(self) -> bytes:
        _check_u32(self.tick_ms, "tick_ms")
        if len(self.ranges_mm) != NUM_RANGES:
            raise ValueError(f"ranges_mm needs {NUM_RANGES} values, got {len(self.ranges_mm)}")
        buf = bytearray(FRAME_SIZE)
        buf[0] = START_BYTE
        buf[1] = SpiCommand.TOF_MEASUREMENT
        struct.pack_into("<I", buf, _TICK_OFF, self.tick_ms)
        buf[_ODOM_OFF:_RANGES_OFF] = pack_f32(self.odometry.as_tuple(), "odometry")
        try:
            _RANGES_STRUCT.pack_into(buf, _RANGES_OFF, *self.ranges_mm)
        except struct.error as exc:
            raise ValueError(f"ranges_mm must be u16 values: {exc}") from exc
        struct.pack_into("<H", buf, _TOF_CHECKSUM_OFF, sum(buf[2:_TOF_CHECKSUM_OFF]))
        buf[_END_OFF] = END_BYTE
        return bytes(buf)


@dataclass(frozen=True, slots=True)
class Box:
    """One detection exactly as on the wire: six int8 values.

    ``x, y`` are the box centre and ``w, h`` its size in units of :data:`BOX_UNIT_PX`
    pixels of the 256-px network input; ``confidence`` is the uint8 network score minus
    128 (scale :data:`CONFIDENCE_UNIT`); ``class_id`` indexes the 13 semantic classes.
    """

    x: int
    y: int
    w: int
    h: int
    confidence: int
    class_id: int

    def as_tuple(self) -> tuple[int, int, int, int, int, int]:
        return (self.x, self.y, self.w, self.h, self.confidence, self.class_id)

    def to_px(self) -> BoxPx:
        """The box in pixels and the confidence in [-1, 1), computed as the firmware does
        (float32 product of the constant and the int8)."""
        return BoxPx(
            cx=_f32(BOX_UNIT_PX * self.x),
            cy=_f32(BOX_UNIT_PX * self.y),
            w=_f32(BOX_UNIT_PX * self.w),
            h=_f32(BOX_UNIT_PX * self.h),
            confidence=_f32(CONFIDENCE_UNIT * self.confidence),
            class_id=self.class_id,
        )


@dataclass(frozen=True, slots=True)
class BoxPx:
    """A box in pixels of the 256-px network input: centre ``cx, cy`` and size ``w, h``."""

    cx: float
    cy: float
    w: float
    h: float
    confidence: float
    class_id: int

    def corners(self) -> tuple[float, float, float, float]:
        """``(x1, y1, x2, y2)``: what the MCL's detection input means to hold (the
        firmware's post-processing gets this wrong, see docs/protocol-gap9.md)."""
        return (
            self.cx - self.w / 2,
            self.cy - self.h / 2,
            self.cx + self.w / 2,
            self.cy + self.h / 2,
        )


@dataclass(frozen=True, slots=True)
class Pose:
    """The GAP9's MCL pose estimate: metres and radians (float32)."""

    x: float
    y: float
    yaw: float


@dataclass(frozen=True, slots=True)
class ResultsFrame:
    """Five detections and the onboard pose estimate (5 Hz, GAP9 -> STM32).

    ``trailer`` is byte 209: 0 as the published firmware sends it, or ``END_BYTE`` as
    DESIGN 2.1 draws it. Keeping it makes decode/encode an exact round trip.
    """

    boxes: tuple[Box, ...]
    pose: Pose
    trailer: int = 0

    COMMAND = SpiCommand.RESULTS

    def boxes_px(self) -> tuple[BoxPx, ...]:
        return tuple(b.to_px() for b in self.boxes)

    def encode(self) -> bytes:
        if len(self.boxes) != NUM_BOXES:
            raise ValueError(f"a RESULTS frame carries {NUM_BOXES} boxes, got {len(self.boxes)}")
        if self.trailer not in (0, END_BYTE):
            raise ValueError(f"trailer must be 0 or 0x45, got {self.trailer!r}")
        buf = bytearray(FRAME_SIZE)
        buf[0] = START_BYTE
        buf[1] = SpiCommand.RESULTS
        try:
            _BOXES_STRUCT.pack_into(buf, _BOXES_OFF, *(v for b in self.boxes for v in b.as_tuple()))
        except struct.error as exc:
            raise ValueError(f"box values must be int8: {exc}") from exc
        buf[_POSE_OFF:_RESULTS_END] = pack_f32((self.pose.x, self.pose.y, self.pose.yaw), "pose")
        buf[_END_OFF] = self.trailer
        return bytes(buf)


SpiFrame = TimestampFrame | TofMeasurementFrame | ResultsFrame


def encode_box_px(
    cx: float, cy: float, w: float, h: float, confidence: float, class_id: int
) -> Box:
    """The wire box nearest to a box in pixels (centre, size) and a confidence in [-1, 1).

    Each value is divided by its unit and rounded to the nearest integer (ties to even,
    Python's ``round``), then clamped to the int8 range [-128, 127]: a box wider than
    127 units (527 px) saturates as an int8 would. ``class_id`` must already be an int8.
    Raises ValueError for NaN or infinite inputs.
    """
    if not -128 <= class_id <= 127:
        raise ValueError(f"class_id {class_id} is not an int8")

    def quantise(value: float, unit: float, name: str) -> int:
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value!r}")
        return max(-128, min(127, round(value / unit)))

    return Box(
        x=quantise(cx, BOX_UNIT_PX, "cx"),
        y=quantise(cy, BOX_UNIT_PX, "cy"),
        w=quantise(w, BOX_UNIT_PX, "w"),
        h=quantise(h, BOX_UNIT_PX, "h"),
        confidence=quantise(confidence, CONFIDENCE_UNIT, "confidence"),
        class_id=class_id,
    )


# --- decoding -----------------------------------------------------------------------------


def decode_frame(data: bytes | bytearray | memoryview) -> SpiFrame:
    """Decode one 210-byte frame; raises a :class:`protocol.DecodeError` subclass."""
    data = bytes(data)
    n = len(data)
    if n < FRAME_SIZE:
        raise TruncatedError(f"frame is {n} bytes, needs {FRAME_SIZE}", field="frame", offset=n)
    if n > FRAME_SIZE:
        raise LengthError(
            f"frame is {n} bytes, exactly {FRAME_SIZE} expected", field="frame", offset=FRAME_SIZE
        )
    if data[0] != START_BYTE:
        raise MagicError(f"start byte is 0x{data[0]:02x}, expected 'S'", field="start", offset=0)
    cmd = data[1]
    if cmd == SpiCommand.TIMESTAMP:
        return _decode_timestamp(data)
    if cmd == SpiCommand.TOF_MEASUREMENT:
        return _decode_tof(data)
    if cmd == SpiCommand.RESULTS:
        return _decode_results(data)
    raise RangeError(f"unknown command 0x{cmd:02x}", field="command", offset=1)


def _check_end(data: bytes) -> None:
    if data[_END_OFF] != END_BYTE:
        raise MagicError(
            f"end byte is 0x{data[_END_OFF]:02x}, expected 'E'", field="end", offset=_END_OFF
        )


def _decode_timestamp(data: bytes) -> TimestampFrame:
    _check_end(data)
    tick, checksum = struct.unpack_from("<II", data, _TICK_OFF)
    expected = data[2] + data[3] + data[4] + data[5]
    if checksum != expected:
        raise ChecksumError(
            f"checksum is {checksum}, bytes 2..5 sum to {expected}", field="checksum", offset=6
        )
    return TimestampFrame(tick_ms=tick)


def _decode_tof(data: bytes) -> TofMeasurementFrame:
    _check_end(data)
    checksum = data[_TOF_CHECKSUM_OFF] | data[_TOF_CHECKSUM_OFF + 1] << 8
    expected = sum(data[2:_TOF_CHECKSUM_OFF])
    if checksum != expected:
        raise ChecksumError(
            f"checksum is {checksum}, bytes 2..205 sum to {expected}",
            field="checksum",
            offset=_TOF_CHECKSUM_OFF,
        )
    if data[208] != 0:
        raise ChecksumError(
            f"checksum byte 2 is 0x{data[208]:02x}, the 16-bit sum leaves it 0",
            field="checksum",
            offset=208,
        )
    tick = struct.unpack_from("<I", data, _TICK_OFF)[0]
    return TofMeasurementFrame(
        tick_ms=tick,
        odometry=Odometry(*unpack_f32(data, _ODOM_OFF, 6)),
        ranges_mm=_RANGES_STRUCT.unpack_from(data, _RANGES_OFF),
    )


def _decode_results(data: bytes) -> ResultsFrame:
    trailer = data[_END_OFF]
    if trailer not in (0, END_BYTE):
        raise MagicError(
            f"byte 209 is 0x{trailer:02x}, expected 0 or 'E'", field="end", offset=_END_OFF
        )
    pad = data[_RESULTS_END:_END_OFF]
    if pad != _ZERO_PAD[_RESULTS_END:_END_OFF]:
        first = next(i for i, b in enumerate(pad) if b)
        raise RangeError(
            f"padding byte is 0x{pad[first]:02x}, the GAP9 leaves bytes 44..208 zero",
            field="padding",
            offset=_RESULTS_END + first,
        )
    raw = _BOXES_STRUCT.unpack_from(data, _BOXES_OFF)
    boxes = tuple(Box(*raw[i : i + BOX_FIELDS]) for i in range(0, len(raw), BOX_FIELDS))
    return ResultsFrame(boxes=boxes, pose=Pose(*unpack_f32(data, _POSE_OFF, 3)), trailer=trailer)


def _check_u32(value: int, name: str) -> None:
    if not isinstance(value, int) or not 0 <= value <= 0xFFFFFFFF:
        raise ValueError(f"{name} must be a u32, got {value!r}")
