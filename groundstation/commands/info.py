"""``groundstation info FILE``: what a recording holds (duration, channels, counts, schemas,
metadata, the last status/drop counters). Works on truncated files too, by scanning."""

from __future__ import annotations

import argparse
import json
import sys
import time

from groundstation.recording.reader import RecordingError, RecordingSummary, summarize


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "info",
        help="summarise a recording",
        description="Summarise an MCAP recording: duration, channels with message counts and "
        "schemas, metadata records and the last status message (drops, decode errors).",
    )
    p.add_argument("file", help="the .mcap recording")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(func=run)


def _utc(epoch_ns: int) -> str:
    if not epoch_ns:
        return "-"
    secs, ns = divmod(epoch_ns, 1_000_000_000)
    return time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(secs)) + f".{ns // 1_000_000:03d}Z"


def _size(n: int) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{n} B"
        n /= 1024
    return f"{n} B"


def format_summary(s: RecordingSummary) -> str:
    lines = [
        f"file:      {s.path} ({_size(s.size_bytes)})"
        + ("" if s.complete else "  TRUNCATED: run `groundstation recover`"),
        f"writer:    {s.library or '-'} (profile {s.profile or '-'})",
        f"start:     {_utc(s.start_ns)}",
        f"end:       {_utc(s.end_ns)}",
        f"duration:  {s.duration_s:.3f} s",
        f"messages:  {s.message_count} in {s.chunk_count} chunks",
    ]
    if not s.complete and s.salvage_note:
        lines.append(f"salvage:   {s.salvage_note}")
    lines.append("channels:")
    width = max((len(c.topic) for c in s.channels), default=5)
    dur = s.duration_s
    for c in s.channels:
        rate = f"{c.count / dur:8.1f}/s" if dur > 0 else "       -  "
        kind = c.schema_name or "(no schema)"
        lines.append(f"  {c.topic:<{width}}  {c.count:>9}  {rate}  {c.message_encoding:<28} {kind}")
    if s.metadata:
        lines.append("metadata:")
        for name, data in s.metadata.items():
            lines.append(f"  {name}:")
            for k, v in data.items():
                lines.append(f"    {k}: {v}")
    if s.last_status is not None:
        lines.append("last status:")
        lines.append("  " + json.dumps(s.last_status, sort_keys=True))
    return "\n".join(lines) + "\n"


def summary_dict(s: RecordingSummary) -> dict:
    return {
        "path": s.path,
        "size_bytes": s.size_bytes,
        "complete": s.complete,
        "profile": s.profile,
        "library": s.library,
        "start_ns": s.start_ns,
        "end_ns": s.end_ns,
        "duration_s": s.duration_s,
        "message_count": s.message_count,
        "chunk_count": s.chunk_count,
        "channels": [
            {
                "topic": c.topic,
                "count": c.count,
                "message_encoding": c.message_encoding,
                "schema_name": c.schema_name,
                "schema_encoding": c.schema_encoding,
            }
            for c in s.channels
        ],
        "metadata": s.metadata,
        "last_status": s.last_status,
        "salvage_note": s.salvage_note,
    }


def run(args: argparse.Namespace) -> int:
    try:
        s = summarize(args.file)
    except (RecordingError, OSError) as exc:
        sys.stderr.write(f"groundstation info: error: {exc}\n")
        return 1
    if args.json:
        sys.stdout.write(json.dumps(summary_dict(s), sort_keys=True) + "\n")
    else:
        sys.stdout.write(format_summary(s))
    return 0
