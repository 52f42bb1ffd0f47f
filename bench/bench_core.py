"""Core loop and replay speed (issue 5, "Performance"), on a realistic packet mix.

The mix is a synthetic mock tour (bench/make_recording.py): cflib's connect exchange, log
data at 20 + 2 Hz, app-channel fragments of the ToF / RESULTS / TIMESTAMP frames, latency
pings, and the CPX stream of 160x120 JPEGs, TIME_SYNCs and RESULTS cut into TCP reads.

Prints:
1. ``CoreLoop.process`` throughput in raw packets/s: no sinks, then with a RecordingSink
   (raw only, and raw + decoded Foxglove channels) to memory and to a /tmp file;
2. decode-only throughput (``SessionDecoder.decode``) per kind of packet;
3. a 10-minute recording: generation time and file size, and replay at ``--max`` as a
   multiple of real time, without the model and with it (4096 particles), in-process
   (``replay_packets``) and through the CLI in a subprocess;
4. reader throughput (``iter_raw_packets``) on that file.

``BENCH_CORE_MINUTES`` (default 10) sets the length of the long recording;
``BENCH_CORE_PROFILE=1`` prints a cProfile summary (by own time) of each in-process replay
(the replay speeds printed then include the profiler's overhead). Measures only; never
asserts.
"""

from __future__ import annotations

import cProfile
import io
import logging
import os
import pstats
import re
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

from bench.make_recording import RecordingSpec, TourGenerator, write_recording
from groundstation.commands.replay import replay_packets
from groundstation.core import CoreLoop
from groundstation.decoding import SessionDecoder
from groundstation.digest import DigestSink
from groundstation.model_stage import ModelConfig
from groundstation.packets import Direction, Link, RawPacket
from groundstation.recording.reader import iter_raw_packets
from groundstation.recording.recorder import McapRecorder
from groundstation.recording_sink import RecordingSink
from groundstation.session import Session, SessionConfig

MIX_SECONDS = 120.0
REPEATS = 3


def _best(fn: Callable[[], object], repeats: int = REPEATS) -> float:
    """Best wall time of ``repeats`` runs (the least disturbed by the shared machine)."""
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def kind_of(pkt: RawPacket) -> str:
    """A label for the packet's kind, as the decoder tells them apart."""
    if pkt.link == Link.CPX:
        return "cpx stream bytes" if pkt.data else "cpx reconnect marker"
    if pkt.link == Link.SERIAL:
        return "serial"
    if pkt.direction == Direction.TX:
        return "crtp tx (requests)"
    head = pkt.data[0] if pkt.data else 0
    port, channel = head >> 4, head & 0x03
    if port == 5 and channel == 2:
        return "crtp log data"
    if port == 13 and channel == 2:
        return "crtp app-channel fragment"
    if port == 5:
        return "crtp log toc/control"
    return "crtp other rx"


# 1. the core loop ------------------------------------------------------------------------
def bench_core_loop(packets: list[RawPacket], tmp: Path) -> None:
    n = len(packets)
    span = (packets[-1].t_host_ns - packets[0].t_host_ns) / 1e9
    mix = Counter(kind_of(p) for p in packets)
    print(
        f"packet mix: {n} packets in {span:.0f} s ({n / span:.0f}/s): "
        + ", ".join(f"{k} {v / span:.1f}/s" for k, v in mix.most_common())
    )

    def run(make_sinks: Callable[[], list]) -> Callable[[], None]:
        def go() -> None:
            loop = CoreLoop(make_sinks())
            for p in packets:
                loop.process(p)
            loop.stop()  # closes the sinks: the recorder's summary is part of the cost

        return go

    def to_memory(decoded: bool) -> Callable[[], list]:
        return lambda: [RecordingSink(McapRecorder(io.BytesIO()), decoded=decoded)]

    def to_file(decoded: bool) -> Callable[[], list]:
        return lambda: [RecordingSink(McapRecorder(tmp / "core.mcap"), decoded=decoded)]

    cases = [
        ("no sinks", lambda: []),
        ("RecordingSink raw only -> BytesIO", to_memory(False)),
        ("RecordingSink raw + decoded -> BytesIO", to_memory(True)),
        ("RecordingSink raw only -> /tmp file", to_file(False)),
        ("RecordingSink raw + decoded -> /tmp file", to_file(True)),
    ]
    for label, sinks in cases:
        dt = _best(run(sinks))
        print(
            f"CoreLoop.process, {label}: {n / dt:,.0f} packets/s "
            f"({span / dt:,.0f}x the live rate of this mix)"
        )


# 2. decode only, per kind ------------------------------------------------------------------
def bench_decode(packets: list[RawPacket]) -> None:
    # The connect exchange teaches the decoder the log layouts; it is fed before timing.
    setup_kinds = {"crtp tx (requests)", "crtp log toc/control", "cpx reconnect marker"}
    setup = [p for p in packets if kind_of(p) in setup_kinds]
    by_kind: dict[str, list[RawPacket]] = {}
    for p in packets:
        by_kind.setdefault(kind_of(p), []).append(p)
    full = SessionDecoder()
    dt = _best(lambda: [full.decode(p) for p in packets], 1)
    print(f"SessionDecoder.decode, whole mix: {len(packets) / dt:,.0f} packets/s")
    for kind, group in sorted(by_kind.items(), key=lambda kv: -len(kv[1])):
        if len(group) < 100:
            continue
        nbytes = sum(len(p.data) for p in group)
        messages = 0

        def go(group: list[RawPacket] = group) -> None:
            nonlocal messages
            dec = SessionDecoder()
            for p in setup:
                dec.decode(p)
            t = time.perf_counter()
            messages = sum(len(dec.decode(p)) for p in group)
            go.elapsed = time.perf_counter() - t  # type: ignore[attr-defined]

        best = float("inf")
        for _ in range(REPEATS):
            go()
            best = min(best, go.elapsed)  # type: ignore[attr-defined]
        print(
            f"  decode {kind}: {len(group) / best:,.0f} packets/s, "
            f"{nbytes / best / 1e6:,.1f} MB/s, {messages / best:,.0f} messages/s"
        )


# 3. the 10-minute recording -------------------------------------------------------------------
def _replay_in_process(
    path: Path, model: ModelConfig | None, sinks: tuple = ()
) -> tuple[float, int, float, str]:
    """Replay speed, packets, wall seconds and a note of what was decoded."""
    session = Session(SessionConfig(model=model), sinks=list(sinks))
    if os.environ.get("BENCH_CORE_PROFILE"):
        prof = cProfile.Profile()
        res = prof.runcall(replay_packets, session, path, rate=None, progress=None)
        print(f"  profile ({'model on' if model else 'no model'}, {len(sinks)} extra sinks):")
        out = io.StringIO()
        pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(15)
        for line in out.getvalue().splitlines():
            if line.strip() and not line.startswith(("   Ordered", "   List")):
                print("   " + line)
    else:
        res = replay_packets(session, path, rate=None, progress=None)
    session.loop.stop()
    # A fast replay that decoded nothing would be a meaningless figure: say what it did.
    loop = session.loop
    errors = sum(loop.decode_errors.values()) + sum(loop.sink_errors.values())
    note = f"{sum(loop.messages.values()):,} messages, {errors} decode/sink errors"
    if session.model is not None:
        note += f", {session.model.updates:,} model updates"
    return res.speed, res.packets, res.wall_s, note


_SPEED = re.compile(r"in ([\d.]+) s = ([\d.]+)x real time")


def _replay_cli(path: Path, extra: list[str]) -> tuple[float, float, float] | None:
    cmd = [sys.executable, "-m", "groundstation", "replay", str(path), "--max", *extra]
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
    wall = time.perf_counter() - t
    m = _SPEED.search(proc.stderr)
    if proc.returncode != 0 or m is None:
        print(f"  CLI replay failed (status {proc.returncode}): {proc.stderr.strip()[-300:]}")
        return None
    return float(m.group(2)), float(m.group(1)), wall


def bench_long_recording(tmp: Path, minutes: float) -> Path:
    duration = minutes * 60.0
    spec = RecordingSpec(duration_s=duration)
    path = tmp / f"tour-{minutes:g}min.mcap"
    res = write_recording(path, spec)
    n = sum(res.packets.values())
    print(
        f"generated {minutes:g}-minute recording (raw channels only): "
        f"{res.file_bytes / 1e6:.2f} MB, {n} packets, in {res.wall_s:.1f} s "
        f"({duration / res.wall_s:.1f}x real time; the simulation dominates)"
    )
    decoded_path = tmp / f"tour-{minutes:g}min-decoded.mcap"
    res_d = write_recording(decoded_path, spec, decoded=True)
    print(
        f"generated the same with decoded Foxglove channels: {res_d.file_bytes / 1e6:.2f} MB "
        f"in {res_d.wall_s:.1f} s"
    )
    decoded_path.unlink()

    speed, packets, wall, note = _replay_in_process(path, None)
    print(
        f"replay --max in-process (replay_packets), no model: {speed:.1f}x real time "
        f"({packets / wall:,.0f} packets/s, {wall:.2f} s; {note}) [target >= 50x]"
    )
    speed, _, wall, _ = _replay_in_process(path, None, (DigestSink(),))
    print(
        f"replay --max in-process with a DigestSink (what replay --digest adds): {speed:.1f}x "
        f"real time ({wall:.2f} s)"
    )
    cli = _replay_cli(path, [])
    if cli:
        print(
            f"replay --max CLI subprocess, no model: {cli[0]:.1f}x real time as the CLI "
            f"reports it ({cli[1]:.2f} s of replay; {cli[2]:.2f} s with start-up, "
            f"= {duration / cli[2]:.1f}x)"
        )
    speed, packets, wall, note = _replay_in_process(path, ModelConfig(particle_num=4096))
    print(
        f"replay --max in-process, model on (4096 particles): {speed:.1f}x real time "
        f"({wall:.2f} s; {note})"
    )
    cli = _replay_cli(path, ["--model", "--particles", "4096"])
    if cli:
        print(
            f"replay --max CLI subprocess, model on (4096 particles): {cli[0]:.1f}x real "
            f"time ({cli[1]:.2f} s; {cli[2]:.2f} s with start-up)"
        )
    return path


# 4. the reader ----------------------------------------------------------------------------------
def bench_reader(path: Path) -> None:
    for order in (False, True):
        count = 0

        def go(order: bool = order) -> None:
            nonlocal count
            count = sum(1 for _ in iter_raw_packets(path, log_time_order=order))

        dt = _best(go)
        label = "log-time order" if order else "write order (what replay uses)"
        print(f"iter_raw_packets, {label}: {count / dt:,.0f} packets/s ({dt:.2f} s for the file)")


def main() -> None:
    minutes = float(os.environ.get("BENCH_CORE_MINUTES", "10"))
    # The synthetic GAP9 runs no MCL (its RESULTS poses are zeros), so the model stage's
    # one-time HIL divergence warning is expected here and would only interleave the output.
    logging.getLogger("groundstation.model_stage").setLevel(logging.ERROR)
    with tempfile.TemporaryDirectory(prefix="bench-core-") as d:
        tmp = Path(d)
        packets = list(TourGenerator(RecordingSpec(duration_s=MIX_SECONDS)))
        bench_core_loop(packets, tmp)
        bench_decode(packets)
        path = bench_long_recording(tmp, minutes)
        bench_reader(path)


if __name__ == "__main__":
    main()
