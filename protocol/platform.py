"""Link control (port 15), platform version queries (port 13 channel 1) and the console
(port 0): the packets cflib exchanges before anything else when it connects.

Offsets are into the CRTP payload; fields little-endian::

    port 15 ch 0  echo     any 0..30 bytes, sent back unchanged (cflib's latency probe
                           sends [0x00][time f64])
    port 15 ch 1  source   host: any bytes (cflib sends [0x00]);
                           drone: "Bitcraze Crazyflie" + 12 x 0x00 (always 30 bytes)
    port 15 ch 2  sink     any bytes, dropped
    port 15 ch 3  null     see protocol.crtp (check CrtpPacket.is_null before decoding)
    port 13 ch 1  version  [0] -> [0][protocol version i32]   (firmware 2026.08: 12)
                           [1] -> [1][firmware version, ASCII, no NUL]
                           [2] -> [2][device type, ASCII, no NUL]  e.g. "CF2.1"
    port 0  ch 0  console  ASCII text chunks, at most 30 bytes each, no terminator; lines
                           end with "\\n" and may span packets

cflib reads only the first 18 bytes of the source reply and requires them to spell
"Bitcraze Crazyflie"; any other text makes it fall back to a TOC protocol current firmware
no longer speaks.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum
from typing import ClassVar

from protocol.crtp import (
    MAX_DATA_SIZE,
    ConsoleChannel,
    CrtpMessage,
    CrtpPacket,
    LinkChannel,
    PlatformChannel,
    Port,
    check_ascii,
    check_int,
)
from protocol.errors import LengthError, RangeError, TruncatedError

SOURCE_TEXT = "Bitcraze Crazyflie"
CRTP_PROTOCOL_VERSION = 12  # what current firmware reports


def _ascii(data: bytes, start: int, field: str) -> str:
    raw = bytes(data[start:])
    if not raw.isascii():
        bad = next(i for i, b in enumerate(raw) if b > 0x7F)
        raise RangeError("text is not ASCII", field=field, offset=start + bad)
    if b"\x00" in raw:
        raise RangeError("NUL inside text", field=field, offset=start + raw.index(b"\x00"))
    return raw.decode("ascii")


def _bytes_field(name: str, data: bytes) -> bytes:
    if not isinstance(data, bytes):
        raise ValueError(f"{name} must be bytes")
    if len(data) > MAX_DATA_SIZE:
        raise ValueError(f"{name} of {len(data)} bytes exceeds {MAX_DATA_SIZE}")
    return data


def _at_most_30(data: bytes, field: str) -> None:
    if len(data) > MAX_DATA_SIZE:
        raise LengthError("payload longer than 30 bytes", field=field, offset=MAX_DATA_SIZE)


# ---- port 15: link control ----


@dataclass(frozen=True, slots=True)
class LinkEcho(CrtpMessage):
    """Echo, both ways: the drone returns the payload unchanged."""

    PORT: ClassVar[int] = Port.LINKCTRL
    CHANNEL: ClassVar[int] = LinkChannel.ECHO
    data: bytes = b""

    def encode(self) -> bytes:
        return _bytes_field("data", self.data)

    @classmethod
    def decode(cls, data: bytes) -> LinkEcho:
        _at_most_30(data, "data")
        return cls(bytes(data))


@dataclass(frozen=True, slots=True)
class LinkSourceRequest(CrtpMessage):
    """Ask the drone to identify itself; the firmware ignores the payload."""

    PORT: ClassVar[int] = Port.LINKCTRL
    CHANNEL: ClassVar[int] = LinkChannel.SOURCE
    data: bytes = b"\x00"

    def encode(self) -> bytes:
        return _bytes_field("data", self.data)

    @classmethod
    def decode(cls, data: bytes) -> LinkSourceRequest:
        _at_most_30(data, "data")
        return cls(bytes(data))


@dataclass(frozen=True, slots=True)
class LinkSourceReply(CrtpMessage):
    """``text`` zero-padded to 30 bytes (the firmware's reply is always 30 bytes)."""

    PORT: ClassVar[int] = Port.LINKCTRL
    CHANNEL: ClassVar[int] = LinkChannel.SOURCE
    text: str = SOURCE_TEXT

    def encode(self) -> bytes:
        raw = check_ascii("text", self.text)
        if len(raw) > MAX_DATA_SIZE:
            raise ValueError("source text longer than 30 bytes")
        return raw.ljust(MAX_DATA_SIZE, b"\x00")

    @classmethod
    def decode(cls, data: bytes) -> LinkSourceReply:
        if len(data) != MAX_DATA_SIZE:
            e = TruncatedError if len(data) < MAX_DATA_SIZE else LengthError
            raise e(f"source reply of {len(data)} bytes, not 30", field="text", offset=len(data))
        end = data.find(b"\x00")
        if end < 0:
            end = MAX_DATA_SIZE
        text = _ascii(data[:end], 0, "text")
        pad = data[end:]
        if pad.count(0) != len(pad):
            bad = next(i for i, b in enumerate(pad) if b)
            raise RangeError("non-zero byte in padding", field="padding", offset=end + bad)
        return cls(text)

    @property
    def is_crazyflie(self) -> bool:
        """What cflib checks: the text starts with "Bitcraze Crazyflie"."""
        return self.text.startswith(SOURCE_TEXT)


@dataclass(frozen=True, slots=True)
class LinkSink(CrtpMessage):
    """Sink: the drone drops it (bandwidth tests)."""

    PORT: ClassVar[int] = Port.LINKCTRL
    CHANNEL: ClassVar[int] = LinkChannel.SINK
    data: bytes = b""

    def encode(self) -> bytes:
        return _bytes_field("data", self.data)

    @classmethod
    def decode(cls, data: bytes) -> LinkSink:
        _at_most_30(data, "data")
        return cls(bytes(data))


# ---- port 13 channel 1: versions ----


class VersionCmd(IntEnum):
    PROTOCOL = 0
    FIRMWARE = 1
    DEVICE_TYPE = 2


def _version_cmd(data: bytes, cmd: int) -> None:
    if not data:
        raise TruncatedError("empty version packet", field="command", offset=0)
    if data[0] != cmd:
        raise RangeError(f"expected command {cmd}, got {data[0]}", field="command", offset=0)


@dataclass(frozen=True, slots=True)
class VersionRequest(CrtpMessage):
    """``[command]`` with command a :class:`VersionCmd` (cflib sends ``DD 00`` on connect)."""

    PORT: ClassVar[int] = Port.PLATFORM
    CHANNEL: ClassVar[int] = PlatformChannel.VERSION
    command: int = VersionCmd.PROTOCOL

    def encode(self) -> bytes:
        if self.command not in tuple(VersionCmd):
            raise ValueError(f"unknown version command {self.command}")
        return bytes((self.command,))

    @classmethod
    def decode(cls, data: bytes) -> VersionRequest:
        if not data:
            raise TruncatedError("empty version request", field="command", offset=0)
        if data[0] not in tuple(VersionCmd):
            raise RangeError(f"unknown version command {data[0]}", field="command", offset=0)
        if len(data) != 1:
            raise LengthError("version request is 1 byte", field="command", offset=1)
        return cls(data[0])


@dataclass(frozen=True, slots=True)
class ProtocolVersionReply(CrtpMessage):
    """``[0][version i32]`` (5 bytes); cflib reads byte 1 only, so keep it < 256."""

    PORT: ClassVar[int] = Port.PLATFORM
    CHANNEL: ClassVar[int] = PlatformChannel.VERSION
    version: int = CRTP_PROTOCOL_VERSION

    def encode(self) -> bytes:
        return struct.pack("<Bi", VersionCmd.PROTOCOL, check_int("version", self.version, 32))

    @classmethod
    def decode(cls, data: bytes) -> ProtocolVersionReply:
        _version_cmd(data, VersionCmd.PROTOCOL)
        if len(data) != 5:
            e = TruncatedError if len(data) < 5 else LengthError
            raise e("protocol version reply is 5 bytes", field="version", offset=min(len(data), 5))
        return cls(struct.unpack_from("<i", data, 1)[0])


@dataclass(frozen=True, slots=True)
class _TextReply(CrtpMessage):
    PORT: ClassVar[int] = Port.PLATFORM
    CHANNEL: ClassVar[int] = PlatformChannel.VERSION
    COMMAND: ClassVar[int]
    text: str

    def encode(self) -> bytes:
        raw = check_ascii("text", self.text)
        if len(raw) > MAX_DATA_SIZE - 1:
            raise ValueError("version text longer than 29 bytes")
        return bytes((self.COMMAND,)) + raw

    @classmethod
    def _decode_text(cls, data: bytes) -> str:
        _version_cmd(data, cls.COMMAND)
        _at_most_30(data, "text")
        return _ascii(data, 1, "text")


@dataclass(frozen=True, slots=True)
class FirmwareVersionReply(_TextReply):
    """``[1][tag]``, e.g. "2026.08 +2"."""

    COMMAND: ClassVar[int] = VersionCmd.FIRMWARE

    @classmethod
    def decode(cls, data: bytes) -> FirmwareVersionReply:
        return cls(cls._decode_text(data))


@dataclass(frozen=True, slots=True)
class DeviceTypeReply(_TextReply):
    """``[2][name]``, e.g. "CF2.1"."""

    COMMAND: ClassVar[int] = VersionCmd.DEVICE_TYPE

    @classmethod
    def decode(cls, data: bytes) -> DeviceTypeReply:
        return cls(cls._decode_text(data))


VersionReply = ProtocolVersionReply | FirmwareVersionReply | DeviceTypeReply


def decode_version_reply(data: bytes) -> VersionReply:
    """A drone reply on port 13 channel 1."""
    if not data:
        raise TruncatedError("empty version reply", field="command", offset=0)
    if data[0] == VersionCmd.PROTOCOL:
        return ProtocolVersionReply.decode(data)
    if data[0] == VersionCmd.FIRMWARE:
        return FirmwareVersionReply.decode(data)
    if data[0] == VersionCmd.DEVICE_TYPE:
        return DeviceTypeReply.decode(data)
    raise RangeError(f"unknown version command {data[0]}", field="command", offset=0)


decode_version_request = VersionRequest.decode


# ---- port 0: console ----


@dataclass(frozen=True, slots=True)
class ConsoleText(CrtpMessage):
    """One chunk of console output (ASCII, <= 30 bytes, no terminator)."""

    PORT: ClassVar[int] = Port.CONSOLE
    CHANNEL: ClassVar[int] = ConsoleChannel.TEXT
    text: str

    def encode(self) -> bytes:
        raw = check_ascii("text", self.text)
        if len(raw) > MAX_DATA_SIZE:
            raise ValueError("console chunk longer than 30 bytes")
        return raw

    @classmethod
    def decode(cls, data: bytes) -> ConsoleText:
        _at_most_30(data, "text")
        return cls(_ascii(data, 0, "text"))

    @staticmethod
    def chunks(text: str) -> list[ConsoleText]:
        """Split ``text`` into packets the way the firmware's console fills them."""
        raw = check_ascii("text", text)
        return [
            ConsoleText(raw[i : i + MAX_DATA_SIZE].decode("ascii"))
            for i in range(0, len(raw), MAX_DATA_SIZE)
        ]


# ---- whole packets ----

HostPlatformPacket = LinkEcho | LinkSourceRequest | LinkSink | VersionRequest
DronePlatformPacket = LinkEcho | LinkSourceReply | VersionReply | ConsoleText


def decode_request(packet: CrtpPacket) -> HostPlatformPacket:
    """A host packet on port 15 (channels 0-2) or port 13 channel 1.

    Null packets are not messages: check ``packet.is_null`` first (they raise RangeError).
    """
    p, c, d = packet.port, packet.channel, packet.data
    if p == Port.LINKCTRL:
        if c == LinkChannel.ECHO:
            return LinkEcho.decode(d)
        if c == LinkChannel.SOURCE:
            return LinkSourceRequest.decode(d)
        if c == LinkChannel.SINK:
            return LinkSink.decode(d)
        raise RangeError("null packet", field="header", offset=0)
    if p == Port.PLATFORM and c == PlatformChannel.VERSION:
        return decode_version_request(d)
    raise RangeError(f"port {p} channel {c} is not handled here", field="port", offset=0)


def decode_reply(packet: CrtpPacket) -> DronePlatformPacket:
    """A drone packet on port 15 channel 0/1, port 13 channel 1 or port 0."""
    p, c, d = packet.port, packet.channel, packet.data
    if p == Port.LINKCTRL and c == LinkChannel.ECHO:
        return LinkEcho.decode(d)
    if p == Port.LINKCTRL and c == LinkChannel.SOURCE:
        return LinkSourceReply.decode(d)
    if p == Port.PLATFORM and c == PlatformChannel.VERSION:
        return decode_version_reply(d)
    if p == Port.CONSOLE and c == ConsoleChannel.TEXT:
        return ConsoleText.decode(d)
    raise RangeError(f"port {p} channel {c} is not handled here", field="port", offset=0)
