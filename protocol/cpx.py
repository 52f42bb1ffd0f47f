"""CPX, the AI-deck's packet exchange, and its TCP framing on the NINA WiFi link.

Header (2 bytes)::

    byte 0: bits 2..0 destination, bits 5..3 source, bit 6 last packet, bit 7 reserved (0)
    byte 1: bits 5..0 function, bits 7..6 version (must be 0)

TCP framing (DESIGN 2.3; ESP32 ``wifi.c``): ``[u16 LE length = 2 + len(data)][header][data]``.
The WiFi MTU is 1022 bytes of header + data, so ``2 <= length <= 1022``.

Decoders here accept only the targets of :class:`CpxTarget` and the functions of
:class:`CpxFunction`, version 0 and a clear reserved bit; anything else is a
:class:`RangeError`. Being strict is what lets :class:`CpxStreamDecoder` tell a real frame
from garbage when it has lost the framing.

The ``last_packet`` bit is kept but means little: cflib sends 0, the GAP8 sends 1 on
every chunk, so nothing here uses it to delimit messages.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import IntEnum

from protocol.errors import DecodeError, LengthError, RangeError, TruncatedError

HEADER_SIZE = 2
LENGTH_SIZE = 2
WIFI_MTU = 1022  # header + data, ESP32 WIFI_TRANSPORT_MTU
MAX_DATA = WIFI_MTU - HEADER_SIZE
CPX_VERSION = 0


class CpxTarget(IntEnum):
    STM32 = 1
    ESP32 = 2
    HOST = 3  # a WiFi client (us)
    GAP = 4  # the deck's GAP8/GAP9


class CpxFunction(IntEnum):
    SYSTEM = 0x01
    CONSOLE = 0x02
    CRTP = 0x03
    WIFI_CTRL = 0x04
    APP = 0x05
    STREAMER = 0x06  # NanoCockpit-style buffer streamer (protocol.streamer)
    TEST = 0x0E
    BOOTLOADER = 0x0F


_TARGETS = frozenset(int(t) for t in CpxTarget)
_FUNCTIONS = frozenset(int(f) for f in CpxFunction)
_TARGET_BY_VALUE = {int(t): t for t in CpxTarget}
_FUNCTION_BY_VALUE = {int(f): f for f in CpxFunction}


@dataclass(frozen=True, slots=True)
class CpxPacket:
    destination: CpxTarget
    source: CpxTarget
    function: CpxFunction
    data: bytes
    last_packet: bool = False

    def header(self) -> bytes:
        if self.destination not in _TARGETS:
            raise ValueError(f"unknown CPX destination {self.destination!r}")
        if self.source not in _TARGETS:
            raise ValueError(f"unknown CPX source {self.source!r}")
        if self.function not in _FUNCTIONS:
            raise ValueError(f"unknown CPX function {self.function!r}")
        return bytes(
            (
                (0x40 if self.last_packet else 0) | self.source << 3 | self.destination,
                self.function,
            )
        )

    def encode(self) -> bytes:
        """Header + data, without the TCP length."""
        if len(self.data) > MAX_DATA:
            raise ValueError(f"CPX data of {len(self.data)} bytes exceeds the {MAX_DATA} limit")
        return self.header() + bytes(self.data)


def encode_tcp(packet: CpxPacket) -> bytes:
    """The packet as one TCP frame: ``[length u16 LE][header][data]``."""
    body = packet.encode()
    return len(body).to_bytes(2, "little") + body


def _header_error(b0: int, b1: int, base: int) -> DecodeError | None:
    if b1 >> 6 != CPX_VERSION:
        return RangeError(f"CPX version {b1 >> 6}, only 0 exists", field="version", offset=base + 1)
    if b0 & 0x80:
        return RangeError("CPX reserved bit 7 is set", field="reserved", offset=base)
    if (b0 & 7) not in _TARGETS:
        return RangeError(f"unknown destination {b0 & 7}", field="destination", offset=base)
    if (b0 >> 3) & 7 not in _TARGETS:
        return RangeError(f"unknown source {(b0 >> 3) & 7}", field="source", offset=base)
    if (b1 & 0x3F) not in _FUNCTIONS:
        return RangeError(f"unknown function 0x{b1 & 0x3F:02x}", field="function", offset=base + 1)
    return None


def decode_packet(data: bytes | bytearray | memoryview) -> CpxPacket:
    """Decode header + data (a CPX packet without the TCP length)."""
    data = bytes(data)
    n = len(data)
    if n < HEADER_SIZE:
        raise TruncatedError(f"CPX packet of {n} bytes has no header", field="header", offset=n)
    if n > WIFI_MTU:
        raise LengthError(
            f"CPX packet of {n} bytes exceeds the {WIFI_MTU}-byte MTU",
            field="data",
            offset=WIFI_MTU,
        )
    err = _header_error(data[0], data[1], 0)
    if err is not None:
        raise err
    return _make(data[0], data[1], data[2:])


def _make(b0: int, b1: int, payload: bytes) -> CpxPacket:
    return CpxPacket(
        destination=_TARGET_BY_VALUE[b0 & 7],
        source=_TARGET_BY_VALUE[(b0 >> 3) & 7],
        function=_FUNCTION_BY_VALUE[b1 & 0x3F],
        data=payload,
        last_packet=bool(b0 & 0x40),
    )


def decode_tcp_frame(data: bytes | bytearray | memoryview) -> CpxPacket:
    """Decode exactly one TCP frame (length, header, data) and nothing more."""
    data = bytes(data)
    n = len(data)
    if n < LENGTH_SIZE:
        raise TruncatedError(f"TCP frame of {n} bytes has no length", field="length", offset=n)
    length = data[0] | data[1] << 8
    if not HEADER_SIZE <= length <= WIFI_MTU:
        raise LengthError(
            f"length {length} outside {HEADER_SIZE}..{WIFI_MTU}", field="length", offset=0
        )
    if n < LENGTH_SIZE + length:
        raise TruncatedError(
            f"frame needs {LENGTH_SIZE + length} bytes, got {n}", field="data", offset=n
        )
    if n > LENGTH_SIZE + length:
        raise LengthError(
            f"{n - LENGTH_SIZE - length} bytes after the frame",
            field="frame",
            offset=LENGTH_SIZE + length,
        )
    err = _header_error(data[2], data[3], LENGTH_SIZE)
    if err is not None:
        raise err
    return _make(data[2], data[3], data[4:])


# A plausible frame start: a length in 2..1022, then a header _header_error accepts.
# Used only to find the framing again after garbage.
def _plausible_start_regex() -> re.Pattern[bytes]:
    b0 = bytes(
        v for v in range(256) if v & 7 in _TARGETS and (v >> 3) & 7 in _TARGETS and not v & 0x80
    )
    b1 = bytes(_FUNCTIONS)  # version bits 0

    def cls(values: bytes) -> bytes:
        return b"[" + b"".join(re.escape(bytes((v,))) for v in values) + b"]"

    lengths = (
        cls(bytes(range(2, 256))) + b"\x00",
        cls(bytes(range(256))) + b"[\x01\x02]",
        cls(bytes(range(0, 0xFF))) + b"\x03",  # up to 0x03FE = 1022
    )
    return re.compile(b"(?:" + b"|".join(lengths) + b")" + cls(b0) + cls(b1), re.DOTALL)


_PLAUSIBLE = _plausible_start_regex()

# Header byte lookups for the stream decoder's hot loop: None where _header_error objects.
_BYTE0: tuple[tuple[CpxTarget, CpxTarget, bool] | None, ...] = tuple(
    (_TARGET_BY_VALUE[v & 7], _TARGET_BY_VALUE[(v >> 3) & 7], bool(v & 0x40))
    if v & 7 in _TARGETS and (v >> 3) & 7 in _TARGETS and not v & 0x80
    else None
    for v in range(256)
)
_BYTE1: tuple[CpxFunction | None, ...] = tuple(_FUNCTION_BY_VALUE.get(v) for v in range(256))


@dataclass(slots=True)
class CpxStreamStats:
    bytes_fed: int = 0
    packets: int = 0
    errors: int = 0
    bytes_skipped: int = 0
    resyncs: int = 0


class CpxStreamDecoder:
    """Incremental decoder for the CPX TCP byte stream.

    :meth:`feed` takes bytes as they come from the socket, split anywhere, and returns
    the packets completed so far, in order, interleaved with a :class:`DecodeError` for
    each place the stream went wrong. The output depends only on the concatenated bytes,
    never on how they were split.

    On an impossible length (< 2 or > 1022) or a header it does not accept, the decoder
    reports one error (``offset`` counts from the first byte ever fed), drops the first
    byte of the bad frame and scans forward for the next position that looks like a frame
    start (a length in range followed by an acceptable header), counting the bytes it
    skips. It then carries on from there; it never gives up.
    """

    def __init__(self) -> None:
        self.stats = CpxStreamStats()
        self._buf = b""  # unconsumed bytes
        self._base = 0  # stream offset of _buf[0]
        self._syncing = False

    @property
    def buffered(self) -> int:
        """Bytes held waiting for the rest of a frame."""
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview) -> list[CpxPacket | DecodeError]:
        out: list[CpxPacket | DecodeError] = []
        self.stats.bytes_fed += len(data)
        # Immutable bytes: slicing one gives a packet's data in a single copy. The
        # remainder (less than a frame) is copied again on the next feed, which is cheap.
        if self._buf:
            buf = self._buf + data
        else:
            buf = data if type(data) is bytes else bytes(data)
        pos = 0
        end = len(buf)
        stats = self.stats
        byte0 = _BYTE0
        byte1 = _BYTE1
        packet = CpxPacket
        append = out.append
        count = 0
        while True:
            if self._syncing:
                m = _PLAUSIBLE.search(buf, pos)
                if m is None:
                    # Keep the last 3 bytes: they may begin a frame start.
                    keep_from = max(pos, end - 3)
                    stats.bytes_skipped += keep_from - pos
                    pos = keep_from
                    break
                stats.bytes_skipped += m.start() - pos
                pos = m.start()
                self._syncing = False
            if end - pos < 4:
                break
            length = buf[pos] | buf[pos + 1] << 8
            if length < HEADER_SIZE or length > WIFI_MTU:
                append(
                    LengthError(
                        f"impossible frame length {length} (must be {HEADER_SIZE}..{WIFI_MTU})",
                        field="length",
                        offset=self._base + pos,
                    )
                )
                pos = self._lose_sync(pos)
                continue
            route = byte0[buf[pos + 2]]
            fn = byte1[buf[pos + 3]]  # version bits must be 0, so byte 1 is the function
            if route is None or fn is None:
                err = _header_error(buf[pos + 2], buf[pos + 3], self._base + pos + LENGTH_SIZE)
                assert err is not None
                append(err)
                pos = self._lose_sync(pos)
                continue
            stop = pos + LENGTH_SIZE + length
            if stop > end:
                break
            append(packet(route[0], route[1], fn, buf[pos + 4 : stop], route[2]))
            count += 1
            pos = stop
        stats.packets += count
        self._buf = buf[pos:] if pos else buf
        self._base += pos
        return out

    def _lose_sync(self, pos: int) -> int:
        self.stats.errors += 1
        self.stats.resyncs += 1
        self.stats.bytes_skipped += 1
        self._syncing = True
        return pos + 1

    def finish(self) -> list[DecodeError]:
        """End of stream: report bytes left over inside an unfinished frame."""
        left = len(self._buf)
        out: list[DecodeError] = []
        if left and self._syncing:
            self.stats.bytes_skipped += left
        elif left:
            out.append(
                TruncatedError(
                    f"stream ended {left} bytes into a frame",
                    field="frame",
                    offset=self._base,
                )
            )
            self.stats.errors += 1
        self._base += len(self._buf)
        self._buf = b""
        self._syncing = False
        return out
