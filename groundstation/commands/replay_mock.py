"""``groundstation replay FILE --through-mock``: replay through the mock link.

Instead of feeding the raw packets straight into the core loop, a
:class:`~groundstation.mock.replay_drone.ReplayDrone` serves the recording over UDP (CRTP,
answering cflib's connect exchange like the mock drone) and TCP (the recorded CPX byte
stream), and an ordinary :class:`~groundstation.session.Session` connects to it with its
real ``RadioLink`` (cflib) and ``WifiLink``. So the link code runs as in a live session; the
decoded stream equals the live one except for host time (see
:class:`~groundstation.mock.replay_drone.ReplayDigest`, which ``--digest`` prints).
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from groundstation.commands._common import StopSignal, model_config
from groundstation.core import Processor, Sink
from groundstation.mock.replay_drone import (
    RecordingScan,
    ReplayDigest,
    ReplayDrone,
    ReplayStats,
    scan_recording,
)
from groundstation.model_stage import ModelConfig
from groundstation.recording.reader import RecordingError
from groundstation.session import Session, SessionConfig

CONNECT_TIMEOUT_S = 20.0


class SessionConsumer:
    """The replay's view of the ground: packets the core loop has processed (so the replay
    at full speed never outruns the decoder), CPX bytes the WiFi link has read."""

    def __init__(self, session: Session) -> None:
        self.session = session

    def crtp_received(self) -> int:
        return self.session.loop.packets.get("crtp/rx", 0)

    def cpx_bytes_received(self) -> int:
        link = self.session.links.get("cpx")
        return 0 if link is None else link.stats.bytes_rx

    def serial_bytes_received(self) -> int:
        link = self.session.links.get("serial")
        return 0 if link is None else link.stats.bytes_rx


@dataclass
class ThroughMockResult:
    stats: ReplayStats
    final: dict[str, object]  # the session's final status
    scan: RecordingScan
    drained: bool
    connect_s: float


def replay_through_mock(
    path: str | Path,
    *,
    rate: float | None = 1.0,
    start: float | None = None,
    end: float | None = None,
    loop: bool = False,
    sinks: Iterable[Sink] = (),
    processors: Iterable[Processor] = (),
    output: Path | None = None,
    model: ModelConfig | None = None,
    map_path: Path | None = None,
    stop: threading.Event | None = None,
    progress: TextIO | None = None,
) -> ThroughMockResult:
    """Serve ``path`` from a ReplayDrone and receive it with a real Session; the Session's
    sinks see the replayed decoded stream. Raises RecordingError for an unreadable file and
    ConnectionError when the links do not come up."""
    stop = stop if stop is not None else threading.Event()
    scan = scan_recording(path)
    with ReplayDrone(path, scan=scan) as drone:
        cpx = drone.cpx_address
        cfg = SessionConfig(
            uri=drone.crtp_uri,
            wifi=None if cpx is None else f"{cpx[0]}:{cpx[1]}",
            serial=drone.serial_url,
            output=output,
            model=model,
            map_path=map_path,
            log_blocks=scan.log_blocks(),
            metadata={"replay": {"source": str(path), "through_mock": True}},
        )
        session = Session(cfg, sinks=sinks, processors=processors)
        t0 = time.monotonic()
        session.start()
        try:
            if not drone.wait_for_client(CONNECT_TIMEOUT_S, stop):
                missing = drone.missing_blocks()
                raise ConnectionError(
                    "the links did not connect to the replay drone within "
                    f"{CONNECT_TIMEOUT_S:.0f} s"
                    + (f" (log blocks not created: {missing})" if missing else "")
                )
            connect_s = time.monotonic() - t0
            consumer = SessionConsumer(session)
            span = scan.duration_s if end is None else min(scan.duration_s, end)
            span -= start or 0.0
            bar = _ProgressBar(progress, span) if progress is not None else None
            while True:
                stats = drone.replay(
                    rate=rate,
                    start=start,
                    end=end,
                    consumer=consumer,
                    stop=stop,
                    progress=bar.update if bar is not None else None,
                )
                drained = drone.drain(consumer, stats)
                if not loop or stop.is_set():
                    break
        finally:
            final = session.stop()
    return ThroughMockResult(stats, final, scan, drained, connect_s)


class _ProgressBar:
    def __init__(self, out: TextIO, span_s: float) -> None:
        self.out = out
        self.span_s = span_s
        self.tty = out.isatty()
        self.last_line = time.monotonic()  # a log file: the first line after 5 s

    def update(self, rel: float, stats: ReplayStats) -> None:
        frac = min(rel / self.span_s, 1.0) if self.span_s > 0 else 0.0
        speed = rel / max(stats.wall_s, 1e-9)
        text = (
            f"{frac * 100:5.1f}%  {rel:7.1f} s  {speed:6.1f}x  "
            f"crtp {stats.crtp_sent}  cpx {stats.cpx_bytes_sent / 1e6:.1f} MB"
        )
        if self.tty:
            bar = "#" * int(frac * 30)
            self.out.write(f"\r[{bar:<30}] {text}")
            self.out.flush()
        elif time.monotonic() - self.last_line >= 5.0:  # a log file: a line every 5 s
            self.last_line = time.monotonic()
            self.out.write(text + "\n")
            self.out.flush()


def run_through_mock(args: argparse.Namespace, summary: object) -> int:
    """The ``--through-mock`` branch of ``groundstation replay``."""
    digest = ReplayDigest()
    try:
        with StopSignal() as stop:
            result = replay_through_mock(
                args.file,
                rate=None if args.max else args.rate,
                start=args.start,
                end=args.end,
                loop=args.loop,
                sinks=[digest],
                output=args.output,
                model=model_config(args),
                map_path=args.map,
                stop=stop.event,
                progress=sys.stderr,
            )
    except (RecordingError, OSError, ConnectionError) as exc:
        print(f"\nerror: {exc}", file=sys.stderr)
        return 1
    s = result.stats
    core = result.final.get("core", {})
    assert isinstance(core, dict)
    print(
        f"\nreplayed through the mock link: {s.crtp_sent} CRTP packets, "
        f"{s.cpx_bytes_sent / 1e6:.2f} MB of CPX"
        + (f", {s.serial_bytes_sent} serial bytes" if s.serial_bytes_sent else "")
        + f" ({s.duration_s:.1f} s of recording) in "
        f"{s.wall_s:.2f} s = {s.speed:.1f}x real time (links up after {result.connect_s:.2f} s)",
        file=sys.stderr,
    )
    problems = []
    if s.log_unmapped:
        problems.append(f"{s.log_unmapped} log packets of blocks the client did not create")
    if s.cpx_lost:
        problems.append(f"{s.cpx_lost} CPX chunks with no client")
    if s.serial_lost:
        problems.append(f"{s.serial_lost} serial reads with no client")
    if s.flow_timeouts:
        problems.append(f"{s.flow_timeouts} flow-control timeouts (packets lost on the way)")
    if not result.drained:
        problems.append("the client did not receive everything before the end")
    drops = core.get("queue_drops", {})
    errors = core.get("decode_errors", {})
    if drops or errors:
        problems.append(f"queue drops {drops}, decode errors {errors}")
    if problems:
        print("warning: " + "; ".join(problems), file=sys.stderr)
    print("messages: " + ", ".join(f"{k} {v}" for k, v in sorted(digest.counts.items())))
    model = result.final.get("model")
    if isinstance(model, dict):
        print("model: " + ", ".join(f"{k} {v}" for k, v in model.items()))
    if args.digest:
        # Host times differ through the mock: this is the host-time-free digest.
        print(f"content digest {digest.hexdigest}")
        for link, value in digest.per_link.items():
            print(f"  {link} {value}")
    return 0
