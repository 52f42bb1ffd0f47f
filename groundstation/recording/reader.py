"""Reading recordings back: raw packets for replay, and a summary for ``groundstation info``.

:func:`iter_raw_packets` walks the chunk index of a finished (or recovered) file, decompresses
one chunk at a time and parses message records directly (the per-message object overhead of
a generic reader would dominate replay at ``--max``), yielding ``RawPacket``s in log-time
order, ties in file order.
"""

from __future__ import annotations

import heapq
import io
import json
import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import zstandard
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Chunk, ChunkIndex
from mcap.stream_reader import ReadDataStream

from groundstation.packets import Direction, Link, RawPacket
from groundstation.recording.recorder import (
    RAW_TOPICS,
    RECORDING_METADATA,
    STATUS_TOPIC,
    ClockAnchor,
)

_MESSAGE_OPCODE = 0x05
_RECORD_HEADER = struct.Struct("<BQ")
_MESSAGE_HEADER = struct.Struct("<HIQQ")  # channel, sequence, log_time, publish_time


class RecordingError(Exception):
    """The file is not a readable recording (not MCAP, or truncated: run recover)."""


@dataclass(frozen=True, slots=True)
class ChannelSummary:
    topic: str
    message_encoding: str
    schema_name: str  # "" for schema-less channels
    schema_encoding: str
    count: int
    metadata: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class RecordingSummary:
    path: str
    size_bytes: int
    complete: bool  # False: no summary section (truncated); numbers come from a scan
    profile: str
    library: str
    start_ns: int  # log_time of the first message (ns since epoch), 0 if none
    end_ns: int
    message_count: int
    chunk_count: int
    channels: tuple[ChannelSummary, ...]
    metadata: dict[str, dict[str, str]]
    last_status: dict | None  # the last message on /status, decoded
    anchor: ClockAnchor | None
    salvage_note: str = ""  # for incomplete files: what a recover would lose

    @property
    def duration_s(self) -> float:
        return max(self.end_ns - self.start_ns, 0) / 1e9


def _open(path: str | os.PathLike) -> io.BufferedReader:
    try:
        return open(path, "rb")  # callers close it
    except OSError as exc:
        raise RecordingError(str(exc)) from exc


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "":
        return data
    if compression == "lz4":
        import lz4.frame  # type: ignore[import-not-found]  # optional, as in mcap itself

        return lz4.frame.decompress(data)
    raise RecordingError(f"unsupported chunk compression {compression!r}")


def _chunk_messages(
    records: bytes, wanted: dict[int, tuple[Link, Direction]], start: int | None, end: int | None
) -> list[tuple[int, RawPacket]]:
    """(log_time, packet) for every message of a wanted channel in a chunk's records."""
    out: list[tuple[int, RawPacket]] = []
    pos = 0
    n = len(records)
    unpack_rec = _RECORD_HEADER.unpack_from
    unpack_msg = _MESSAGE_HEADER.unpack_from
    while pos + 9 <= n:
        opcode, length = unpack_rec(records, pos)
        body = pos + 9
        pos = body + length
        if opcode != _MESSAGE_OPCODE:
            continue
        channel, _seq, log_time, publish_time = unpack_msg(records, body)
        kind = wanted.get(channel)
        if kind is None:
            continue
        if (start is not None and log_time < start) or (end is not None and log_time >= end):
            continue
        out.append((log_time, RawPacket(publish_time, kind[0], kind[1], records[body + 22 : pos])))
    if pos != n:
        raise RecordingError("chunk records overrun the chunk")
    return out


def iter_raw_packets(
    path: str | os.PathLike,
    start: float | None = None,
    end: float | None = None,
    *,
    links: Iterable[Link] | None = None,
    log_time_order: bool = True,
) -> Iterator[RawPacket]:
    """The raw packets of a recording, rebuilt exactly as they were written.

    ``start``/``end``: seconds from the first message of the file (``[start, end)``).
    ``links``: only these links. ``log_time_order=False`` yields file (write) order instead.
    """
    with _open(path) as f:
        try:
            reader = make_reader(f)
            summary = reader.get_summary()
        except (McapError, struct.error, EOFError, ValueError) as exc:
            raise RecordingError(
                f"{path}: unreadable MCAP ({exc}); try groundstation recover"
            ) from exc
        if summary is None or summary.statistics is None:
            raise RecordingError(f"{path}: no summary section; try groundstation recover")
        keep = None if links is None else {Link(x) for x in links}
        wanted: dict[int, tuple[Link, Direction]] = {}
        for cid, ch in summary.channels.items():
            kind = RAW_TOPICS.get(ch.topic)
            if kind is None and ch.topic.startswith("/raw/"):
                parts = ch.topic.split("/")
                try:
                    kind = (Link(parts[2]), Direction(parts[3]))
                except (ValueError, IndexError):
                    kind = None
            if kind is not None and (keep is None or kind[0] in keep):
                wanted[cid] = kind
        t0 = summary.statistics.message_start_time
        lo = None if start is None else t0 + round(start * 1e9)
        hi = None if end is None else t0 + round(end * 1e9)
        chunks = [
            c
            for c in summary.chunk_indexes
            if any(cid in wanted for cid in c.message_index_offsets) or not c.message_index_offsets
        ]
        chunks = [
            c
            for c in chunks
            if (lo is None or c.message_end_time >= lo)
            and (hi is None or c.message_start_time < hi)
        ]
        if not log_time_order:
            chunks.sort(key=lambda c: c.chunk_start_offset)
            for c in chunks:
                for _, pkt in _chunk_messages(_read_chunk(f, c), wanted, lo, hi):
                    yield pkt
            return
        chunks.sort(key=lambda c: (c.message_start_time, c.chunk_start_offset))
        # Later chunks' earliest start: a chunk ending before it cannot interleave with them.
        next_start = [0] * len(chunks)
        running = None
        for i in range(len(chunks) - 1, -1, -1):
            next_start[i] = running
            s = chunks[i].message_start_time
            running = s if running is None else min(running, s)
        # Ties in log time are broken by write order: (chunk offset, index in chunk).
        pending: list[tuple[int, int, int, RawPacket]] = []
        for i, c in enumerate(chunks):
            while pending and pending[0][0] < c.message_start_time:
                yield heapq.heappop(pending)[3]
            msgs = _chunk_messages(_read_chunk(f, c), wanted, lo, hi)
            ordered = all(msgs[k][0] <= msgs[k + 1][0] for k in range(len(msgs) - 1))
            isolated = next_start[i] is None or c.message_end_time < next_start[i]
            if not pending and ordered and isolated:
                for _, pkt in msgs:
                    yield pkt
                continue
            offset = c.chunk_start_offset
            for k, (log_time, pkt) in enumerate(msgs):
                heapq.heappush(pending, (log_time, offset, k, pkt))
        while pending:
            yield heapq.heappop(pending)[3]


def _read_chunk(f: io.BufferedReader, index: ChunkIndex) -> bytes:
    f.seek(index.chunk_start_offset + 9)
    chunk = Chunk.read(ReadDataStream(f))
    data = _decompress(chunk.compression, chunk.data, chunk.uncompressed_size)
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise RecordingError(f"chunk at offset {index.chunk_start_offset}: CRC mismatch")
    return data


def read_metadata(path: str | os.PathLike) -> dict[str, dict[str, str]]:
    """Every metadata record by name (a later record of the same name wins)."""
    with _open(path) as f:
        try:
            return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
        except (McapError, struct.error, EOFError, ValueError) as exc:
            raise RecordingError(f"{path}: unreadable MCAP ({exc})") from exc


def anchor_from_metadata(metadata: dict[str, dict[str, str]]) -> ClockAnchor | None:
    rec = metadata.get(RECORDING_METADATA)
    try:
        return ClockAnchor(int(rec["anchor_monotonic_ns"]), int(rec["anchor_epoch_ns"]))
    except (TypeError, KeyError, ValueError):
        return None


def summarize(path: str | os.PathLike) -> RecordingSummary:
    """Duration, channels with counts and schemas, metadata and the last status message.
    Works on truncated files too (``complete=False``), by scanning them."""
    size = Path(path).stat().st_size if Path(path).exists() else 0
    with _open(path) as f:
        try:
            reader = make_reader(f)
            header = reader.get_header()
            summary = reader.get_summary()
        except (McapError, struct.error, EOFError, ValueError):
            summary = None
            header = None
        if summary is None or summary.statistics is None:
            return _summarize_by_scan(path, size)
        stats = summary.statistics
        channels = []
        for cid in sorted(summary.channels):
            ch = summary.channels[cid]
            schema = summary.schemas.get(ch.schema_id)
            channels.append(
                ChannelSummary(
                    topic=ch.topic,
                    message_encoding=ch.message_encoding,
                    schema_name=schema.name if schema else "",
                    schema_encoding=schema.encoding if schema else "",
                    count=stats.channel_message_counts.get(cid, 0),
                    metadata=dict(ch.metadata),
                )
            )
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        last_status = None
        if any(c.topic == STATUS_TOPIC for c in channels):
            for _schema, _channel, message in reader.iter_messages(
                topics=[STATUS_TOPIC], reverse=True
            ):
                last_status = _json_or_none(message.data)
                break
        return RecordingSummary(
            path=str(path),
            size_bytes=size,
            complete=True,
            profile=header.profile if header else "",
            library=header.library if header else "",
            start_ns=stats.message_start_time,
            end_ns=stats.message_end_time,
            message_count=stats.message_count,
            chunk_count=stats.chunk_count,
            channels=tuple(channels),
            metadata=metadata,
            last_status=last_status,
            anchor=anchor_from_metadata(metadata),
        )


def _json_or_none(data: bytes) -> dict | None:
    try:
        obj = json.loads(data)
    except ValueError:
        return None
    return obj if isinstance(obj, dict) else None


def _summarize_by_scan(path: str | os.PathLike, size: int) -> RecordingSummary:
    from groundstation.recording.recover import scan

    try:
        result = scan(path)
    except (OSError, ValueError) as exc:
        raise RecordingError(f"{path}: not an MCAP recording ({exc})") from exc
    channels = tuple(
        ChannelSummary(
            topic=ch.topic,
            message_encoding=ch.message_encoding,
            schema_name=result.schemas[ch.schema_id].name if ch.schema_id in result.schemas else "",
            schema_encoding=(
                result.schemas[ch.schema_id].encoding if ch.schema_id in result.schemas else ""
            ),
            count=result.counts.get(cid, 0),
            metadata=dict(ch.metadata),
        )
        for cid, ch in sorted(result.channels.items())
    )
    metadata = {name: dict(data) for name, data in result.metadata}
    return RecordingSummary(
        path=str(path),
        size_bytes=size,
        complete=result.complete,
        profile=result.profile,
        library=result.library,
        start_ns=result.first_log_time or 0,
        end_ns=result.last_log_time or 0,
        message_count=result.messages,
        chunk_count=result.chunks_ok,
        channels=channels,
        metadata=metadata,
        last_status=_json_or_none(result.last_status) if result.last_status else None,
        anchor=anchor_from_metadata(metadata),
        salvage_note=result.describe_loss(),
    )
