"""``groundstation record``: links to MCAP, with a live status line and a summary."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from groundstation.commands._common import (
    StatusPrinter,
    StopSignal,
    add_firmware_option,
    add_link_options,
)
from groundstation.session import Session, SessionConfig, StatusTracker


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "record",
        help="record a session to MCAP",
        description="Record every packet of the drone's links to an MCAP file "
        "(raw channels for exact replay, decoded channels for Foxglove).",
    )
    add_link_options(p)
    p.add_argument("-o", "--output", type=Path, required=True, help="the .mcap file to write")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    add_firmware_option(p)
    p.set_defaults(func=run)


def make_session(args: argparse.Namespace, *, sinks=(), processors=(), **kw) -> Session:
    """The Session the link and firmware options ask for (shared by record and run)."""
    if not (args.uri or args.wifi or args.serial):
        raise SystemExit("give at least one link: --uri, --wifi or --serial")
    cfg = SessionConfig(uri=args.uri, wifi=args.wifi, serial=args.serial, **kw)
    pre: list = []
    sinks = list(sinks)
    processors = list(processors)
    if getattr(args, "firmware", "bridge") == "nano-smcl":
        from groundstation.nanosmcl import session_stages

        stages = session_stages()
        cfg.log_blocks = tuple(stages.log_blocks)
        cfg.metadata["firmware"] = {"persona": "nano-smcl"}
        pre += stages.before_model
        processors = stages.after_model + processors
        sinks += stages.sinks
    return Session(cfg, sinks=sinks, processors=processors, pre_processors=pre)


def run(args: argparse.Namespace) -> int:
    if args.duration is not None and args.duration <= 0:
        raise SystemExit("--duration must be positive")
    session = make_session(args, output=args.output)
    printer = StatusPrinter(lambda: StatusTracker.line(session.tracker.sample()))
    print(f"recording to {args.output} (Ctrl-C to stop)", flush=True)
    with StopSignal(args.duration) as stop:
        session.start()
        while not stop.wait(1.0):
            printer.update()
    printer.done()
    final = session.stop()
    print_summary(args.output, final, stop.reason)
    return 0


def print_summary(path: Path, final: dict, reason: str) -> None:
    core = final.get("core", {})
    print(f"stopped ({reason}); wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")
    print("packets: " + json.dumps(core.get("packets", {})))
    print("messages: " + json.dumps(core.get("messages", {})))
    drops = {**core.get("queue_drops", {}), **core.get("decode_errors", {})}
    print("drops and decode errors: " + (json.dumps(drops) if drops else "none"))
