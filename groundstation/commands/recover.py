"""``groundstation recover BROKEN.mcap -o FIXED.mcap``: salvage every complete chunk of a
recording whose writer died, into a new finished file, and say what was saved and lost."""

from __future__ import annotations

import argparse
import sys

from groundstation.recording.recover import recover


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "recover",
        help="salvage a truncated recording",
        description="Rebuild a valid MCAP file from a truncated one (the recorder was killed): "
        "every complete chunk, with its channels and schemas, and all metadata are copied; "
        "the incomplete tail is reported.",
    )
    p.add_argument("broken", help="the truncated .mcap")
    p.add_argument("-o", "--output", required=True, help="the new .mcap to write")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        r = recover(args.broken, args.output)
    except (OSError, ValueError) as exc:
        sys.stderr.write(f"groundstation recover: error: {exc}\n")
        return 1
    span = ""
    if r.first_log_time is not None and r.last_log_time is not None:
        span = f", {(r.last_log_time - r.first_log_time) / 1e9:.3f} s"
    sys.stdout.write(
        f"saved: {r.messages} messages in {r.chunks_ok} chunks{span}, "
        f"{len(r.metadata)} metadata records, {r.attachments} attachments -> {args.output}\n"
        f"used {r.valid_bytes} of {r.source_size} bytes\n"
        f"{r.describe_loss()}\n"
    )
    return 0
