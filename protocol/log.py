"""Log service, CRTP port 5: the variable table of contents, log blocks and their data.

All offsets are into the CRTP payload (the bytes after the header); all fields are
little-endian. Only the V2 protocol exists in current firmware (V1 commands 0/1 are gone).

Channel 0, TOC (host request -> drone reply)::

    GET_INFO_V2  [0x03]                -> [0x03][count u16][crc u32][max_blocks u8][max_ops u8]
    GET_ITEM_V2  [0x02][index u16]     -> [0x02][index u16][type u8][group\\0][name\\0]
                                          or [0x02] alone when index >= count

Channel 1, block control: request ``[cmd][...]``, reply always ``[cmd][block_id][result]``::

    DELETE_BLOCK    2  [block_id]
    START_BLOCK     3  [block_id][period u8, units of 10 ms]
    STOP_BLOCK      4  [block_id]
    RESET           5  (nothing; the reply's block_id byte is leftover)
    CREATE_BLOCK_V2 6  [block_id] then n x [log_type u8][var_id u16], n <= 9; the firmware
                       reads (size - 2) // 3 entries and ignores trailing bytes
    APPEND_BLOCK_V2 7  same as CREATE
    START_BLOCK_V2  8  [block_id][period_ms u16]

``log_type`` = fetch type (low nibble, what the packet carries) | stored type << 4.

Channel 2, data (drone -> host)::

    [block_id u8][timestamp u24 ms][values packed in block order, <= 26 bytes]

The timestamp is the firmware tick (1 kHz) truncated to 24 bits; it wraps every
2^24 ms (about 4 h 40 min). :class:`Timestamp24Unwrapper` turns it into a continuous count.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from types import MappingProxyType
from typing import ClassVar

from protocol.crtp import (
    MAX_DATA_SIZE,
    CrtpMessage,
    CrtpPacket,
    LogChannel,
    Port,
    check_ascii,
    check_uint,
    require_length,
)
from protocol.errors import LengthError, RangeError, TruncatedError

# ---- constants ----

LOG_MAX_PAYLOAD = 26  # data bytes after block id + timestamp
LOG_MAX_BLOCKS = 16  # firmware's default LOG_MAX_BLOCKS
LOG_MAX_OPS = 128  # firmware's default LOG_MAX_OPS
RAW_MEMORY_VAR_ID = 0xFFFF  # var id marking a raw-memory entry (u32 address follows)
TIMESTAMP_RANGE = 1 << 24


class LogType(IntEnum):
    UINT8 = 1
    UINT16 = 2
    UINT32 = 3
    INT8 = 4
    INT16 = 5
    INT32 = 6
    FLOAT = 7
    FP16 = 8  # IEEE 754 half precision


LOG_TYPE_SIZE: Mapping[int, int] = MappingProxyType(
    {1: 1, 2: 2, 3: 4, 4: 1, 5: 2, 6: 4, 7: 4, 8: 2}
)
# struct format characters (all used with "<", standard sizes).
LOG_TYPE_STRUCT: Mapping[int, str] = MappingProxyType(
    {1: "B", 2: "H", 3: "I", 4: "b", 5: "h", 6: "i", 7: "f", 8: "e"}
)


class LogTocCmd(IntEnum):
    GET_ITEM_V2 = 0x02
    GET_INFO_V2 = 0x03


class LogCmd(IntEnum):
    DELETE_BLOCK = 0x02
    START_BLOCK = 0x03
    STOP_BLOCK = 0x04
    RESET = 0x05
    CREATE_BLOCK_V2 = 0x06
    APPEND_BLOCK_V2 = 0x07
    START_BLOCK_V2 = 0x08


class LogResult(IntEnum):
    """Result byte of a control reply (errno values)."""

    OK = 0
    ENOENT = 2  # no such block or variable
    E2BIG = 7  # block would exceed LOG_MAX_PAYLOAD
    ENOEXEC = 8  # unknown command
    ENOMEM = 12  # no free block, op or timer
    EEXIST = 17  # block id already exists (cflib treats it as success)


def payload_size(types: Sequence[int]) -> int:
    """Bytes the values of these log types take in a data packet (ValueError on a bad id)."""
    try:
        return sum(LOG_TYPE_SIZE[t] for t in types)
    except KeyError as e:
        raise ValueError(f"unknown log type id {e.args[0]}") from None


def fits_payload(types: Sequence[int]) -> bool:
    """True if a block of these types fits one data packet (<= 26 value bytes)."""
    return payload_size(types) <= LOG_MAX_PAYLOAD


# ---- TOC strings, shared with the param TOC ----


def encode_toc_names(group: str, name: str) -> bytes:
    """``group\\0name\\0``; ValueError on non-ASCII, NUL or an empty part."""
    g = check_ascii("group", group)
    n = check_ascii("name", name)
    if not g or not n:
        raise ValueError("TOC group and name must be non-empty")
    return g + b"\x00" + n + b"\x00"


def decode_toc_names(data: bytes, start: int) -> tuple[str, str]:
    """Two NUL-terminated ASCII strings filling ``data[start:]`` exactly."""
    end_g = data.find(b"\x00", start)
    if end_g < 0:
        raise TruncatedError("group name not NUL-terminated", field="group", offset=start)
    end_n = data.find(b"\x00", end_g + 1)
    if end_n < 0:
        raise TruncatedError("variable name not NUL-terminated", field="name", offset=end_g + 1)
    if end_n + 1 != len(data):
        raise LengthError("bytes after the name", field="name", offset=end_n + 1)
    if end_g == start:
        raise RangeError("empty group name", field="group", offset=start)
    if end_n == end_g + 1:
        raise RangeError("empty variable name", field="name", offset=end_g + 1)
    raw_g = data[start:end_g]
    raw_n = data[end_g + 1 : end_n]
    if not raw_g.isascii():
        raise RangeError("group name is not ASCII", field="group", offset=start)
    if not raw_n.isascii():
        raise RangeError("variable name is not ASCII", field="name", offset=end_g + 1)
    return raw_g.decode("ascii"), raw_n.decode("ascii")


# ---- channel 0: TOC ----


@dataclass(frozen=True, slots=True)
class LogTocInfoRequest(CrtpMessage):
    PORT: ClassVar[int] = Port.LOGGING
    CHANNEL: ClassVar[int] = LogChannel.TOC

    def encode(self) -> bytes:
        return b"\x03"

    @classmethod
    def decode(cls, data: bytes) -> LogTocInfoRequest:
        require_length(data, 1, "command")
        if data[0] != LogTocCmd.GET_INFO_V2:
            raise RangeError(f"not GET_INFO_V2: 0x{data[0]:02x}", field="command", offset=0)
        return cls()


@dataclass(frozen=True, slots=True)
class LogTocItemRequest(CrtpMessage):
    PORT: ClassVar[int] = Port.LOGGING
    CHANNEL: ClassVar[int] = LogChannel.TOC
    index: int

    def encode(self) -> bytes:
        return struct.pack("<BH", LogTocCmd.GET_ITEM_V2, check_uint("index", self.index, 16))

    @classmethod
    def decode(cls, data: bytes) -> LogTocItemRequest:
        require_length(data, 3, "index")
        if data[0] != LogTocCmd.GET_ITEM_V2:
            raise RangeError(f"not GET_ITEM_V2: 0x{data[0]:02x}", field="command", offset=0)
        return cls(data[1] | data[2] << 8)


@dataclass(frozen=True, slots=True)
class LogTocInfo(CrtpMessage):
    """Reply to GET_INFO_V2 (9 bytes)."""

    PORT: ClassVar[int] = Port.LOGGING
    CHANNEL: ClassVar[int] = LogChannel.TOC
    count: int
    crc: int
    max_blocks: int = LOG_MAX_BLOCKS
    max_ops: int = LOG_MAX_OPS

    def encode(self) -> bytes:
        return struct.pack(
            "<BHIBB",
            LogTocCmd.GET_INFO_V2,
            check_uint("count", self.count, 16),
            check_uint("crc", self.crc, 32),
            check_uint("max_blocks", self.max_blocks, 8),
            check_uint("max_ops", self.max_ops, 8),
        )

    @classmethod
    def decode(cls, data: bytes) -> LogTocInfo:
        require_length(data, 9, "toc_info")
        if data[0] != LogTocCmd.GET_INFO_V2:
            raise RangeError(f"not GET_INFO_V2: 0x{data[0]:02x}", field="command", offset=0)
        _, count, crc, max_blocks, max_ops = struct.unpack("<BHIBB", data)
        return cls(count, crc, max_blocks, max_ops)


@dataclass(frozen=True, slots=True)
class LogTocItem(CrtpMessage):
    """Reply to GET_ITEM_V2 for an index in range. ``type_id`` is a :class:`LogType`."""

    PORT: ClassVar[int] = Port.LOGGING
    CHANNEL: ClassVar[int] = LogChannel.TOC
    index: int
    type_id: int
    group: str
    name: str

    def encode(self) -> bytes:
        if self.type_id not in LOG_TYPE_SIZE:
            raise ValueError(f"unknown log type id {self.type_id}")
        out = struct.pack(
            "<BHB", LogTocCmd.GET_ITEM_V2, check_uint("index", self.index, 16), self.type_id
        ) + encode_toc_names(self.group, self.name)
        if len(out) > MAX_DATA_SIZE:
            raise ValueError(f"TOC item {self.group}.{self.name} takes {len(out)} > 30 bytes")
        return out

    @classmethod
    def decode(cls, data: bytes) -> LogTocItem:
        if len(data) > MAX_DATA_SIZE:
            raise LengthError("TOC item longer than 30 bytes", field="name", offset=MAX_DATA_SIZE)
        if len(data) < 4:
            raise TruncatedError("TOC item shorter than 4 bytes", field="type", offset=len(data))
        if data[0] != LogTocCmd.GET_ITEM_V2:
            raise RangeError(f"not GET_ITEM_V2: 0x{data[0]:02x}", field="command", offset=0)
        if data[3] not in LOG_TYPE_SIZE:
            raise RangeError(f"unknown log type id {data[3]}", field="type", offset=3)
        group, name = decode_toc_names(data, 4)
        return cls(data[1] | data[2] << 8, data[3], group, name)


@dataclass(frozen=True, slots=True)
class LogTocOutOfRange(CrtpMessage):
    """The 1-byte reply ``[0x02]`` to GET_ITEM_V2 with an index past the end."""

    PORT: ClassVar[int] = Port.LOGGING
    CHANNEL: ClassVar[int] = LogChannel.TOC

    def encode(self) -> bytes:
        return b"\x02"

    @classmethod
    def decode(cls, data: bytes) -> LogTocOutOfRange:
        require_length(data, 1, "command")
        if data[0] != LogTocCmd.GET_ITEM_V2:
            raise RangeError(f"not GET_ITEM_V2: 0x{data[0]:02x}", field="command", offset=0)
        return cls()


LogTocRequest = LogTocInfoRequest | LogTocItemRequest
LogTocReply = LogTocInfo | LogTocItem | LogTocOutOfRange


def decode_toc_request(data: bytes) -> LogTocRequest:
    """A host request on port 5 channel 0 (what the drone receives)."""
    if not data:
        raise TruncatedError("empty TOC request", field="command", offset=0)
    if data[0] == LogTocCmd.GET_INFO_V2:
        return LogTocInfoRequest.decode(data)
    if data[0] == LogTocCmd.GET_ITEM_V2:
        return LogTocItemRequest.decode(data)
    raise RangeError(f"unknown TOC command 0x{data[0]:02x}", field="command", offset=0)


def decode_toc_reply(data: bytes) -> LogTocReply:
    """A drone reply on port 5 channel 0 (what the host receives)."""
    if not data:
        raise TruncatedError("empty TOC reply", field="command", offset=0)
    if data[0] == LogTocCmd.GET_INFO_V2:
        return LogTocInfo.decode(data)
    if data[0] == LogTocCmd.GET_ITEM_V2:
        return LogTocOutOfRange.decode(data) if len(data) == 1 else LogTocItem.decode(data)
    raise RangeError(f"unknown TOC command 0x{data[0]:02x}", field="command", offset=0)


# ---- channel 1: block control ----


@dataclass(frozen=True, slots=True)
class LogBlockEntry:
    """One variable of a CREATE/APPEND request: ``[fetch | stored << 4][var_id u16]``.

    ``fetch_type`` is what the data packet carries, ``stored_type`` the variable's own type
    (cflib sends the TOC type; the firmware takes the stored type from its TOC and only
    uses this nibble for raw-memory entries, which are not supported here).
    """

    var_id: int
    fetch_type: int
    stored_type: int = 0

    def encode(self) -> bytes:
        if self.fetch_type not in LOG_TYPE_SIZE:
            raise ValueError(f"unknown fetch type {self.fetch_type}")
        if self.stored_type != 0 and self.stored_type not in LOG_TYPE_SIZE:
            raise ValueError(f"unknown stored type {self.stored_type}")
        if check_uint("var_id", self.var_id, 16) == RAW_MEMORY_VAR_ID:
            raise ValueError("raw-memory log entries are not supported")
        return struct.pack("<BH", self.fetch_type | self.stored_type << 4, self.var_id)


LOG_ENTRY_SIZE = 3
LOG_MAX_ENTRIES_PER_PACKET = (MAX_DATA_SIZE - 2) // LOG_ENTRY_SIZE  # 9


def _encode_entries(entries: Sequence[LogBlockEntry]) -> bytes:
    if len(entries) > LOG_MAX_ENTRIES_PER_PACKET:
        raise ValueError(f"{len(entries)} entries > {LOG_MAX_ENTRIES_PER_PACKET}; use APPEND")
    return b"".join(e.encode() for e in entries)


def _decode_entries(data: bytes, start: int) -> tuple[LogBlockEntry, ...]:
    # The firmware reads (size - 2) // 3 whole entries and ignores 1-2 trailing bytes.
    # cflib relies on that: when a 10th variable does not fit it has already appended
    # that variable's type byte, so its full CREATE packets are 30 bytes.
    out: list[LogBlockEntry] = []
    n_entries = (len(data) - start) // LOG_ENTRY_SIZE
    for k in range(n_entries):
        i = start + k * LOG_ENTRY_SIZE
        t = data[i]
        fetch, stored = t & 0x0F, t >> 4
        if fetch not in LOG_TYPE_SIZE:
            raise RangeError(f"unknown fetch type {fetch}", field="log_type", offset=i)
        if stored != 0 and stored not in LOG_TYPE_SIZE:
            raise RangeError(f"unknown stored type {stored}", field="log_type", offset=i)
        var_id = data[i + 1] | data[i + 2] << 8
        if var_id == RAW_MEMORY_VAR_ID:
            raise RangeError("raw-memory entries not supported", field="var_id", offset=i + 1)
        out.append(LogBlockEntry(var_id, fetch, stored))
    return tuple(out)


def _check_cmd(data: bytes, cmd: int) -> None:
    if not data:
        raise TruncatedError("empty control packet", field="command", offset=0)
    if data[0] != cmd:
        raise RangeError(f"expected command {cmd}, got {data[0]}", field="command", offset=0)


@dataclass(frozen=True, slots=True)
class LogDeleteBlock(CrtpMessage):
    PORT: ClassVar[int] = Port.LOGGING
    CHANNEL: ClassVar[int] = LogChannel.CONTROL
    block_id: int

    def encode(self) -> bytes:
        return bytes((LogCmd.DELETE_BLOCK, check_uint("block_id", self.block_id, 8)))

    @classmethod
    def decode(cls, data: bytes) -> LogDeleteBlock:
        _check_cmd(data, LogCmd.DELETE_BLOCK)
        require_length(data, 2, "block_id")
        return cls(data[1])


@dataclass(frozen=True, slots=True)
class LogStartBlock(CrtpMessage):
    """START_BLOCK: period in units of 10 ms (0 = send once). cflib uses 1..254."""

    PORT: ClassVar[int] = Port.LOGGING
    CHANNEL: ClassVar[int] = LogChannel.CONTROL
    block_id: int
    period_10ms: int

    @property
    def period_ms(self) -> int:
        return self.period_10ms * 10

    @classmethod
    def from_period_ms(cls, block_id: int, period_ms: int) -> LogStartBlock:
        """Floors to 10 ms the way cflib does; ValueError outside 10..2540 ms."""
        units = int(period_ms) // 10
        if not 0 < units < 255:
            raise ValueError(f"period {period_ms} ms outside 10..2540 ms")
        return cls(block_id, units)

    def encode(self) -> bytes:
        return bytes(
            (
                LogCmd.START_BLOCK,
                check_uint("block_id", self.block_id, 8),
                check_uint("period_10ms", self.period_10ms, 8),
            )
        )

    @classmethod
    def decode(cls, data: bytes) -> LogStartBlock:
        _check_cmd(data, LogCmd.START_BLOCK)
        require_length(data, 3, "period")
        return cls(data[1], data[2])


@dataclass(frozen=True, slots=True)
class LogStopBlock(CrtpMessage):
    PORT: ClassVar[int] = Port.LOGGING
    CHANNEL: ClassVar[int] = LogChannel.CONTROL
    block_id: int

    def encode(self) -> bytes:
        return bytes((LogCmd.STOP_BLOCK, check_uint("block_id", self.block_id, 8)))

    @classmethod
    def decode(cls, data: bytes) -> LogStopBlock:
        _check_cmd(data, LogCmd.STOP_BLOCK)
        require_length(data, 2, "block_id")
        return cls(data[1])


@dataclass(frozen=True, slots=True)
class LogReset(CrtpMessage):
    """RESET: stop and delete every block. cflib sends it (``5D 05``) on connect."""

    PORT: ClassVar[int] = Port.LOGGING
    CHANNEL: ClassVar[int] = LogChannel.CONTROL

    def encode(self) -> bytes:
        return bytes((LogCmd.RESET,))

    @classmethod
    def decode(cls, data: bytes) -> LogReset:
        _check_cmd(data, LogCmd.RESET)
        require_length(data, 1, "command")
        return cls()


@dataclass(frozen=True, slots=True)
class LogCreateBlock(CrtpMessage):
    """CREATE_BLOCK_V2 with up to 9 entries (3 bytes each). Decoding ignores 1-2 trailing
    bytes like the firmware does."""

    PORT: ClassVar[int] = Port.LOGGING
    CHANNEL: ClassVar[int] = LogChannel.CONTROL
    COMMAND: ClassVar[int] = LogCmd.CREATE_BLOCK_V2
    block_id: int
    entries: tuple[LogBlockEntry, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "entries", tuple(self.entries))

    def encode(self) -> bytes:
        head = bytes((self.COMMAND, check_uint("block_id", self.block_id, 8)))
        return head + _encode_entries(self.entries)

    @classmethod
    def decode(cls, data: bytes) -> LogCreateBlock:
        _check_cmd(data, cls.COMMAND)
        if len(data) < 2:
            raise TruncatedError("no block id", field="block_id", offset=1)
        if len(data) > MAX_DATA_SIZE:
            raise LengthError("longer than 30 bytes", field="entries", offset=MAX_DATA_SIZE)
        return cls(data[1], _decode_entries(data, 2))


@dataclass(frozen=True, slots=True)
class LogAppendBlock(CrtpMessage):
    """APPEND_BLOCK_V2: same layout as CREATE, adds entries to an existing block."""

    PORT: ClassVar[int] = Port.LOGGING
    CHANNEL: ClassVar[int] = LogChannel.CONTROL
    COMMAND: ClassVar[int] = LogCmd.APPEND_BLOCK_V2
    block_id: int
    entries: tuple[LogBlockEntry, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "entries", tuple(self.entries))

    def encode(self) -> bytes:
        head = bytes((self.COMMAND, check_uint("block_id", self.block_id, 8)))
        return head + _encode_entries(self.entries)

    @classmethod
    def decode(cls, data: bytes) -> LogAppendBlock:
        _check_cmd(data, cls.COMMAND)
        if len(data) < 2:
            raise TruncatedError("no block id", field="block_id", offset=1)
        if len(data) > MAX_DATA_SIZE:
            raise LengthError("longer than 30 bytes", field="entries", offset=MAX_DATA_SIZE)
        return cls(data[1], _decode_entries(data, 2))


@dataclass(frozen=True, slots=True)
class LogStartBlockV2(CrtpMessage):
    """START_BLOCK_V2: period in ms as u16. Firmware only; cflib never sends it."""

    PORT: ClassVar[int] = Port.LOGGING
    CHANNEL: ClassVar[int] = LogChannel.CONTROL
    block_id: int
    period_ms: int

    def encode(self) -> bytes:
        return struct.pack(
            "<BBH",
            LogCmd.START_BLOCK_V2,
            check_uint("block_id", self.block_id, 8),
            check_uint("period_ms", self.period_ms, 16),
        )

    @classmethod
    def decode(cls, data: bytes) -> LogStartBlockV2:
        _check_cmd(data, LogCmd.START_BLOCK_V2)
        require_length(data, 4, "period_ms")
        return cls(data[1], data[2] | data[3] << 8)


@dataclass(frozen=True, slots=True)
class LogControlReply(CrtpMessage):
    """``[command][block_id][result]``: the firmware's answer to every control request.

    ``command`` echoes the request byte (even an unknown one, answered with ENOEXEC);
    ``result`` is a :class:`LogResult` value (kept as int: any errno may appear).
    """

    PORT: ClassVar[int] = Port.LOGGING
    CHANNEL: ClassVar[int] = LogChannel.CONTROL
    command: int
    block_id: int
    result: int = LogResult.OK

    @property
    def ok(self) -> bool:
        return self.result == LogResult.OK

    def encode(self) -> bytes:
        return bytes(
            (
                check_uint("command", self.command, 8),
                check_uint("block_id", self.block_id, 8),
                check_uint("result", self.result, 8),
            )
        )

    @classmethod
    def decode(cls, data: bytes) -> LogControlReply:
        require_length(data, 3, "result")
        return cls(data[0], data[1], data[2])


LogControlRequest = (
    LogDeleteBlock
    | LogStartBlock
    | LogStopBlock
    | LogReset
    | LogCreateBlock
    | LogAppendBlock
    | LogStartBlockV2
)

_CONTROL_DECODERS = {
    LogCmd.DELETE_BLOCK: LogDeleteBlock.decode,
    LogCmd.START_BLOCK: LogStartBlock.decode,
    LogCmd.STOP_BLOCK: LogStopBlock.decode,
    LogCmd.RESET: LogReset.decode,
    LogCmd.CREATE_BLOCK_V2: LogCreateBlock.decode,
    LogCmd.APPEND_BLOCK_V2: LogAppendBlock.decode,
    LogCmd.START_BLOCK_V2: LogStartBlockV2.decode,
}


def decode_control_request(data: bytes) -> LogControlRequest:
    """A host request on port 5 channel 1.

    An unknown command raises RangeError(field="command", offset=0); the firmware answers
    those with ``LogControlReply(data[0], 0, LogResult.ENOEXEC)``.
    """
    if not data:
        raise TruncatedError("empty control request", field="command", offset=0)
    dec = _CONTROL_DECODERS.get(data[0])
    if dec is None:
        raise RangeError(f"unknown log command {data[0]}", field="command", offset=0)
    return dec(data)


decode_control_reply = LogControlReply.decode


# ---- channel 2: data ----


@dataclass(frozen=True, slots=True)
class LogData:
    """One decoded data packet: values in block order, ``names`` from the layout."""

    block_id: int
    timestamp_ms: int  # raw 24-bit firmware tick; see Timestamp24Unwrapper
    names: tuple[str, ...]
    values: tuple[int | float, ...]

    def as_dict(self) -> dict[str, int | float]:
        return dict(zip(self.names, self.values, strict=True))


@dataclass(frozen=True, slots=True)
class BlockLayout:
    """The variables of one log block, in order, as ``(name, LogType id)`` pairs.

    Building one checks the type ids and the 26-byte payload limit (ValueError) and
    precompiles the packet's struct, so decoding is a single ``unpack``.
    """

    variables: tuple[tuple[str, int], ...]
    names: tuple[str, ...] = field(init=False, repr=False, compare=False)
    types: tuple[int, ...] = field(init=False, repr=False, compare=False)
    packet_size: int = field(init=False, repr=False, compare=False)
    _struct: struct.Struct = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        variables = tuple((str(n), int(t)) for n, t in self.variables)
        types = tuple(t for _, t in variables)
        size = payload_size(types)
        if size > LOG_MAX_PAYLOAD:
            raise ValueError(f"block needs {size} value bytes > {LOG_MAX_PAYLOAD}")
        names = tuple(n for n, _ in variables)
        if len(set(names)) != len(names):
            raise ValueError("duplicate variable names in block layout")
        codes = "".join(LOG_TYPE_STRUCT[t] for t in types)
        object.__setattr__(self, "variables", variables)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "types", types)
        object.__setattr__(self, "packet_size", 4 + size)
        # block id u8, timestamp as u16 low + u8 high (struct has no u24)
        object.__setattr__(self, "_struct", struct.Struct("<BHB" + codes))

    def decode(self, data: bytes) -> LogData:
        if len(data) != self.packet_size:
            n = len(data)
            if n < 4:
                raise TruncatedError("log data header cut short", field="timestamp", offset=n)
            if n < self.packet_size:
                raise TruncatedError(
                    f"log data of {n} bytes, block needs {self.packet_size}",
                    field="values",
                    offset=n,
                )
            raise LengthError(
                f"log data of {n} bytes, block needs {self.packet_size}",
                field="values",
                offset=self.packet_size,
            )
        t = self._struct.unpack(data)
        return LogData(t[0], t[1] | t[2] << 16, self.names, t[3:])

    def encode(
        self,
        block_id: int,
        timestamp_ms: int,
        values: Sequence[int | float] | Mapping[str, int | float],
    ) -> bytes:
        """The data packet; ``values`` in block order or by name. ValueError if any
        value does not fit its type."""
        check_uint("block_id", block_id, 8)
        check_uint("timestamp_ms", timestamp_ms, 24)
        if isinstance(values, Mapping):
            try:
                seq = [values[n] for n in self.names]
            except KeyError as e:
                raise ValueError(f"missing value for {e.args[0]}") from None
            if len(values) != len(self.names):
                raise ValueError("values name variables not in the block")
        else:
            seq = list(values)
        if len(seq) != len(self.names):
            raise ValueError(f"{len(seq)} values for a block of {len(self.names)}")
        for (name, t), v in zip(self.variables, seq, strict=True):
            if t in (LogType.FLOAT, LogType.FP16):
                if isinstance(v, bool) or not isinstance(v, int | float):
                    raise ValueError(f"{name} must be a number")
            elif isinstance(v, bool) or not isinstance(v, int):
                raise ValueError(f"{name} must be an int for log type {t}")
        try:
            return self._struct.pack(block_id, timestamp_ms & 0xFFFF, timestamp_ms >> 16, *seq)
        except (struct.error, OverflowError) as e:
            raise ValueError(f"value out of range for its log type: {e}") from None


def peek_block_id(data: bytes) -> int:
    """The block id of a data packet, to pick its layout."""
    if not data:
        raise TruncatedError("empty log data packet", field="block_id", offset=0)
    return data[0]


def decode_data(data: bytes, layouts: Mapping[int, BlockLayout]) -> LogData:
    """Decode a port 5 channel 2 packet with the layout of its block id."""
    layout = layouts.get(peek_block_id(data))
    if layout is None:
        raise RangeError(f"no layout for log block {data[0]}", field="block_id", offset=0)
    return layout.decode(data)


# ---- timestamps ----


class Timestamp24Unwrapper:
    """Turns the 24-bit log timestamps into a continuous millisecond count.

    Rule: the unwrapper remembers the newest unwrapped time seen. A raw value is compared
    with it modulo 2^24. A forward step of less than half the range (2^23 ms, about
    2 h 20 min) is progress, possibly across a wrap, and becomes the new newest time.
    Any other step is a packet from the past (reordering or a late duplicate): it is
    unwrapped to ``newest - back_step`` and returned without moving the newest time, so
    one late packet never fakes a wrap. The first value fed starts at itself (no offset).

    Limits: a silence longer than 2^23 ms, or a drone reboot (the tick restarts near 0)
    cannot be told from reordering; the link layer should :meth:`reset` on reconnect.
    """

    __slots__ = ("_newest",)
    RANGE: ClassVar[int] = TIMESTAMP_RANGE
    HALF: ClassVar[int] = TIMESTAMP_RANGE // 2

    def __init__(self) -> None:
        self._newest: int | None = None

    @property
    def newest(self) -> int | None:
        """The largest unwrapped time returned so far (None before the first feed)."""
        return self._newest

    @property
    def wraps(self) -> int:
        """How many times the newest time has wrapped past 2^24."""
        return 0 if self._newest is None else self._newest // self.RANGE

    def reset(self) -> None:
        self._newest = None

    def feed(self, raw: int) -> int:
        if type(raw) is not int or not 0 <= raw < TIMESTAMP_RANGE:
            check_uint("timestamp", raw, 24)  # raises the ValueError
        newest = self._newest
        if newest is None:
            self._newest = raw
            return raw
        step = (raw - newest) % self.RANGE
        if step < self.HALF:
            newest += step
            self._newest = newest
            return newest
        return newest - (self.RANGE - step)


# ---- whole packets ----


def decode_request(packet: CrtpPacket) -> LogTocRequest | LogControlRequest:
    """A host packet on port 5 (channel 0 or 1)."""
    if packet.port != Port.LOGGING:
        raise RangeError(f"port {packet.port} is not the log port", field="port", offset=0)
    if packet.channel == LogChannel.TOC:
        return decode_toc_request(packet.data)
    if packet.channel == LogChannel.CONTROL:
        return decode_control_request(packet.data)
    raise RangeError(f"no host requests on channel {packet.channel}", field="channel", offset=0)


def decode_reply(
    packet: CrtpPacket, layouts: Mapping[int, BlockLayout] | None = None
) -> LogTocReply | LogControlReply | LogData:
    """A drone packet on port 5; data packets (channel 2) need the block ``layouts``."""
    if packet.port != Port.LOGGING:
        raise RangeError(f"port {packet.port} is not the log port", field="port", offset=0)
    if packet.channel == LogChannel.TOC:
        return decode_toc_reply(packet.data)
    if packet.channel == LogChannel.CONTROL:
        return decode_control_reply(packet.data)
    if packet.channel == LogChannel.DATA:
        return decode_data(packet.data, layouts or {})
    raise RangeError(f"nothing is sent on channel {packet.channel}", field="channel", offset=0)
