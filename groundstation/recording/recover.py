"""Salvaging a recording whose writer died (kill -9, power loss, full disk).

A killed :class:`~groundstation.recording.recorder.McapRecorder` leaves a *prefix* of a valid
MCAP file: header, metadata and complete chunks, then possibly part of one record, and no
summary or footer. :func:`scan` walks the records one by one with mcap's record classes,
checks each chunk's CRC and decompression, and stops at the first incomplete record;
:func:`recover` writes everything complete (schemas, channels, messages, metadata,
attachments) into a new, finished file and reports what was lost.
"""

from __future__ import annotations

import io
import os
import struct
import time
import zlib
from dataclasses import dataclass, field

import zstandard
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    Header,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import ReadDataStream, breakup_chunk
from mcap.writer import CompressionType, Writer

from groundstation import __version__
from groundstation.recording.recorder import STATUS_TOPIC

MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEADER = struct.Struct("<BQ")
# Chunk record: start u64, end u64, uncompressed size u64, crc u32, compression string,
# records byte array (u64 length).
_CHUNK_FIXED = struct.Struct("<QQQI")


@dataclass
class ScanResult:
    source_size: int = 0
    complete: bool = False  # a DataEnd record (and so the full data section) was found
    profile: str = ""
    library: str = ""
    valid_bytes: int = 0  # end offset of the last complete record
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)  # messages salvaged per channel
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    attachments: int = 0
    messages: int = 0
    orphans: int = 0  # messages whose channel record was lost
    chunks_ok: int = 0
    chunks_bad: int = 0  # complete chunks that failed CRC or decompression
    bad_chunk_messages: int = 0  # messages those chunks claimed to hold (from partial decode)
    first_log_time: int | None = None
    last_log_time: int | None = None
    last_status: bytes | None = None
    tail_bytes: int = 0  # bytes after valid_bytes that could not be used
    tail_kind: str = ""  # what the incomplete record was
    tail_start_time: int | None = None  # earliest log time in the lost chunk, if readable
    tail_end_time: int | None = None
    tail_messages: int = 0  # complete messages seen by decoding the lost chunk's prefix

    def describe_loss(self) -> str:
        if self.complete and not self.tail_bytes and not self.chunks_bad:
            return "nothing lost: the data section is complete"
        parts = []
        if self.tail_bytes:
            what = f"{self.tail_bytes} bytes at the end ({self.tail_kind or 'partial record'})"
            if self.tail_start_time is not None:
                what += f", messages from {_utc(self.tail_start_time)} on"
            if self.tail_messages:
                what += f", at least {self.tail_messages} messages"
            parts.append(what)
        if self.chunks_bad:
            parts.append(f"{self.chunks_bad} corrupt chunks (~{self.bad_chunk_messages} messages)")
        if self.orphans:
            parts.append(f"{self.orphans} messages of unknown channels")
        if not self.complete and not parts:
            parts.append(
                "nothing in the file; it ends cleanly after a complete record (what the writer "
                "still held in memory, at most one flush interval, never reached it)"
            )
        return "lost: " + "; ".join(parts)


def _utc(epoch_ns: int) -> str:
    secs, ns = divmod(int(epoch_ns), 1_000_000_000)
    return time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(secs)) + f".{ns // 1_000_000:03d}Z"


class _Sink:
    """Writes salvaged records into a new MCAP file, renumbering schemas and channels."""

    def __init__(self, out: io.BufferedWriter, profile: str, library: str) -> None:
        self.writer = Writer(out, compression=CompressionType.ZSTD)
        self.writer.start(profile=profile, library=library)
        self.schema_map: dict[int, int] = {0: 0}
        self.channel_map: dict[int, int] = {}

    def schema(self, s: Schema) -> None:
        if s.id not in self.schema_map:
            self.schema_map[s.id] = self.writer.register_schema(s.name, s.encoding, s.data)

    def channel(self, c: Channel, schemas: dict[int, Schema]) -> None:
        if c.id in self.channel_map:
            return
        if c.schema_id not in self.schema_map and c.schema_id in schemas:
            self.schema(schemas[c.schema_id])
        self.channel_map[c.id] = self.writer.register_channel(
            c.topic, c.message_encoding, self.schema_map.get(c.schema_id, 0), dict(c.metadata)
        )

    def message(self, m: Message) -> None:
        self.writer.add_message(
            self.channel_map[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence
        )


def _partial_chunk(body: bytes, result: ScanResult) -> None:
    """Learn what we can from the start of a chunk record that was cut off."""
    if len(body) < _CHUNK_FIXED.size + 4:
        return
    start, end, size, _crc = _CHUNK_FIXED.unpack_from(body, 0)
    result.tail_start_time = start
    result.tail_end_time = end
    pos = _CHUNK_FIXED.size
    (clen,) = struct.unpack_from("<I", body, pos)
    pos += 4
    compression = body[pos : pos + clen].decode(errors="replace")
    pos += clen + 8  # skip the records length
    data = body[pos:]
    try:
        if compression == "zstd":
            raw = zstandard.ZstdDecompressor().decompressobj().decompress(data)
        elif compression == "":
            raw = data
        else:
            return
    except zstandard.ZstdError:
        return
    count = 0
    p = 0
    while p + 9 <= len(raw):
        opcode, length = _RECORD_HEADER.unpack_from(raw, p)
        if p + 9 + length > len(raw):
            break
        if opcode == Opcode.MESSAGE:
            count += 1
        p += 9 + length
    result.tail_messages = count


def scan(path: str | os.PathLike, out: io.BufferedWriter | None = None) -> ScanResult:
    """Walk a (possibly truncated) MCAP file; with ``out``, also write what is salvaged."""
    result = ScanResult(source_size=os.path.getsize(path))
    sink: _Sink | None = None
    with open(path, "rb") as f:
        if f.read(8) != MAGIC:
            raise ValueError("not an MCAP file (bad magic)")
        offset = 8
        result.valid_bytes = offset
        while True:
            head = f.read(9)
            if len(head) < 9:
                if head:
                    result.tail_kind = "partial record header"
                break
            opcode, length = _RECORD_HEADER.unpack(head)
            # A length beyond the end of the file (cut, or damaged) is never read whole. The
            # file may still be growing (a live recording): the scan stops at the size it had.
            body = f.read(min(length, max(0, result.source_size - f.tell())))
            if len(body) < length:
                result.tail_kind = (
                    f"incomplete {_opcode_name(opcode)} record, {len(body)} of {length} bytes"
                )
                if opcode == Opcode.CHUNK:
                    _partial_chunk(body, result)
                break
            offset += 9 + length
            stream = ReadDataStream(io.BytesIO(body))
            if out is not None and sink is None and opcode != Opcode.HEADER:
                sink = _Sink(out, "", f"recovered by cf-groundstation/{__version__}")
            try:
                if opcode == Opcode.HEADER:
                    h = Header.read(stream)
                    result.profile, result.library = h.profile, h.library
                    if out is not None and sink is None:
                        library = f"{h.library}; recovered by cf-groundstation/{__version__}"
                        sink = _Sink(out, h.profile, library)
                elif opcode == Opcode.SCHEMA:
                    s = Schema.read(stream)
                    result.schemas[s.id] = s
                    if sink:
                        sink.schema(s)
                elif opcode == Opcode.CHANNEL:
                    c = Channel.read(stream)
                    result.channels[c.id] = c
                    if sink:
                        sink.channel(c, result.schemas)
                elif opcode == Opcode.MESSAGE:
                    _take_message(Message.read(stream, length), result, sink)
                elif opcode == Opcode.CHUNK:
                    _take_chunk(Chunk.read(stream), result, sink)
                elif opcode == Opcode.METADATA:
                    m = Metadata.read(stream)
                    result.metadata.append((m.name, dict(m.metadata)))
                    if sink:
                        sink.writer.add_metadata(m.name, dict(m.metadata))
                elif opcode == Opcode.ATTACHMENT:
                    a = Attachment.read(stream)
                    result.attachments += 1
                    if sink:
                        sink.writer.add_attachment(
                            a.create_time, a.log_time, a.name, a.media_type, a.data
                        )
                elif opcode in (Opcode.DATA_END, Opcode.FOOTER):
                    result.complete = True
                    result.valid_bytes = offset
                    break
            except (McapError, struct.error, UnicodeDecodeError, ValueError, MemoryError) as exc:
                if opcode == Opcode.CHUNK:
                    # Its framing held (the next record starts where it said): skip it.
                    result.chunks_bad += 1
                    result.valid_bytes = offset
                    continue
                # Any other record that does not parse: the file is damaged here, not just
                # cut. Everything before it is kept; nothing after it can be trusted.
                result.tail_kind = f"corrupt {_opcode_name(opcode)} record ({exc})"
                offset -= 9 + length
                break
            # Message indexes, chunk indexes, statistics...: rebuilt by the writer.
            result.valid_bytes = offset
    if not result.complete:
        result.tail_bytes = result.source_size - result.valid_bytes
    if out is not None:
        if sink is None:  # not even a first record
            sink = _Sink(out, result.profile, f"recovered by cf-groundstation/{__version__}")
        sink.writer.add_metadata(
            "cf-groundstation.recovered",
            {
                "source_size": str(result.source_size),
                "valid_bytes": str(result.valid_bytes),
                "messages": str(result.messages),
                "chunks": str(result.chunks_ok),
                "loss": result.describe_loss(),
            },
        )
        sink.writer.finish()
    return result


def _opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name
    except ValueError:
        return f"unknown (0x{opcode:02x})"


def _take_chunk(chunk: Chunk, result: ScanResult, sink: _Sink | None) -> None:
    try:
        records = breakup_chunk(chunk, validate_crc=True)
    except (ValueError, zstandard.ZstdError, struct.error, EOFError, zlib.error) as exc:
        del exc  # counted, not fatal: later chunks may be fine
        result.chunks_bad += 1
        probe = ScanResult()
        _partial_chunk(_chunk_body_for_probe(chunk), probe)
        result.bad_chunk_messages += probe.tail_messages
        return
    result.chunks_ok += 1
    for rec in records:
        if isinstance(rec, Schema):
            result.schemas[rec.id] = rec
            if sink:
                sink.schema(rec)
        elif isinstance(rec, Channel):
            result.channels[rec.id] = rec
            if sink:
                sink.channel(rec, result.schemas)
        elif isinstance(rec, Message):
            _take_message(rec, result, sink)


def _chunk_body_for_probe(chunk: Chunk) -> bytes:
    comp = chunk.compression.encode()
    return (
        _CHUNK_FIXED.pack(
            chunk.message_start_time,
            chunk.message_end_time,
            chunk.uncompressed_size,
            chunk.uncompressed_crc,
        )
        + struct.pack("<I", len(comp))
        + comp
        + struct.pack("<Q", len(chunk.data))
        + chunk.data
    )


def _take_message(m: Message, result: ScanResult, sink: _Sink | None) -> None:
    channel = result.channels.get(m.channel_id)
    if channel is None:
        result.orphans += 1
        return
    result.messages += 1
    result.counts[m.channel_id] = result.counts.get(m.channel_id, 0) + 1
    if result.first_log_time is None or m.log_time < result.first_log_time:
        result.first_log_time = m.log_time
    if result.last_log_time is None or m.log_time > result.last_log_time:
        result.last_log_time = m.log_time
    if channel.topic == STATUS_TOPIC:
        result.last_status = bytes(m.data)
    if sink:
        sink.message(m)


def recover(src: str | os.PathLike, dst: str | os.PathLike) -> ScanResult:
    """Write every complete record of ``src`` into a new finished file ``dst``."""
    if os.path.abspath(src) == os.path.abspath(dst):
        raise ValueError("recover writes a new file: choose an output path other than the input")
    tmp = f"{os.fspath(dst)}.partial"
    try:
        with open(tmp, "wb") as out:
            result = scan(src, out)
        os.replace(tmp, dst)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return result
