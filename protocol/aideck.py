"""The stock AI-deck image stream (GAP8 ``wifi-img-streamer``; DESIGN 2.3).

CPX function APP (5) from the GAP to the HOST. Each image starts with a packet whose data
is exactly the 11-byte header (packed, little-endian)::

    0 magic u8 = 0xBC | 1 width u16 | 3 height u16 | 5 depth u8 (bytes per pixel)
    | 6 format u8 (0 raw, 1 JPEG) | 7 size u32 (image bytes that follow)

followed by packets of image bytes (at most 1020 each) until ``size`` bytes have come.
There is no end marker, timestamp, counter or checksum; the GAP8 sets the last-packet bit
on every packet. When ``size`` is a multiple of 1020 the GAP8 sends one extra empty
packet, which is accepted and ignored.

:class:`AideckReassembler` follows the stock viewer's rule (header, then bytes by size)
but filters on function and source and reports what does not fit:

- a packet that is not a header while no image is in progress: :class:`MagicError` or
  :class:`LengthError`, the packet is ignored (later ones quietly, until a header);
- a header with an unknown format or a size over ``max_size``: :class:`RangeError`;
- bytes beyond ``size``: :class:`LengthError`, the image is dropped.

While an image is in progress, every packet is image data, even one that looks like a
header: the stream gives no way to tell them apart.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

from protocol.cpx import MAX_DATA, CpxFunction, CpxPacket, CpxTarget
from protocol.errors import DecodeError, LengthError, MagicError, RangeError, TruncatedError

MAGIC = 0xBC
_HEADER = struct.Struct("<BHHBBI")
HEADER_SIZE = _HEADER.size
DEFAULT_MAX_IMAGE = 16 * 1024 * 1024


class AideckFormat(IntEnum):
    RAW = 0
    JPEG = 1


@dataclass(frozen=True, slots=True)
class AideckImageHeader:
    width: int
    height: int
    depth: int
    format: AideckFormat
    size: int

    def encode(self) -> bytes:
        if self.format not in (0, 1):
            raise ValueError(f"unknown format {self.format}")
        try:
            return _HEADER.pack(MAGIC, self.width, self.height, self.depth, self.format, self.size)
        except struct.error as exc:
            raise ValueError(f"header field out of range: {exc}") from exc


@dataclass(frozen=True, slots=True)
class AideckImage:
    header: AideckImageHeader
    data: bytes


def decode_header(data: bytes | bytearray | memoryview) -> AideckImageHeader:
    data = bytes(data)
    n = len(data)
    if n == 0 or data[0] != MAGIC:
        got = f"0x{data[0]:02x}" if n else "nothing"
        raise MagicError(f"header magic is {got}, expected 0xBC", field="magic", offset=0)
    if n < HEADER_SIZE:
        raise TruncatedError(f"header of {n} bytes, needs {HEADER_SIZE}", field="header", offset=n)
    if n > HEADER_SIZE:
        raise LengthError(
            f"header packet of {n} bytes, exactly {HEADER_SIZE} expected",
            field="header",
            offset=HEADER_SIZE,
        )
    _, width, height, depth, fmt, size = _HEADER.unpack(data)
    if fmt not in (0, 1):
        raise RangeError(f"unknown image format {fmt}", field="format", offset=6)
    return AideckImageHeader(
        width=width, height=height, depth=depth, format=AideckFormat(fmt), size=size
    )


@dataclass(slots=True)
class AideckStats:
    packets: int = 0
    images: int = 0
    errors: int = 0
    bytes_dropped: int = 0


class AideckReassembler:
    def __init__(self, max_size: int = DEFAULT_MAX_IMAGE) -> None:
        self.max_size = max_size
        self.stats = AideckStats()
        self._header: AideckImageHeader | None = None
        self._parts: list[bytes] = []
        self._have = 0
        self._discarding = False

    @property
    def in_progress(self) -> bool:
        return self._header is not None

    def push(self, packet: CpxPacket) -> list[AideckImage | DecodeError]:
        """Take one CPX packet; anything but APP from the GAP is ignored (returns [])."""
        if packet.function != CpxFunction.APP or packet.source != CpxTarget.GAP:
            return []
        return self.push_data(packet.data)

    def push_data(self, data: bytes) -> list[AideckImage | DecodeError]:
        self.stats.packets += 1
        n = len(data)
        if self._header is None:
            if n == 0:
                return []  # the GAP8's extra empty packet after a size multiple of 1020
            try:
                header = decode_header(data)
            except DecodeError as exc:
                # Stray image bytes are reported once per run; a broken header always.
                if self._discarding and isinstance(exc, MagicError):
                    self.stats.bytes_dropped += n
                    return []
                self._discarding = True
                return [self._error(exc, n)]
            self._discarding = False
            if header.size > self.max_size:
                self._discarding = True
                return [
                    self._error(
                        RangeError(
                            f"image size {header.size} over the {self.max_size}-byte limit",
                            field="size",
                            offset=7,
                        ),
                        0,
                    )
                ]
            self._header = header
            self._parts = []
            self._have = 0
            return self._complete() if header.size == 0 else []
        have = self._have + n
        size = self._header.size
        if have > size:
            self._header = None
            self._parts = []
            self._discarding = True
            return [
                self._error(
                    LengthError(
                        f"{have - size} bytes beyond the image size {size}",
                        field="data",
                        offset=n - (have - size),
                    ),
                    have,
                )
            ]
        if n:
            self._parts.append(bytes(data))
        self._have = have
        return self._complete() if have == size else []

    def _complete(self) -> list[AideckImage | DecodeError]:
        assert self._header is not None
        image = AideckImage(header=self._header, data=b"".join(self._parts))
        self._header = None
        self._parts = []
        self.stats.images += 1
        return [image]

    def _error(self, exc: DecodeError, dropped: int) -> DecodeError:
        self.stats.errors += 1
        self.stats.bytes_dropped += dropped
        return exc

    def finish(self) -> list[DecodeError]:
        """End of stream: report an unfinished image."""
        if self._header is None:
            return []
        err = TruncatedError(
            f"stream ended with {self._have} of {self._header.size} image bytes",
            field="data",
            offset=0,
        )
        self._header = None
        self._parts = []
        return [self._error(err, self._have)]


def encode_image(
    header: AideckImageHeader,
    data: bytes | bytearray | memoryview,
    *,
    chunk: int = MAX_DATA,
    gap8_empty_tail: bool = True,
) -> list[CpxPacket]:
    """The CPX packets the GAP8 streamer sends for one image: the header packet, then
    ``data`` in chunks of at most ``chunk`` bytes (GAP -> HOST, function APP, last-packet
    bit set). With ``gap8_empty_tail`` an empty packet follows when ``len(data)`` is a
    non-zero multiple of ``chunk``, as the GAP8 example does."""
    if len(data) != header.size:
        raise ValueError(f"header says {header.size} bytes, data has {len(data)}")
    if not 1 <= chunk <= MAX_DATA:
        raise ValueError(f"chunk must be 1..{MAX_DATA}, got {chunk}")
    view = memoryview(data).cast("B")

    def packet(payload: bytes) -> CpxPacket:
        return CpxPacket(CpxTarget.HOST, CpxTarget.GAP, CpxFunction.APP, payload, True)

    out = [packet(header.encode())]
    out.extend(packet(bytes(view[i : i + chunk])) for i in range(0, len(view), chunk))
    if gap8_empty_tail and len(view) and len(view) % chunk == 0:
        out.append(packet(b""))
    return out
