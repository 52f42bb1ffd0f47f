"""CRTP, the Crazyflie's packet layer: one header byte, then 0 to 30 data bytes.

Header byte::

    bit  7 6 5 4 | 3 2       | 1 0
         port    | link bits | channel

- ``port`` (0-15) selects the firmware service (:class:`Port`), ``channel`` (0-3) a
  sub-function of it (the ``*Channel`` enums below).
- The two link bits are not part of the address. cflib always sets them to ``0b11``
  (:data:`HOST_LINK_BITS`); the radio safelink overwrites them with its up/down toggle
  bits; packets the firmware builds itself carry ``0b00``. Decoding keeps them so a packet
  re-encodes to the same byte, but two packets differing only in link bits address the same
  service.
- A packet is at most 31 bytes (:data:`MAX_PACKET_SIZE`), i.e. 30 data bytes
  (:data:`MAX_DATA_SIZE`).
- Null packet: port 15 channel 3, recognised by ``header & 0xF3 == 0xF3`` whatever the link
  bits. The host polls with the single byte ``0xFF``; an empty radio ACK is ``0xF3`` or
  ``0xF7``. Both sides ignore null packets.

Service codecs (:mod:`protocol.log`, :mod:`protocol.param`, :mod:`protocol.commander`,
:mod:`protocol.platform`) work on :attr:`CrtpPacket.data`, the payload after the header;
the offsets in their errors count from the first payload byte. Each message class names
its ``PORT`` and ``CHANNEL`` and has :meth:`CrtpMessage.to_packet` to wrap itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import ClassVar

from protocol.errors import LengthError, TruncatedError

MAX_DATA_SIZE = 30
MAX_PACKET_SIZE = MAX_DATA_SIZE + 1
# cflib's CRTPPacket sets both reserved bits for "legacy support of the bootloader".
HOST_LINK_BITS = 0b11
NULL_MASK = 0xF3
# What cflib's radio driver sends when it has nothing to say.
HOST_NULL_PACKET = b"\xff"


class Port(IntEnum):
    CONSOLE = 0
    PARAM = 2
    COMMANDER = 3  # legacy roll/pitch/yaw/thrust setpoint
    MEM = 4
    LOGGING = 5
    LOCALIZATION = 6
    COMMANDER_GENERIC = 7
    SETPOINT_HL = 8
    SUPERVISOR = 9
    PLATFORM = 13
    DEBUG = 14  # client-side only, the firmware has no service here
    LINKCTRL = 15


class ConsoleChannel(IntEnum):
    TEXT = 0


class ParamChannel(IntEnum):
    TOC = 0
    READ = 1
    WRITE = 2
    MISC = 3


class CommanderChannel(IntEnum):
    RPYT = 0


class MemChannel(IntEnum):
    INFO = 0
    READ = 1
    WRITE = 2


class LogChannel(IntEnum):
    TOC = 0
    CONTROL = 1
    DATA = 2


class LocalizationChannel(IntEnum):
    POSITION = 0
    GENERIC = 1


class CommanderGenericChannel(IntEnum):
    SETPOINT = 0
    META = 1


class SetpointHlChannel(IntEnum):
    COMMAND = 0


class SupervisorChannel(IntEnum):
    INFO = 0
    COMMAND = 1


class PlatformChannel(IntEnum):
    COMMAND = 0
    VERSION = 1
    APPCHANNEL = 2


class LinkChannel(IntEnum):
    ECHO = 0
    SOURCE = 1
    SINK = 2
    NULL = 3


def header_byte(port: int, channel: int, link_bits: int = 0) -> int:
    """The header byte for ``port``/``channel``; ValueError if a field is out of range."""
    if not 0 <= port <= 15:
        raise ValueError(f"CRTP port {port} outside 0..15")
    if not 0 <= channel <= 3:
        raise ValueError(f"CRTP channel {channel} outside 0..3")
    if not 0 <= link_bits <= 3:
        raise ValueError(f"CRTP link bits {link_bits} outside 0..3")
    return port << 4 | link_bits << 2 | channel


def is_null_header(header: int) -> bool:
    """True for a null packet's header (port 15, channel 3, any link bits)."""
    return header & NULL_MASK == NULL_MASK


@dataclass(frozen=True, slots=True)
class CrtpPacket:
    """One CRTP packet. Constructing one with out-of-range fields raises ValueError."""

    port: int
    channel: int
    data: bytes = b""
    link_bits: int = 0

    def __post_init__(self) -> None:
        header_byte(self.port, self.channel, self.link_bits)
        if not isinstance(self.data, bytes):
            raise ValueError("CRTP data must be bytes")
        if len(self.data) > MAX_DATA_SIZE:
            raise ValueError(f"CRTP data of {len(self.data)} bytes exceeds {MAX_DATA_SIZE}")

    @property
    def header(self) -> int:
        return self.port << 4 | self.link_bits << 2 | self.channel

    @property
    def is_null(self) -> bool:
        return is_null_header(self.header)

    def encode(self) -> bytes:
        return bytes((self.header,)) + self.data

    @classmethod
    def decode(cls, raw: bytes) -> CrtpPacket:
        n = len(raw)
        if n == 0:
            raise TruncatedError("empty CRTP packet", field="header", offset=0)
        if n > MAX_PACKET_SIZE:
            raise LengthError(
                f"CRTP packet of {n} bytes exceeds {MAX_PACKET_SIZE}",
                field="data",
                offset=MAX_PACKET_SIZE,
            )
        h = raw[0]
        # Fields taken from one byte are in range by construction; skipping __post_init__
        # keeps the per-packet cost low on the log-data hot path.
        p = object.__new__(cls)
        _set(p, "port", h >> 4)
        _set(p, "channel", h & 0x03)
        _set(p, "data", bytes(raw[1:]))
        _set(p, "link_bits", (h >> 2) & 0x03)
        return p


_set = object.__setattr__


class CrtpMessage:
    """Mixin for service messages: each knows where it travels and how to wrap itself."""

    __slots__ = ()
    PORT: ClassVar[int]
    CHANNEL: ClassVar[int]

    def encode(self) -> bytes:  # pragma: no cover - every subclass defines it
        raise NotImplementedError

    def to_packet(self, link_bits: int = 0) -> CrtpPacket:
        return CrtpPacket(self.PORT, self.CHANNEL, self.encode(), link_bits)


# ---- helpers shared by the service codecs (log, param, commander, platform) ----

_F32_MAX = 3.4028234663852886e38


def check_uint(name: str, value: int, bits: int) -> int:
    """``value`` as an unsigned ``bits``-bit integer, or ValueError."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be an int, got {type(value).__name__}")
    if not 0 <= value < 1 << bits:
        raise ValueError(f"{name}={value} outside u{bits}")
    return value


def check_int(name: str, value: int, bits: int) -> int:
    """``value`` as a signed ``bits``-bit integer, or ValueError."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be an int, got {type(value).__name__}")
    half = 1 << (bits - 1)
    if not -half <= value < half:
        raise ValueError(f"{name}={value} outside i{bits}")
    return value


def check_f32(name: str, value: float) -> float:
    """A finite value that float32 can hold (rounding allowed), or ValueError.

    NaN and infinities are refused: a setpoint carrying them makes the firmware's
    controllers produce NaN motor commands.
    """
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{name} must be a number, got {type(value).__name__}")
    v = float(value)
    if v != v or v in (float("inf"), float("-inf")):
        raise ValueError(f"{name}={value} is not finite")
    if abs(v) > _F32_MAX:
        raise ValueError(f"{name}={value} does not fit a float32")
    return v


def check_ascii(name: str, text: str, *, allow_nul: bool = False) -> bytes:
    """``text`` as ASCII bytes (no NUL unless allowed), or ValueError."""
    if not isinstance(text, str):
        raise ValueError(f"{name} must be a str")
    try:
        raw = text.encode("ascii")
    except UnicodeEncodeError as e:
        raise ValueError(f"{name}={text!r} is not ASCII") from e
    if not allow_nul and b"\x00" in raw:
        raise ValueError(f"{name}={text!r} contains NUL")
    return raw


def require_length(data: bytes, size: int, field: str, base: int = 0) -> None:
    """TruncatedError if ``data`` is shorter than ``size``, LengthError if longer."""
    n = len(data)
    if n < size:
        raise TruncatedError(f"need {size} bytes, got {n}", field=field, offset=base + n)
    if n > size:
        raise LengthError(f"expected {size} bytes, got {n}", field=field, offset=base + size)
