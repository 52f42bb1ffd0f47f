"""The GAP9 buffer streamer over NINA WiFi (DESIGN 2.3; NanoCockpit-compatible framing).

Buffers travel as CPX packets of function :attr:`CpxFunction.STREAMER` to the HOST. The
CPX data of each packet starts with a command byte::

    BUFFER_BEGIN  [0x10][type u8][size u32][crc32 u32][2 pad] + the first bytes of the buffer
    BUFFER_DATA   [0x11][3 pad]                               + the next bytes

``size`` is the whole buffer's length. ``crc32`` (zlib/IEEE, over the whole buffer) of 0
means "not computed"; a real CRC of 0 is sent as 0xFFFFFFFF. Padding is written as zeros
and ignored on reading. With the 1020-byte WiFi MTU a BEGIN carries up to 1008 buffer
bytes and a DATA packet up to 1016.

Buffer types and their payloads (little-endian):

- IMAGE (0x01): ``[version u8 = 1][width u16][height u16][bpp u8][format u8][frame_id u32]
  [t_gap9_us u64][sync_tick_ms u32][sync_t_gap9_us u64]`` (31 bytes) then the pixels.
  Format 0 raw Bayer BGGR (bpp 1: 8-bit, bpp 2: 10-bit in u16 words), 1 JPEG, 2 RGB888
  (bpp 3). ``t_gap9_us`` is the end of exposure; the sync pair is the newest TIMESTAMP
  frame the GAP9 had and its own clock when it arrived.
- TIME_SYNC (0x02): ``[tick_ms u32][t_gap9_us u64]``.
- RESULTS (0x03): the 210-byte RESULTS frame of :mod:`protocol.spi` then ``[t_gap9_us u64]``.

:class:`StreamerReassembler` rebuilds raw buffers; :func:`decode_buffer` turns one into a
typed message. :func:`encode_buffer` is the sending side (used by the mock drone).

Differences from NanoCockpit's client, on purpose: bytes beyond ``size`` are reported as
an overflow instead of being cut off, and the 0 -> 0xFFFFFFFF CRC rule is applied when
sending (NanoCockpit's sender skips it).
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from enum import IntEnum

from protocol.cpx import MAX_DATA, CpxFunction, CpxPacket, CpxTarget
from protocol.errors import (
    ChecksumError,
    DecodeError,
    LengthError,
    RangeError,
    SequenceError,
    TruncatedError,
)
from protocol.spi import FRAME_SIZE, ResultsFrame, decode_frame

BEGIN_HEADER_SIZE = 12
DATA_HEADER_SIZE = 4
NO_CRC = 0
CRC_ZERO_SENT_AS = 0xFFFFFFFF
DEFAULT_MAX_BUFFER = 16 * 1024 * 1024

_BEGIN = struct.Struct("<BBII2x")
_DATA_HEADER = b"\x11\x00\x00\x00"


class StreamerCommand(IntEnum):
    BUFFER_BEGIN = 0x10
    BUFFER_DATA = 0x11


class BufferType(IntEnum):
    IMAGE = 0x01
    TIME_SYNC = 0x02
    RESULTS = 0x03


class ImageFormat(IntEnum):
    RAW_BAYER_BGGR = 0
    JPEG = 1
    RGB888 = 2


def crc32_for_wire(payload: bytes | bytearray | memoryview) -> int:
    """The CRC field value for ``payload``: its crc32, with 0 sent as 0xFFFFFFFF."""
    crc = zlib.crc32(payload)
    return crc if crc else CRC_ZERO_SENT_AS


# --- packet level -----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class BufferBegin:
    buffer_type: int
    size: int
    crc32: int
    chunk: bytes

    def encode(self) -> bytes:
        if not 0 <= self.buffer_type <= 0xFF:
            raise ValueError(f"buffer type must be a u8, got {self.buffer_type}")
        if not 0 <= self.size <= 0xFFFFFFFF or not 0 <= self.crc32 <= 0xFFFFFFFF:
            raise ValueError("size and crc32 must be u32")
        if len(self.chunk) > self.size:
            raise ValueError("the first chunk is longer than the buffer")
        return _BEGIN.pack(
            StreamerCommand.BUFFER_BEGIN, self.buffer_type, self.size, self.crc32
        ) + (bytes(self.chunk))


@dataclass(frozen=True, slots=True)
class BufferData:
    chunk: bytes

    def encode(self) -> bytes:
        return _DATA_HEADER + bytes(self.chunk)


def decode_streamer_packet(data: bytes | bytearray | memoryview) -> BufferBegin | BufferData:
    """Decode the CPX data of one streamer packet."""
    data = bytes(data)
    n = len(data)
    if n < 1:
        raise TruncatedError("empty streamer packet", field="command", offset=0)
    cmd = data[0]
    if cmd == StreamerCommand.BUFFER_BEGIN:
        if n < BEGIN_HEADER_SIZE:
            raise TruncatedError(
                f"BUFFER_BEGIN of {n} bytes, header needs {BEGIN_HEADER_SIZE}",
                field="size",
                offset=n,
            )
        _, btype, size, crc = _BEGIN.unpack_from(data)
        chunk = data[BEGIN_HEADER_SIZE:]
        if len(chunk) > size:
            raise LengthError(
                f"BUFFER_BEGIN carries {len(chunk)} bytes of a {size}-byte buffer",
                field="chunk",
                offset=BEGIN_HEADER_SIZE + size,
            )
        return BufferBegin(buffer_type=btype, size=size, crc32=crc, chunk=chunk)
    if cmd == StreamerCommand.BUFFER_DATA:
        if n < DATA_HEADER_SIZE:
            raise TruncatedError(
                f"BUFFER_DATA of {n} bytes, header needs {DATA_HEADER_SIZE}",
                field="padding",
                offset=n,
            )
        return BufferData(chunk=data[DATA_HEADER_SIZE:])
    raise RangeError(f"unknown streamer command 0x{cmd:02x}", field="command", offset=0)


# --- reassembly ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class StreamerBuffer:
    """A reassembled buffer; ``crc32`` is the field as received (0: none was sent)."""

    buffer_type: int
    data: bytes
    crc32: int


@dataclass(slots=True)
class StreamerStats:
    packets: int = 0
    buffers: int = 0
    errors: int = 0
    bytes_dropped: int = 0


class StreamerReassembler:
    """Rebuilds buffers from streamer packets.

    :meth:`push` returns completed :class:`StreamerBuffer` s and a :class:`DecodeError`
    for each problem, in order:

    - a malformed packet (:func:`decode_streamer_packet` errors): the packet is ignored;
    - a size over ``max_size``: :class:`RangeError`, the buffer is ignored;
    - DATA without a BEGIN: :class:`SequenceError`, the packet is ignored;
      later DATA packets are dropped quietly (counted in ``stats.bytes_dropped``) until
      the next BEGIN, as are those following any buffer dropped for an error below;
    - a BEGIN while a buffer is unfinished: :class:`SequenceError` for the unfinished one
      (dropped), then the new buffer starts;
    - bytes beyond ``size``: :class:`LengthError`, the buffer is dropped;
    - a CRC mismatch: :class:`ChecksumError`, the buffer is dropped.

    Error offsets count from the start of the CPX data of the packet at fault.
    """

    def __init__(self, max_size: int = DEFAULT_MAX_BUFFER) -> None:
        self.max_size = max_size
        self.stats = StreamerStats()
        self._type = 0
        self._size = 0
        self._crc = 0
        self._parts: list[bytes | memoryview] | None = None
        self._have = 0
        # After a buffer is dropped, its remaining DATA packets are dropped quietly
        # (counted in bytes_dropped) until the next BEGIN: one error per fault, not per packet.
        self._discarding = False

    @property
    def in_progress(self) -> bool:
        return self._parts is not None

    def push(self, packet: CpxPacket) -> list[StreamerBuffer | DecodeError]:
        """Take one CPX packet; packets of other functions are ignored (return [])."""
        if packet.function != CpxFunction.STREAMER:
            return []
        data = packet.data
        # The common case, inlined (this runs for every 1 KB of image): BUFFER_DATA that
        # does not finish the buffer.
        parts = self._parts
        if parts is not None:
            n = len(data)
            if n >= DATA_HEADER_SIZE and data[0] == 0x11:  # BUFFER_DATA
                have = self._have + n - DATA_HEADER_SIZE
                if have < self._size:
                    self.stats.packets += 1
                    parts.append(memoryview(data)[DATA_HEADER_SIZE:])
                    self._have = have
                    return []
        return self.push_data(data)

    def push_data(self, data: bytes) -> list[StreamerBuffer | DecodeError]:
        """Take the CPX data of one streamer packet."""
        self.stats.packets += 1
        n = len(data)
        if n >= DATA_HEADER_SIZE and data[0] == 0x11:  # BUFFER_DATA, the common case
            parts = self._parts
            if parts is not None:
                have = self._have + n - DATA_HEADER_SIZE
                if have < self._size:
                    # Views, not copies: b"".join copies each chunk once at the end.
                    parts.append(memoryview(data)[DATA_HEADER_SIZE:])
                    self._have = have
                    return []
                return self._add(memoryview(data)[DATA_HEADER_SIZE:], DATA_HEADER_SIZE)
            if self._discarding:
                self.stats.bytes_dropped += n - DATA_HEADER_SIZE
                return []
            self._discarding = True
            return [
                self._error(
                    SequenceError("BUFFER_DATA without a BUFFER_BEGIN", field="command", offset=0),
                    n - DATA_HEADER_SIZE,
                )
            ]
        try:
            pkt = decode_streamer_packet(data)
        except DecodeError as exc:
            return [self._error(exc, n)]
        out: list[StreamerBuffer | DecodeError] = []
        assert isinstance(pkt, BufferBegin)  # DATA was handled above
        self._discarding = False
        if self._parts is not None:
            out.append(
                self._error(
                    SequenceError(
                        f"BUFFER_BEGIN while a buffer had {self._have} of {self._size} bytes",
                        field="command",
                        offset=0,
                    ),
                    self._have,
                )
            )
            self._parts = None
        if pkt.size > self.max_size:
            out.append(
                self._error(
                    RangeError(
                        f"buffer size {pkt.size} over the {self.max_size}-byte limit",
                        field="size",
                        offset=2,
                    ),
                    len(pkt.chunk),
                )
            )
            self._discarding = True
            return out
        self._type, self._size, self._crc = pkt.buffer_type, pkt.size, pkt.crc32
        self._parts = []
        self._have = 0
        out.extend(self._add(pkt.chunk, BEGIN_HEADER_SIZE))
        return out

    def _add(
        self, chunk: bytes | memoryview, chunk_offset: int
    ) -> list[StreamerBuffer | DecodeError]:
        parts = self._parts
        assert parts is not None
        have = self._have + len(chunk)
        if have > self._size:
            self._parts = None
            self._discarding = True
            return [
                self._error(
                    LengthError(
                        f"{have - self._size} bytes beyond the buffer size {self._size}",
                        field="chunk",
                        offset=chunk_offset + len(chunk) - (have - self._size),
                    ),
                    have,
                )
            ]
        if chunk:
            parts.append(chunk)
        self._have = have
        if have < self._size:
            return []
        self._parts = None
        payload = b"".join(parts)
        if self._crc != NO_CRC:
            actual = crc32_for_wire(payload)
            if actual != self._crc:
                return [
                    self._error(
                        ChecksumError(
                            f"crc32 0x{actual:08x} but the BEGIN said 0x{self._crc:08x}",
                            field="crc32",
                            offset=6,
                        ),
                        have,
                    )
                ]
        self.stats.buffers += 1
        return [StreamerBuffer(buffer_type=self._type, data=payload, crc32=self._crc)]

    def _error(self, exc: DecodeError, dropped: int) -> DecodeError:
        self.stats.errors += 1
        self.stats.bytes_dropped += dropped
        return exc

    def finish(self) -> list[DecodeError]:
        """End of stream: report an unfinished buffer."""
        if self._parts is None:
            return []
        err = TruncatedError(
            f"stream ended with {self._have} of {self._size} bytes of a buffer",
            field="chunk",
            offset=0,
        )
        self._parts = None
        return [self._error(err, self._have)]


# --- buffer payloads ----------------------------------------------------------------------

_IMAGE = struct.Struct("<BHHBBIQIQ")
IMAGE_HEADER_SIZE = _IMAGE.size
IMAGE_VERSION = 1
_TIME_SYNC = struct.Struct("<IQ")
RESULTS_BUFFER_SIZE = FRAME_SIZE + 8


@dataclass(frozen=True, slots=True)
class ImageBuffer:
    width: int
    height: int
    bpp: int
    format: ImageFormat
    frame_id: int
    t_gap9_us: int
    sync_tick_ms: int
    sync_t_gap9_us: int
    pixels: bytes

    BUFFER_TYPE = BufferType.IMAGE

    def encode(self) -> bytes:
        _check_image(self.width, self.height, self.bpp, self.format, len(self.pixels), ValueError)
        try:
            head = _IMAGE.pack(
                IMAGE_VERSION,
                self.width,
                self.height,
                self.bpp,
                self.format,
                self.frame_id,
                self.t_gap9_us,
                self.sync_tick_ms,
                self.sync_t_gap9_us,
            )
        except struct.error as exc:
            raise ValueError(f"image header field out of range: {exc}") from exc
        return head + bytes(self.pixels)


@dataclass(frozen=True, slots=True)
class TimeSyncBuffer:
    tick_ms: int
    t_gap9_us: int

    BUFFER_TYPE = BufferType.TIME_SYNC

    def encode(self) -> bytes:
        try:
            return _TIME_SYNC.pack(self.tick_ms, self.t_gap9_us)
        except struct.error as exc:
            raise ValueError(f"time sync field out of range: {exc}") from exc


@dataclass(frozen=True, slots=True)
class ResultsBuffer:
    frame: ResultsFrame
    t_gap9_us: int

    BUFFER_TYPE = BufferType.RESULTS

    def encode(self) -> bytes:
        if not 0 <= self.t_gap9_us < 1 << 64:
            raise ValueError(f"t_gap9_us must be a u64, got {self.t_gap9_us}")
        return self.frame.encode() + struct.pack("<Q", self.t_gap9_us)


StreamerMessage = ImageBuffer | TimeSyncBuffer | ResultsBuffer


def _check_image(width: int, height: int, bpp: int, fmt: int, n: int, exc_type: type) -> None:
    """Shared by the decoder (raising DecodeErrors) and the encoder (ValueError)."""

    def fail(cls: type[DecodeError], message: str, field: str, offset: int) -> None:
        if exc_type is ValueError:
            raise ValueError(message)
        raise cls(message, field=field, offset=offset)

    if fmt not in (0, 1, 2):
        fail(RangeError, f"unknown image format {fmt}", "format", 6)
    if fmt == ImageFormat.JPEG:
        if n == 0:
            fail(LengthError, "JPEG image without data", "pixels", IMAGE_HEADER_SIZE)
        return
    if width == 0 or height == 0:
        fail(RangeError, f"image of {width}x{height} pixels", "width", 1)
    if fmt == ImageFormat.RAW_BAYER_BGGR and bpp not in (1, 2):
        fail(RangeError, f"raw Bayer with {bpp} bytes per pixel (1 or 2)", "bpp", 5)
    if fmt == ImageFormat.RGB888 and bpp != 3:
        fail(RangeError, f"RGB888 with {bpp} bytes per pixel (3)", "bpp", 5)
    expected = width * height * bpp
    if n != expected:
        fail(
            LengthError,
            f"{width}x{height}x{bpp} image needs {expected} pixel bytes, got {n}",
            "pixels",
            IMAGE_HEADER_SIZE + min(n, expected),
        )


def decode_image(payload: bytes | bytearray | memoryview) -> ImageBuffer:
    payload = bytes(payload)
    if len(payload) < IMAGE_HEADER_SIZE:
        raise TruncatedError(
            f"image buffer of {len(payload)} bytes, header needs {IMAGE_HEADER_SIZE}",
            field="header",
            offset=len(payload),
        )
    version, width, height, bpp, fmt, frame_id, t_us, sync_tick, sync_us = _IMAGE.unpack_from(
        payload
    )
    if version != IMAGE_VERSION:
        raise RangeError(f"image header version {version}, expected 1", field="version", offset=0)
    pixels = payload[IMAGE_HEADER_SIZE:]
    _check_image(width, height, bpp, fmt, len(pixels), DecodeError)
    return ImageBuffer(
        width=width,
        height=height,
        bpp=bpp,
        format=ImageFormat(fmt),
        frame_id=frame_id,
        t_gap9_us=t_us,
        sync_tick_ms=sync_tick,
        sync_t_gap9_us=sync_us,
        pixels=pixels,
    )


def decode_time_sync(payload: bytes | bytearray | memoryview) -> TimeSyncBuffer:
    n = len(payload)
    if n != _TIME_SYNC.size:
        cls = TruncatedError if n < _TIME_SYNC.size else LengthError
        raise cls(
            f"TIME_SYNC buffer of {n} bytes, exactly {_TIME_SYNC.size} expected",
            field="t_gap9_us" if n < _TIME_SYNC.size else "buffer",
            offset=min(n, _TIME_SYNC.size),
        )
    tick, t_us = _TIME_SYNC.unpack(bytes(payload))
    return TimeSyncBuffer(tick_ms=tick, t_gap9_us=t_us)


def decode_results(payload: bytes | bytearray | memoryview) -> ResultsBuffer:
    payload = bytes(payload)
    n = len(payload)
    if n != RESULTS_BUFFER_SIZE:
        cls = TruncatedError if n < RESULTS_BUFFER_SIZE else LengthError
        raise cls(
            f"RESULTS buffer of {n} bytes, exactly {RESULTS_BUFFER_SIZE} expected",
            field="frame"
            if n < FRAME_SIZE
            else ("t_gap9_us" if n < RESULTS_BUFFER_SIZE else "buffer"),
            offset=min(n, RESULTS_BUFFER_SIZE),
        )
    frame = decode_frame(payload[:FRAME_SIZE])
    if not isinstance(frame, ResultsFrame):
        raise RangeError(
            f"RESULTS buffer holds a {type(frame).__name__}", field="command", offset=1
        )
    return ResultsBuffer(frame=frame, t_gap9_us=struct.unpack_from("<Q", payload, FRAME_SIZE)[0])


def decode_buffer(buffer: StreamerBuffer) -> StreamerMessage:
    """The typed message in a reassembled buffer (error offsets count from its start)."""
    btype = buffer.buffer_type
    if btype == BufferType.IMAGE:
        return decode_image(buffer.data)
    if btype == BufferType.TIME_SYNC:
        return decode_time_sync(buffer.data)
    if btype == BufferType.RESULTS:
        return decode_results(buffer.data)
    raise RangeError(f"unknown buffer type 0x{btype:02x}", field="type", offset=1)


def encode_buffer(
    buffer_type: int,
    payload: bytes | bytearray | memoryview,
    *,
    chunk: int = MAX_DATA,
    crc: bool = True,
    destination: CpxTarget = CpxTarget.HOST,
    source: CpxTarget = CpxTarget.GAP,
    last_packet: bool = True,
) -> list[CpxPacket]:
    """Cut ``payload`` into streamer CPX packets of at most ``chunk`` data bytes each.

    ``chunk`` counts the streamer header too (it is the CPX data size), so BEGIN carries
    ``chunk - 12`` buffer bytes and each DATA ``chunk - 4``; it must be 13..1020. An empty
    payload is a lone BEGIN with size 0. ``last_packet`` is set on every packet, as the
    GAP8's CPX routes do.
    """
    if not BEGIN_HEADER_SIZE < chunk <= MAX_DATA:
        raise ValueError(f"chunk must be {BEGIN_HEADER_SIZE + 1}..{MAX_DATA}, got {chunk}")
    if not 0 <= buffer_type <= 0xFF:
        raise ValueError(f"buffer type must be a u8, got {buffer_type}")
    view = memoryview(payload).cast("B")
    size = len(view)
    if size > 0xFFFFFFFF:
        raise ValueError("buffer larger than 4 GiB")
    crc_field = crc32_for_wire(view) if crc else NO_CRC
    first = chunk - BEGIN_HEADER_SIZE
    head = _BEGIN.pack(StreamerCommand.BUFFER_BEGIN, buffer_type, size, crc_field)
    packets = [
        CpxPacket(destination, source, CpxFunction.STREAMER, head + view[:first], last_packet)
    ]
    step = chunk - DATA_HEADER_SIZE
    for start in range(first, size, step):
        packets.append(
            CpxPacket(
                destination,
                source,
                CpxFunction.STREAMER,
                _DATA_HEADER + view[start : start + step],
                last_packet,
            )
        )
    return packets


def encode_message(message: StreamerMessage, **kwargs: object) -> list[CpxPacket]:
    """:func:`encode_buffer` for a typed message (keyword arguments passed on)."""
    return encode_buffer(message.BUFFER_TYPE, message.encode(), **kwargs)  # type: ignore[arg-type]
