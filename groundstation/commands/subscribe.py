"""``groundstation subscribe [KEYEXPR]``: print what the bridge publishes over Zenoh.

By default it connects to the bridge at ``tcp/127.0.0.1:7447`` (scouting off, listening
nowhere) and subscribes to ``cf/<name>/**``. JSON payloads are printed on one line each;
binary ones (image, particles) as their size and attachment.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from typing import Any

from groundstation.zenoh_bridge.config import add_zenoh_arguments, config_from_args, key_prefix


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "subscribe",
        help="pretty-print what the bridge publishes over Zenoh (default cf/<name>/**)",
        description=(
            "Subscribe to a Zenoh key expression and print every sample: key, then the JSON "
            "payload, or the size and attachment of binary payloads. Connects to "
            "tcp/127.0.0.1:7447 unless told otherwise."
        ),
        epilog="examples: groundstation subscribe | groundstation subscribe 'cf/cf/pose' --count 10",
    )
    p.add_argument("keyexpr", nargs="?", default=None, help="key expression (default cf/NAME/**)")
    p.add_argument("--count", type=int, default=None, help="exit after this many samples")
    p.add_argument("--duration", type=float, default=None, help="exit after this many seconds")
    p.add_argument("--raw", action="store_true", help="print JSON as received (no indenting)")
    add_zenoh_arguments(p)
    p.set_defaults(func=run)


def format_sample(key: str, payload: bytes, encoding: str, attachment: bytes | None,
                  *, raw: bool = False) -> str:  # fmt: skip
    """One sample as printable text."""
    if encoding.startswith("application/json") or encoding.startswith("text/"):
        try:
            body = json.loads(payload)
        except (json.JSONDecodeError, UnicodeDecodeError):
            return f"{key}: {payload[:200]!r}"
        text = json.dumps(body, separators=(",", ":")) if raw else json.dumps(body)
        return f"{key}: {text}"
    meta = ""
    if attachment:
        try:
            meta = " " + json.dumps(json.loads(attachment))
        except (json.JSONDecodeError, UnicodeDecodeError):
            meta = f" attachment {len(attachment)} B"
    return f"{key}: <{len(payload)} B {encoding or 'bytes'}>{meta}"


def run(args: argparse.Namespace) -> int:
    import zenoh

    keyexpr = args.keyexpr or f"{key_prefix(args.name)}/**"
    conf = config_from_args(args, role="connect")
    done = threading.Event()
    lock = threading.Lock()
    seen = [0]

    def on_sample(sample: zenoh.Sample) -> None:
        att = sample.attachment.to_bytes() if sample.attachment is not None else None
        line = format_sample(str(sample.key_expr), sample.payload.to_bytes(),
                             str(sample.encoding), att, raw=args.raw)  # fmt: skip
        with lock:
            if done.is_set():
                return
            try:
                sys.stdout.write(line + "\n")
                sys.stdout.flush()
            except BrokenPipeError:
                done.set()
                return
            seen[0] += 1
            if args.count is not None and seen[0] >= args.count:
                done.set()

    old = {s: signal.signal(s, lambda *_: done.set()) for s in (signal.SIGTERM, signal.SIGHUP)}
    session = zenoh.open(conf)
    try:
        sub = session.declare_subscriber(keyexpr, on_sample)
        end = None if args.duration is None else time.monotonic() + args.duration
        try:
            while not done.wait(0.1):
                if end is not None and time.monotonic() >= end:
                    break
        except KeyboardInterrupt:
            pass
        sub.undeclare()
    finally:
        session.close()
        for s, h in old.items():
            signal.signal(s, h)
    return 0
