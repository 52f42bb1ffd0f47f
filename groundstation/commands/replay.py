"""``groundstation replay``: a recording's raw packets back through the core loop.

The raw channels are fed, in log-time order, through the very decoder, model and sinks a
live session uses, so the decoded stream is identical to the live one (``--digest`` prints
its fingerprint to compare). ``--through-mock`` instead has the mock drone re-emit them over
UDP/TCP so the real link code path runs.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

from groundstation.commands._common import StopSignal, add_model_options, model_config
from groundstation.digest import DigestSink
from groundstation.recording.reader import (
    RecordingError,
    anchor_from_metadata,
    iter_raw_packets,
    read_metadata,
    summarize,
)
from groundstation.session import Session, SessionConfig


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay",
        help="replay a recording through the core loop",
        description=__doc__.splitlines()[0],
    )
    p.add_argument("file", type=Path, help="the .mcap recording")
    speed = p.add_mutually_exclusive_group()
    speed.add_argument("--rate", type=float, default=1.0, help="speed factor (default 1.0)")
    speed.add_argument("--max", action="store_true", help="as fast as possible")
    p.add_argument("--loop", action="store_true", help="start again at the end (Ctrl-C stops)")
    p.add_argument("--start", type=float, help="seconds from the start of the recording")
    p.add_argument("--end", type=float, help="seconds from the start of the recording")
    p.add_argument("-o", "--output", type=Path, help="re-record the replayed session here")
    p.add_argument("--digest", action="store_true", help="print the decoded-stream digest")
    p.add_argument(
        "--through-mock",
        action="store_true",
        help="re-emit the packets from the mock drone over UDP/TCP (real links)",
    )
    add_model_options(p, default_on=False)
    from groundstation.detector_stage import add_detector_arguments

    add_detector_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.rate <= 0:
        raise SystemExit("--rate must be positive")
    try:
        summary = summarize(args.file)
        meta = read_metadata(args.file)
    except (RecordingError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if args.through_mock:
        from groundstation.commands.replay_mock import run_through_mock

        return run_through_mock(args, summary)
    span = summary.duration_s
    if args.end is not None:
        span = min(span, args.end)
    span -= args.start or 0.0
    from groundstation.detector_stage import detector_stages
    from groundstation.mock.replay_drone import ReplayDigest

    # hashing every field costs a good part of a replay: only when asked for
    digest = DigestSink() if args.digest else None
    content = ReplayDigest() if args.digest else None  # what --through-mock prints too
    counts: Counter[str] = Counter()
    result: ReplayResult | None = None
    with StopSignal() as stop:
        while True:
            det = detector_stages(args, synchronous=True)  # replay: inline, nothing dropped
            cfg = SessionConfig(
                output=args.output,
                model=det.model_config(model_config(args)),
                map_path=args.map,
                anchor=anchor_from_metadata(meta),
            )
            digests = [d for d in (digest, content) if d is not None]
            session = Session(cfg, sinks=[*digests, *det.sinks], processors=det.processors)
            det.attach(session.loop, session.model)
            result = replay_packets(
                session,
                args.file,
                rate=None if args.max else args.rate,
                start=args.start,
                end=args.end,
                span_s=span,
                stop=stop,
            )
            session.loop.stop()
            counts.update({k: v for k, v in session.loop.messages.items() if k != "Status"})
            if not args.loop or stop.event.is_set():
                break
    assert result is not None
    print(
        f"\nreplayed {result.packets} packets ({result.duration_s:.1f} s of recording) in "
        f"{result.wall_s:.2f} s = {result.speed:.1f}x real time",
        file=sys.stderr,
    )
    print("messages: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    if session.model is not None:
        print("model: " + ", ".join(f"{k} {v}" for k, v in session.model.summary().items()))
    if det.summary():
        print("ground detector: " + ", ".join(f"{k} {v}" for k, v in det.summary().items()))
    if digest is not None and content is not None:
        print(f"digest {digest.hexdigest}")
        print(f"content digest {content.hexdigest}")
    return 0


class ReplayResult:
    def __init__(self, packets: int, duration_s: float, wall_s: float) -> None:
        self.packets = packets
        self.duration_s = duration_s
        self.wall_s = wall_s

    @property
    def speed(self) -> float:
        return self.duration_s / self.wall_s if self.wall_s > 0 else float("inf")


def replay_packets(
    session: Session,
    path: Path,
    *,
    rate: float | None,
    start=None,
    end=None,
    span_s: float = 0.0,
    stop: StopSignal | None = None,
    progress=sys.stderr,
) -> ReplayResult:
    """Feeds the raw packets synchronously through ``session.loop``; ``rate=None`` is max
    speed. Prints a progress bar when ``progress`` is a terminal."""
    t_first = None
    n = 0
    wall0 = time.monotonic()
    last_bar = 0.0
    t_last = 0
    tty = progress is not None and progress.isatty()
    # Write order is the live core loop's order (links stamp, then queue: across links the
    # stamps need not be sorted), so replaying in it reproduces the live decoded stream.
    for pkt in iter_raw_packets(path, start, end, log_time_order=False):
        if t_first is None:
            t_first = pkt.t_host_ns
        t_last = pkt.t_host_ns
        rel = (pkt.t_host_ns - t_first) / 1e9
        if rate is not None:
            delay = rel / rate - (time.monotonic() - wall0)
            if delay > 0 and (stop.wait(delay) if stop else time.sleep(delay)):
                break
        elif stop is not None and stop.event.is_set():
            break
        session.loop.process(pkt)
        n += 1
        now = time.monotonic()
        if tty and now - last_bar > 0.25:
            last_bar = now
            frac = min(rel / span_s, 1.0) if span_s > 0 else 0.0
            bar = "#" * int(frac * 30)
            progress.write(
                f"\r[{bar:<30}] {frac * 100:5.1f}%  {rel:7.1f} s  "
                f"{rel / max(now - wall0, 1e-9):6.1f}x"
            )
            progress.flush()
    wall = time.monotonic() - wall0
    dur = 0.0 if t_first is None else (t_last - t_first) / 1e9
    return ReplayResult(n, dur, wall)
