"""Param service, CRTP port 2: the parameter TOC, reads, writes and the misc channel.

Offsets are into the CRTP payload; fields little-endian; parameter ids are u16.

Channel 0, TOC (host request -> drone reply)::

    GET_INFO_V2  [0x03]             -> [0x03][count u16][crc u32]                    (7 bytes)
    GET_ITEM_V2  [0x02][index u16]  -> [0x02][index u16][type u8][group\\0][name\\0]
                                       or [0x02] alone when index >= count

Channel 1, read:  ``[id u16]`` -> ``[id u16][status u8][value]`` (status 0), or
``[id u16][status]`` with an errno (ENOENT 2 for an unknown id).

Channel 2, write: ``[id u16][value]`` -> the same bytes echoed back; ``[id u16][2]`` for
an unknown id (indistinguishable from the echo of a 1-byte value 2: the host must know
the type); a read-only parameter gets no reply at all.

Channel 3, misc (the commands implemented here)::

    VALUE_UPDATED         0x01  drone -> host  [0x01][id u16][value]
    GET_EXTENDED_TYPE_V2  0x07  [0x07][id u16] -> [0x07][id u16][0][ext u8] | [0x07][id u16][errno]

Type byte (TOC item)::

    bit  7      6          5     4         3         2      1 0
         group  read-only  core  extended  unsigned  float  size (0=1, 1=2, 2=4, 3=8 bytes)

The group bit marks group entries inside the firmware and is never sent. cflib asks for
the extended type (GET_EXTENDED_TYPE_V2) of every parameter whose type has bit 0x10 before
it reports "connected"; extended type bit 0 = persistent.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum
from types import MappingProxyType
from typing import ClassVar

from protocol.crtp import MAX_DATA_SIZE, CrtpMessage, CrtpPacket, ParamChannel, Port, check_uint
from protocol.errors import LengthError, RangeError, TruncatedError
from protocol.log import decode_toc_names, encode_toc_names

PARAM_SIZE_MASK = 0x03
PARAM_FLOAT = 0x04
PARAM_UNSIGNED = 0x08
PARAM_EXTENDED = 0x10
PARAM_CORE = 0x20
PARAM_READ_ONLY = 0x40
PARAM_GROUP = 0x80  # internal to the firmware, never on the wire
PARAM_EXTENDED_PERSISTENT = 0x01  # bit in the extended type byte

ENOENT = 2  # status for an unknown parameter id


class ParamTypeCode(IntEnum):
    """Low nibble of the type byte. 64-bit and double exist in cflib only."""

    INT8 = 0x00
    INT16 = 0x01
    INT32 = 0x02
    INT64 = 0x03
    FP16 = 0x05
    FLOAT = 0x06
    DOUBLE = 0x07
    UINT8 = 0x08
    UINT16 = 0x09
    UINT32 = 0x0A
    UINT64 = 0x0B


PARAM_TYPE_STRUCT: Mapping[int, str] = MappingProxyType(
    {0x0: "b", 0x1: "h", 0x2: "i", 0x3: "q", 0x5: "e", 0x6: "f", 0x7: "d",
     0x8: "B", 0x9: "H", 0xA: "I", 0xB: "Q"}
)  # fmt: skip
_VALUE_SIZES = frozenset((1, 2, 4, 8))


class ParamTocCmd(IntEnum):
    GET_ITEM_V2 = 0x02
    GET_INFO_V2 = 0x03


class ParamMiscCmd(IntEnum):
    SET_BY_NAME = 0x00
    VALUE_UPDATED = 0x01
    GET_EXTENDED_TYPE = 0x02  # deprecated, cflib uses it below protocol 11
    PERSISTENT_STORE = 0x03
    PERSISTENT_GET_STATE = 0x04
    PERSISTENT_CLEAR = 0x05
    GET_DEFAULT_VALUE = 0x06
    GET_EXTENDED_TYPE_V2 = 0x07
    GET_DEFAULT_VALUE_V2 = 0x08


@dataclass(frozen=True, slots=True)
class ParamType:
    """A decoded type byte: the value code (:class:`ParamTypeCode`) plus flag bits."""

    code: int
    extended: bool = False
    core: bool = False
    read_only: bool = False

    def __post_init__(self) -> None:
        if self.code not in PARAM_TYPE_STRUCT:
            raise ValueError(f"unknown param type code 0x{self.code:02x}")

    @classmethod
    def from_byte(cls, b: int, offset: int = 0) -> ParamType:
        """RangeError (a DecodeError) for an unknown code or the group bit."""
        code = b & 0x0F
        if code not in PARAM_TYPE_STRUCT:
            raise RangeError(f"unknown param type code 0x{code:x}", field="type", offset=offset)
        if b & PARAM_GROUP:
            raise RangeError("group bit set in a parameter type", field="type", offset=offset)
        return cls(code, bool(b & PARAM_EXTENDED), bool(b & PARAM_CORE), bool(b & PARAM_READ_ONLY))

    @property
    def byte(self) -> int:
        return (
            self.code
            | (PARAM_EXTENDED if self.extended else 0)
            | (PARAM_CORE if self.core else 0)
            | (PARAM_READ_ONLY if self.read_only else 0)
        )

    @property
    def size(self) -> int:
        return 1 << (self.code & PARAM_SIZE_MASK)

    @property
    def is_float(self) -> bool:
        return bool(self.code & PARAM_FLOAT)

    @property
    def is_unsigned(self) -> bool:
        return bool(self.code & PARAM_UNSIGNED)

    @property
    def struct_format(self) -> str:
        return "<" + PARAM_TYPE_STRUCT[self.code]

    def pack(self, value: int | float) -> bytes:
        """The value's wire bytes; ValueError if it does not fit the type."""
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError("param value must be a number")
        if not self.is_float and not isinstance(value, int):
            raise ValueError(f"integer param type 0x{self.code:x} needs an int")
        try:
            return struct.pack(self.struct_format, value)
        except (struct.error, OverflowError) as e:
            raise ValueError(f"{value!r} does not fit param type 0x{self.code:x}: {e}") from None

    def unpack(self, raw: bytes, offset: int = 0) -> int | float:
        """Decode ``raw`` (exactly :attr:`size` bytes) as this type."""
        if len(raw) != self.size:
            cls = TruncatedError if len(raw) < self.size else LengthError
            raise cls(
                f"value of {len(raw)} bytes for a {self.size}-byte type",
                field="value",
                offset=offset + min(len(raw), self.size),
            )
        return struct.unpack(self.struct_format, raw)[0]


def _check_value_bytes(value: bytes, room: int) -> None:
    if not isinstance(value, bytes):
        raise ValueError("value must be bytes")
    if len(value) not in _VALUE_SIZES or len(value) > room:
        raise ValueError(f"value of {len(value)} bytes is not a param value size")


def _decode_value_bytes(data: bytes, start: int) -> bytes:
    value = bytes(data[start:])
    if len(value) not in _VALUE_SIZES:
        cls = TruncatedError if len(value) == 0 else LengthError
        raise cls(f"value of {len(value)} bytes is not 1, 2, 4 or 8", field="value", offset=start)
    return value


def _expect(data: bytes, cmd: int, what: str) -> None:
    if not data:
        raise TruncatedError(f"empty {what}", field="command", offset=0)
    if data[0] != cmd:
        raise RangeError(
            f"expected command 0x{cmd:02x}, got 0x{data[0]:02x}", field="command", offset=0
        )


# ---- channel 0: TOC ----


@dataclass(frozen=True, slots=True)
class ParamTocInfoRequest(CrtpMessage):
    PORT: ClassVar[int] = Port.PARAM
    CHANNEL: ClassVar[int] = ParamChannel.TOC

    def encode(self) -> bytes:
        return b"\x03"

    @classmethod
    def decode(cls, data: bytes) -> ParamTocInfoRequest:
        _expect(data, ParamTocCmd.GET_INFO_V2, "TOC request")
        if len(data) != 1:
            raise LengthError("GET_INFO_V2 request is 1 byte", field="command", offset=1)
        return cls()


@dataclass(frozen=True, slots=True)
class ParamTocItemRequest(CrtpMessage):
    PORT: ClassVar[int] = Port.PARAM
    CHANNEL: ClassVar[int] = ParamChannel.TOC
    index: int

    def encode(self) -> bytes:
        return struct.pack("<BH", ParamTocCmd.GET_ITEM_V2, check_uint("index", self.index, 16))

    @classmethod
    def decode(cls, data: bytes) -> ParamTocItemRequest:
        _expect(data, ParamTocCmd.GET_ITEM_V2, "TOC request")
        if len(data) != 3:
            e = TruncatedError if len(data) < 3 else LengthError
            raise e("GET_ITEM_V2 request is 3 bytes", field="index", offset=min(len(data), 3))
        return cls(data[1] | data[2] << 8)


@dataclass(frozen=True, slots=True)
class ParamTocInfo(CrtpMessage):
    """Reply to GET_INFO_V2 (7 bytes; unlike the log TOC, no block/op limits)."""

    PORT: ClassVar[int] = Port.PARAM
    CHANNEL: ClassVar[int] = ParamChannel.TOC
    count: int
    crc: int

    def encode(self) -> bytes:
        return struct.pack(
            "<BHI",
            ParamTocCmd.GET_INFO_V2,
            check_uint("count", self.count, 16),
            check_uint("crc", self.crc, 32),
        )

    @classmethod
    def decode(cls, data: bytes) -> ParamTocInfo:
        _expect(data, ParamTocCmd.GET_INFO_V2, "TOC reply")
        if len(data) != 7:
            e = TruncatedError if len(data) < 7 else LengthError
            raise e("GET_INFO_V2 reply is 7 bytes", field="toc_info", offset=min(len(data), 7))
        _, count, crc = struct.unpack("<BHI", data)
        return cls(count, crc)


@dataclass(frozen=True, slots=True)
class ParamTocItem(CrtpMessage):
    PORT: ClassVar[int] = Port.PARAM
    CHANNEL: ClassVar[int] = ParamChannel.TOC
    index: int
    type: ParamType
    group: str
    name: str

    def encode(self) -> bytes:
        out = struct.pack(
            "<BHB", ParamTocCmd.GET_ITEM_V2, check_uint("index", self.index, 16), self.type.byte
        ) + encode_toc_names(self.group, self.name)
        if len(out) > MAX_DATA_SIZE:
            raise ValueError(f"TOC item {self.group}.{self.name} takes {len(out)} > 30 bytes")
        return out

    @classmethod
    def decode(cls, data: bytes) -> ParamTocItem:
        _expect(data, ParamTocCmd.GET_ITEM_V2, "TOC reply")
        if len(data) > MAX_DATA_SIZE:
            raise LengthError("TOC item longer than 30 bytes", field="name", offset=MAX_DATA_SIZE)
        if len(data) < 4:
            raise TruncatedError("TOC item shorter than 4 bytes", field="type", offset=len(data))
        ptype = ParamType.from_byte(data[3], offset=3)
        group, name = decode_toc_names(data, 4)
        return cls(data[1] | data[2] << 8, ptype, group, name)


@dataclass(frozen=True, slots=True)
class ParamTocOutOfRange(CrtpMessage):
    """The 1-byte reply ``[0x02]`` to GET_ITEM_V2 past the end of the TOC."""

    PORT: ClassVar[int] = Port.PARAM
    CHANNEL: ClassVar[int] = ParamChannel.TOC

    def encode(self) -> bytes:
        return b"\x02"

    @classmethod
    def decode(cls, data: bytes) -> ParamTocOutOfRange:
        _expect(data, ParamTocCmd.GET_ITEM_V2, "TOC reply")
        if len(data) != 1:
            raise LengthError("out-of-range reply is 1 byte", field="command", offset=1)
        return cls()


ParamTocRequest = ParamTocInfoRequest | ParamTocItemRequest
ParamTocReply = ParamTocInfo | ParamTocItem | ParamTocOutOfRange


def decode_toc_request(data: bytes) -> ParamTocRequest:
    """A host request on port 2 channel 0."""
    if not data:
        raise TruncatedError("empty TOC request", field="command", offset=0)
    if data[0] == ParamTocCmd.GET_INFO_V2:
        return ParamTocInfoRequest.decode(data)
    if data[0] == ParamTocCmd.GET_ITEM_V2:
        return ParamTocItemRequest.decode(data)
    raise RangeError(f"unknown TOC command 0x{data[0]:02x}", field="command", offset=0)


def decode_toc_reply(data: bytes) -> ParamTocReply:
    """A drone reply on port 2 channel 0."""
    if not data:
        raise TruncatedError("empty TOC reply", field="command", offset=0)
    if data[0] == ParamTocCmd.GET_INFO_V2:
        return ParamTocInfo.decode(data)
    if data[0] == ParamTocCmd.GET_ITEM_V2:
        return ParamTocOutOfRange.decode(data) if len(data) == 1 else ParamTocItem.decode(data)
    raise RangeError(f"unknown TOC command 0x{data[0]:02x}", field="command", offset=0)


# ---- channel 1: read ----


@dataclass(frozen=True, slots=True)
class ParamReadRequest(CrtpMessage):
    PORT: ClassVar[int] = Port.PARAM
    CHANNEL: ClassVar[int] = ParamChannel.READ
    param_id: int

    def encode(self) -> bytes:
        return struct.pack("<H", check_uint("param_id", self.param_id, 16))

    @classmethod
    def decode(cls, data: bytes) -> ParamReadRequest:
        if len(data) != 2:
            e = TruncatedError if len(data) < 2 else LengthError
            raise e("read request is 2 bytes", field="param_id", offset=min(len(data), 2))
        return cls(data[0] | data[1] << 8)


@dataclass(frozen=True, slots=True)
class ParamReadReply(CrtpMessage):
    """``value`` holds the raw value bytes (empty when ``status`` is an error)."""

    PORT: ClassVar[int] = Port.PARAM
    CHANNEL: ClassVar[int] = ParamChannel.READ
    param_id: int
    status: int = 0
    value: bytes = b""

    @classmethod
    def of(cls, param_id: int, ptype: ParamType, value: int | float) -> ParamReadReply:
        return cls(param_id, 0, ptype.pack(value))

    def value_as(self, ptype: ParamType) -> int | float:
        if self.status != 0:
            raise RangeError(f"read failed with status {self.status}", field="status", offset=2)
        return ptype.unpack(self.value, offset=3)

    def encode(self) -> bytes:
        head = struct.pack(
            "<HB", check_uint("param_id", self.param_id, 16), check_uint("status", self.status, 8)
        )
        if self.status != 0:
            if self.value:
                raise ValueError("an error reply carries no value")
            return head
        _check_value_bytes(self.value, MAX_DATA_SIZE - 3)
        return head + self.value

    @classmethod
    def decode(cls, data: bytes) -> ParamReadReply:
        if len(data) < 3:
            raise TruncatedError(
                "read reply shorter than 3 bytes", field="status", offset=len(data)
            )
        pid, status = data[0] | data[1] << 8, data[2]
        if status != 0:
            if len(data) != 3:
                raise LengthError("error reply carries a value", field="value", offset=3)
            return cls(pid, status)
        return cls(pid, 0, _decode_value_bytes(data, 3))


# ---- channel 2: write ----


@dataclass(frozen=True, slots=True)
class ParamWrite(CrtpMessage):
    """A write request, and the firmware's echo of it: ``[id u16][value]``."""

    PORT: ClassVar[int] = Port.PARAM
    CHANNEL: ClassVar[int] = ParamChannel.WRITE
    param_id: int
    value: bytes

    @classmethod
    def of(cls, param_id: int, ptype: ParamType, value: int | float) -> ParamWrite:
        if ptype.read_only:
            raise ValueError("parameter is read-only (the firmware would not answer)")
        return cls(param_id, ptype.pack(value))

    def value_as(self, ptype: ParamType) -> int | float:
        return ptype.unpack(self.value, offset=2)

    def encode(self) -> bytes:
        _check_value_bytes(self.value, MAX_DATA_SIZE - 2)
        return struct.pack("<H", check_uint("param_id", self.param_id, 16)) + self.value

    @classmethod
    def decode(cls, data: bytes) -> ParamWrite:
        if len(data) < 2:
            raise TruncatedError("write shorter than 2 bytes", field="param_id", offset=len(data))
        return cls(data[0] | data[1] << 8, _decode_value_bytes(data, 2))


# ---- channel 3: misc ----


@dataclass(frozen=True, slots=True)
class ParamValueUpdated(CrtpMessage):
    """The drone reports a changed value: ``[0x01][id u16][value]``."""

    PORT: ClassVar[int] = Port.PARAM
    CHANNEL: ClassVar[int] = ParamChannel.MISC
    param_id: int
    value: bytes

    def value_as(self, ptype: ParamType) -> int | float:
        return ptype.unpack(self.value, offset=3)

    def encode(self) -> bytes:
        _check_value_bytes(self.value, MAX_DATA_SIZE - 3)
        pid = check_uint("param_id", self.param_id, 16)
        return struct.pack("<BH", ParamMiscCmd.VALUE_UPDATED, pid) + self.value

    @classmethod
    def decode(cls, data: bytes) -> ParamValueUpdated:
        _expect(data, ParamMiscCmd.VALUE_UPDATED, "misc packet")
        if len(data) < 3:
            raise TruncatedError("no param id", field="param_id", offset=1)
        return cls(data[1] | data[2] << 8, _decode_value_bytes(data, 3))


@dataclass(frozen=True, slots=True)
class ParamGetExtendedTypeRequest(CrtpMessage):
    PORT: ClassVar[int] = Port.PARAM
    CHANNEL: ClassVar[int] = ParamChannel.MISC
    param_id: int

    def encode(self) -> bytes:
        pid = check_uint("param_id", self.param_id, 16)
        return struct.pack("<BH", ParamMiscCmd.GET_EXTENDED_TYPE_V2, pid)

    @classmethod
    def decode(cls, data: bytes) -> ParamGetExtendedTypeRequest:
        _expect(data, ParamMiscCmd.GET_EXTENDED_TYPE_V2, "misc packet")
        if len(data) != 3:
            e = TruncatedError if len(data) < 3 else LengthError
            raise e("request is 3 bytes", field="param_id", offset=min(len(data), 3))
        return cls(data[1] | data[2] << 8)


@dataclass(frozen=True, slots=True)
class ParamGetExtendedTypeReply(CrtpMessage):
    """Status 0: ``[0x07][id][0][ext]`` (5 bytes); error: ``[0x07][id][errno]`` (4 bytes)."""

    PORT: ClassVar[int] = Port.PARAM
    CHANNEL: ClassVar[int] = ParamChannel.MISC
    param_id: int
    status: int = 0
    extended_type: int = 0

    @property
    def persistent(self) -> bool:
        return self.status == 0 and bool(self.extended_type & PARAM_EXTENDED_PERSISTENT)

    def encode(self) -> bytes:
        head = struct.pack(
            "<BHB",
            ParamMiscCmd.GET_EXTENDED_TYPE_V2,
            check_uint("param_id", self.param_id, 16),
            check_uint("status", self.status, 8),
        )
        if self.status != 0:
            if self.extended_type:
                raise ValueError("an error reply carries no extended type")
            return head
        return head + bytes((check_uint("extended_type", self.extended_type, 8),))

    @classmethod
    def decode(cls, data: bytes) -> ParamGetExtendedTypeReply:
        _expect(data, ParamMiscCmd.GET_EXTENDED_TYPE_V2, "misc packet")
        if len(data) < 4:
            raise TruncatedError("reply shorter than 4 bytes", field="status", offset=len(data))
        pid, status = data[1] | data[2] << 8, data[3]
        want = 5 if status == 0 else 4
        if len(data) != want:
            e = TruncatedError if len(data) < want else LengthError
            raise e(f"reply with status {status} is {want} bytes", field="extended_type", offset=4)
        return cls(pid, status, data[4] if status == 0 else 0)


ParamMiscRequest = ParamGetExtendedTypeRequest
ParamMiscReply = ParamValueUpdated | ParamGetExtendedTypeReply


def decode_misc_request(data: bytes) -> ParamMiscRequest:
    """A host request on port 2 channel 3 (only GET_EXTENDED_TYPE_V2 is implemented)."""
    if not data:
        raise TruncatedError("empty misc request", field="command", offset=0)
    if data[0] == ParamMiscCmd.GET_EXTENDED_TYPE_V2:
        return ParamGetExtendedTypeRequest.decode(data)
    raise RangeError(f"unsupported misc command 0x{data[0]:02x}", field="command", offset=0)


def decode_misc_reply(data: bytes) -> ParamMiscReply:
    """A drone packet on port 2 channel 3."""
    if not data:
        raise TruncatedError("empty misc packet", field="command", offset=0)
    if data[0] == ParamMiscCmd.VALUE_UPDATED:
        return ParamValueUpdated.decode(data)
    if data[0] == ParamMiscCmd.GET_EXTENDED_TYPE_V2:
        return ParamGetExtendedTypeReply.decode(data)
    raise RangeError(f"unsupported misc command 0x{data[0]:02x}", field="command", offset=0)


decode_read_request = ParamReadRequest.decode
decode_read_reply = ParamReadReply.decode
decode_write = ParamWrite.decode


# ---- whole packets ----

ParamRequest = ParamTocRequest | ParamReadRequest | ParamWrite | ParamMiscRequest
ParamReply = ParamTocReply | ParamReadReply | ParamWrite | ParamMiscReply


def decode_request(packet: CrtpPacket) -> ParamRequest:
    """A host packet on port 2, dispatched on channel."""
    if packet.port != Port.PARAM:
        raise RangeError(f"port {packet.port} is not the param port", field="port", offset=0)
    c, d = packet.channel, packet.data
    if c == ParamChannel.TOC:
        return decode_toc_request(d)
    if c == ParamChannel.READ:
        return ParamReadRequest.decode(d)
    if c == ParamChannel.WRITE:
        return ParamWrite.decode(d)
    return decode_misc_request(d)


def decode_reply(packet: CrtpPacket) -> ParamReply:
    """A drone packet on port 2, dispatched on channel."""
    if packet.port != Port.PARAM:
        raise RangeError(f"port {packet.port} is not the param port", field="port", offset=0)
    c, d = packet.channel, packet.data
    if c == ParamChannel.TOC:
        return decode_toc_reply(d)
    if c == ParamChannel.READ:
        return ParamReadReply.decode(d)
    if c == ParamChannel.WRITE:
        return ParamWrite.decode(d)
    return decode_misc_reply(d)
