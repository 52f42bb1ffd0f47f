"""A synthetic recording of a mock tour, made offline: no sockets, no threads, no wall clock.

The benchmarks need long recordings (10 minutes) without flying the mock for 10 minutes. This
module steps the deterministic :class:`~groundstation.mock.sim.Simulation` as fast as it can
and turns its events into the raw packets a live ``groundstation record`` against the mock
would have captured, stamped with plausible host times:

- CRTP (cflib over the radio/UDP link; cflib sets link bits 3 on every header it reports):
  the connect exchange (link source, protocol version, log reset, log TOC info and every
  item, CREATE_BLOCK_V2 and START_BLOCK for the two default blocks of
  :data:`groundstation.links.radio.DEFAULT_LOG_BLOCKS`, each request tx and its reply rx),
  then ``stateEstimate`` log data at 20 Hz and the status block at 2 Hz, the app-channel
  fragments of the GAP9 frames (TOF_MEASUREMENT at 15 Hz, the RESULTS frame answered inside
  that exchange, TIMESTAMP at most once a second, as the bridge app forwards them) and
  cflib's latency pings (link echo, 10 Hz, tx and rx).
- CPX (the NINA TCP stream): the empty "new connection" marker first (see
  :mod:`groundstation.links.wifi`), then the streamer's TIME_SYNC (10 Hz), IMAGE (5 Hz,
  small JPEGs) and RESULTS buffers as TCP bytes, cut into reads of at most one TCP segment.

Every packet is built by the project's own encoders (``protocol.*`` messages, the app-channel
``Fragmenter``, ``streamer.encode_message``, ``cpx.encode_tcp``); nothing is packed here.
Packets of one link arrive in order with a transport latency drawn from a seeded RNG; the
file holds them in host-time order, which is the order the live core loop would have seen.

Not generated (they do not affect decoding or the model): cflib's param and memory TOC
fetches at connect, and the null packets a real Crazyradio reports while polling.

Run ``python -m bench.make_recording -o /tmp/tour.mcap --duration 600`` (``--decoded`` adds
the Foxglove channels by running the real decoder and RecordingSink over the packets).
"""

from __future__ import annotations

import argparse
import heapq
import itertools
import math
import sys
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from groundstation.core import CoreLoop
from groundstation.decoding import SessionDecoder
from groundstation.links.radio import DEFAULT_LOG_BLOCKS, LogBlockSpec
from groundstation.mock.crtp_server import LOG_TOC_CRC, LOG_VARIABLES
from groundstation.mock.drone import results_frame
from groundstation.mock.sim import (
    CameraConfig,
    CameraEvent,
    Gap9Config,
    ResultsEvent,
    SimConfig,
    Simulation,
    TimestampEvent,
    TofEvent,
)
from groundstation.packets import Direction, Link, RawPacket
from groundstation.recording.recorder import ClockAnchor, McapRecorder
from groundstation.recording_sink import RecordingSink
from onboard_model.map import SemanticMap
from protocol import cpx, log, platform, streamer
from protocol.appchannel import Fragmenter
from protocol.crtp import HOST_LINK_BITS, CrtpMessage, CrtpPacket, PlatformChannel, Port
from protocol.spi import Odometry, TimestampFrame, TofMeasurementFrame

# Host monotonic time of the recording's first packet and the wall clock it maps to: fixed,
# so two generations with the same spec are byte-identical.
T0_HOST_NS = 1_000_000_000_000
T0_EPOCH_NS = 1_800_000_000_000_000_000
TIMESTAMP_FORWARD_MIN_MS = 1000  # the bridge app forwards TIMESTAMP frames at most 1/s
TCP_SEGMENT = 1460  # what one recv() typically returns from a WiFi peer


@dataclass(frozen=True)
class RecordingSpec:
    """What to generate. Defaults: the lab tour, 160x120 JPEGs, the GAP9's MCL off."""

    duration_s: float = 600.0
    seed: int = 0
    pattern: str = "tour"
    image_width: int = 160
    image_height: int = 120
    jpeg_quality: int = 80
    gap9_particles: int = 0  # 0: the mock GAP9 runs no MCL (RESULTS poses are zeros)
    step_s: float = 0.002  # simulation step (what the mock's stepping thread uses)
    time_sync_period_s: float = 0.1
    echo_period_s: float = 0.1  # cflib's latency ping
    log_blocks: tuple[LogBlockSpec, ...] = DEFAULT_LOG_BLOCKS
    radio_latency_s: tuple[float, float] = (0.001, 0.004)  # uniform range, one way
    radio_packet_gap_s: float = 0.0004  # the radio carries one packet at a time
    wifi_latency_s: tuple[float, float] = (0.003, 0.015)
    wifi_bytes_per_s: float = 2.0e6
    cpx_read_size: int = TCP_SEGMENT

    def sim_config(self) -> SimConfig:
        camera = CameraConfig(
            width=self.image_width,
            height=self.image_height,
            image_format="jpeg",
            jpeg_quality=self.jpeg_quality,
        )
        if self.gap9_particles > 0:
            gap9 = Gap9Config(mcl=True, particle_num=self.gap9_particles)
        else:
            gap9 = Gap9Config(mcl=False)
        return SimConfig(seed=self.seed, camera=camera, gap9=gap9)


@dataclass
class GenerationResult:
    """What was generated; ``expected`` counts the decoded messages a replay must yield, by
    payload type name (the keys of :attr:`groundstation.core.CoreLoop.messages`)."""

    path: Path | None
    packets: Counter[str] = field(default_factory=Counter)  # "crtp/rx" -> count
    expected: Counter[str] = field(default_factory=Counter)
    duration_s: float = 0.0
    wall_s: float = 0.0
    file_bytes: int = 0


class _Channel:
    """One link direction's transport: in-order delivery, random latency, serialisation."""

    def __init__(self, link: Link, direction: Direction, latency: tuple[float, float], rng) -> None:
        self.link = link
        self.direction = direction
        self.latency = latency
        self.rng = rng
        self.last_ns = 0

    def arrival_ns(self, t_s: float, busy_s: float) -> int:
        lo, hi = self.latency
        t = T0_HOST_NS + round((t_s + self.rng.uniform(lo, hi)) * 1e9)
        t = max(t, self.last_ns + round(busy_s * 1e9))
        self.last_ns = t
        return t


def _crtp_bytes(message: CrtpMessage) -> bytes:
    return message.to_packet(HOST_LINK_BITS).encode()


class TourGenerator:
    """Yields the raw packets of ``spec`` in host-time order; :attr:`expected` and
    :attr:`packets` are complete once the iterator is exhausted."""

    def __init__(self, spec: RecordingSpec, semantic_map: SemanticMap | None = None) -> None:
        self.spec = spec
        self.map = semantic_map or SemanticMap.lab()
        self.sim = Simulation(self.map, spec.sim_config())
        self.sim.start_pattern(spec.pattern)
        rng = np.random.default_rng(spec.seed + 7919)
        self._radio_rx = _Channel(Link.CRTP, Direction.RX, spec.radio_latency_s, rng)
        self._radio_tx = _Channel(Link.CRTP, Direction.TX, (0.0, 0.0002), rng)
        self._setup_rx = _Channel(Link.CRTP, Direction.RX, spec.radio_latency_s, rng)
        self._setup_tx = _Channel(Link.CRTP, Direction.TX, (0.0, 0.0002), rng)
        self._wifi = _Channel(Link.CPX, Direction.RX, spec.wifi_latency_s, rng)
        self._fragmenter = Fragmenter()
        self._heap: list[tuple[int, int, RawPacket]] = []
        self._seq = itertools.count()
        self.expected: Counter[str] = Counter()
        self.packets: Counter[str] = Counter()
        self._last_timestamp_forward: int | None = None
        self._last_time_sync_t = -math.inf
        self._blocks: list[tuple[int, log.BlockLayout, int]] = []  # (id, layout, period)
        self._next_due: dict[int, int] = {}
        self._log_start_t = 0.0
        self._next_echo_t = 0.0

    # packet emission ----------------------------------------------------------------------
    def _push(self, t_host_ns: int, link: Link, direction: Direction, data: bytes) -> None:
        pkt = RawPacket(t_host_ns, link, direction, data)
        heapq.heappush(self._heap, (t_host_ns, next(self._seq), pkt))
        self.packets[f"{link}/{direction}"] += 1

    def _crtp_rx(
        self, t_s: float, message: CrtpMessage | CrtpPacket, channel: _Channel | None = None
    ) -> None:
        pkt = message if isinstance(message, CrtpPacket) else message.to_packet(HOST_LINK_BITS)
        t = (channel or self._radio_rx).arrival_ns(t_s, self.spec.radio_packet_gap_s)
        self._push(t, Link.CRTP, Direction.RX, pkt.encode())

    def _exchange(
        self, t_s: float, request: CrtpMessage, reply: CrtpMessage, setup: bool = False
    ) -> float:
        """A request (tx) and its reply (rx) one radio round trip later; returns the time
        the next request can go. The connect exchange is planned ahead on channels of its
        own, so that it does not hold up the frames streaming meanwhile."""
        tx = self._setup_tx if setup else self._radio_tx
        self._push(tx.arrival_ns(t_s, 0.0), Link.CRTP, Direction.TX, _crtp_bytes(request))
        rtt = 2 * self.spec.radio_latency_s[1]
        self._crtp_rx(t_s + rtt, reply, self._setup_rx if setup else None)
        return t_s + rtt + 0.0002

    def _app_frame(self, t_s: float, frame: bytes) -> None:
        for fragment in self._fragmenter.fragment(frame):
            self._crtp_rx(t_s, CrtpPacket(Port.PLATFORM, PlatformChannel.APPCHANNEL, fragment))

    def _cpx_message(self, t_s: float, message: streamer.StreamerMessage) -> None:
        stream = b"".join(cpx.encode_tcp(p) for p in streamer.encode_message(message))
        size = self.spec.cpx_read_size
        for k in range(0, len(stream), size):
            chunk = stream[k : k + size]
            t = self._wifi.arrival_ns(t_s, len(chunk) / self.spec.wifi_bytes_per_s)
            self._push(t, Link.CPX, Direction.RX, chunk)

    # the connect exchange -----------------------------------------------------------------
    def _connect(self) -> None:
        self._push(T0_HOST_NS, Link.CPX, Direction.RX, b"")  # the WiFi link connects
        self.expected["StreamRestart"] += 1
        t = 0.0005
        t = self._exchange(t, platform.LinkSourceRequest(), platform.LinkSourceReply(), setup=True)
        t = self._exchange(
            t, platform.VersionRequest(), platform.ProtocolVersionReply(), setup=True
        )
        self.expected["ProtocolVersionReply"] += 1
        t = self._exchange(t, log.LogReset(), log.LogControlReply(log.LogCmd.RESET, 0), setup=True)
        info = log.LogTocInfo(len(LOG_VARIABLES), LOG_TOC_CRC)
        t = self._exchange(t, log.LogTocInfoRequest(), info, setup=True)
        ids: dict[str, tuple[int, int]] = {}
        for index, var in enumerate(LOG_VARIABLES):
            item = log.LogTocItem(index, var.type_id, var.group, var.name)
            t = self._exchange(t, log.LogTocItemRequest(index), item, setup=True)
            ids[var.full_name] = (index, var.type_id)
        for block_id, spec in enumerate(self.spec.log_blocks, start=1):
            entries = tuple(
                log.LogBlockEntry(ids[name][0], ids[name][1], ids[name][1])
                for name in spec.variables
            )
            create = log.LogCreateBlock(block_id, entries)
            ok = log.LogControlReply(log.LogCmd.CREATE_BLOCK_V2, block_id)
            t = self._exchange(t, create, ok, setup=True)
            layout = log.BlockLayout(tuple((name, ids[name][1]) for name in spec.variables))
            self._blocks.append((block_id, layout, spec.period_ms))
        for block_id, _, period_ms in self._blocks:
            start = log.LogStartBlock.from_period_ms(block_id, period_ms)
            t = self._exchange(
                t, start, log.LogControlReply(log.LogCmd.START_BLOCK, block_id), setup=True
            )
        self._log_start_t = t
        tick = self.sim.stm32_tick_ms(t)
        self._next_due = {block_id: tick for block_id, _, _ in self._blocks}

    # the simulation's events ----------------------------------------------------------------
    def _route(self, event: object) -> None:
        if isinstance(event, TofEvent):
            frame = TofMeasurementFrame(
                event.tick_ms & 0xFFFFFFFF,
                Odometry(*(float(v) for v in event.estimate)),
                tuple(int(r) for r in event.ranges_mm),
            )
            self._app_frame(event.t, frame.encode())
            self.expected["TofMeasurementFrame"] += 1
            if event.results is not None:
                self._app_frame(event.t, results_frame(event.results).encode())
                self.expected["ResultsFrame"] += 1
        elif isinstance(event, TimestampEvent):
            last = self._last_timestamp_forward
            if last is None or event.tick_ms - last >= TIMESTAMP_FORWARD_MIN_MS:
                self._last_timestamp_forward = event.tick_ms
                self._app_frame(event.t, TimestampFrame(event.tick_ms & 0xFFFFFFFF).encode())
                self.expected["TimestampFrame"] += 1
            if event.t - self._last_time_sync_t >= self.spec.time_sync_period_s:
                self._last_time_sync_t = event.t
                sync = streamer.TimeSyncBuffer(event.tick_ms & 0xFFFFFFFF, event.t_gap9_us)
                self._cpx_message(event.t, sync)
                self.expected["TimeSyncBuffer"] += 1
        elif isinstance(event, CameraEvent):
            if not event.pixels:
                return
            image = streamer.ImageBuffer(
                width=event.width,
                height=event.height,
                bpp=event.bpp,
                format=streamer.ImageFormat(event.image_format),
                frame_id=event.frame_id & 0xFFFFFFFF,
                t_gap9_us=event.t_gap9_us,
                sync_tick_ms=event.sync_tick_ms & 0xFFFFFFFF,
                sync_t_gap9_us=event.sync_t_gap9_us,
                pixels=event.pixels,
            )
            self._cpx_message(event.t, image)
            self.expected["ImageBuffer"] += 1
        elif isinstance(event, ResultsEvent):
            self._cpx_message(
                event.t, streamer.ResultsBuffer(results_frame(event), event.t_gap9_us)
            )
            self.expected["ResultsBuffer"] += 1

    def _service(self, t: float) -> None:
        """Due log blocks (stamped with their due tick, values of now) and the echo ping."""
        if t >= self._log_start_t:
            tick = self.sim.stm32_tick_ms()
            values: dict[str, float] | None = None
            for block_id, layout, period_ms in self._blocks:
                while tick >= self._next_due[block_id]:
                    if values is None:
                        values = self._log_values()
                    stamp = self._next_due[block_id] & 0xFFFFFF
                    data = layout.encode(block_id, stamp, [values[n] for n in layout.names])
                    self._crtp_rx(t, CrtpPacket(Port.LOGGING, log.LogChannel.DATA, data))
                    self.expected["LogData"] += 1
                    self._next_due[block_id] += period_ms
        if t >= self._next_echo_t:
            # cflib's latency ping: u8 header and the host's time as a double
            ping = platform.LinkEcho(b"\x00" + np.float64(T0_EPOCH_NS / 1e9 + t).tobytes())
            self._exchange(t, ping, ping)
            self._next_echo_t += self.spec.echo_period_s

    def _log_values(self) -> dict[str, float]:
        est = self.sim.state_estimate()
        values: dict[str, float] = {
            f"stateEstimate.{n}": float(getattr(est, n))
            for n in ("x", "y", "z", "roll", "pitch", "yaw", "vx", "vy", "vz")
        }
        info = int(self.sim.supervisor_info)
        values.update(
            {
                "pm.vbat": float(self.sim.vbat),
                "radio.rssi": 40,
                "radio.isConnected": 1,
                "supervisor.info": info,
                "sys.isFlying": int(bool(info & 1 << 4)),
            }
        )
        return values

    # the stream -------------------------------------------------------------------------------
    def __iter__(self) -> Iterator[RawPacket]:
        spec = self.spec
        self._connect()
        steps = round(spec.duration_s / spec.step_s)
        for k in range(1, steps + 1):
            t = k * spec.step_s
            for event in self.sim.advance_to(t):
                self._route(event)
            self._service(t)
            # Anything made later arrives after t (latencies are positive): what arrived by
            # t is final and can go out in order.
            horizon = T0_HOST_NS + round(t * 1e9)
            while self._heap and self._heap[0][0] <= horizon:
                yield heapq.heappop(self._heap)[2]
        while self._heap:
            yield heapq.heappop(self._heap)[2]


def generate(spec: RecordingSpec) -> tuple[TourGenerator, Iterator[RawPacket]]:
    """The generator and its packet stream (in memory; nothing written)."""
    gen = TourGenerator(spec)
    return gen, iter(gen)


def write_recording(
    path: str | Path, spec: RecordingSpec, *, decoded: bool = False
) -> GenerationResult:
    """Writes the recording of ``spec`` to ``path``. ``decoded=False``: raw channels only
    (all replay needs); ``True``: also the Foxglove channels, made by running the real
    :class:`SessionDecoder` and :class:`RecordingSink` over the packets, as a live session
    would have written them."""
    path = Path(path)
    wall0 = time.perf_counter()
    gen = TourGenerator(spec)
    recorder = McapRecorder(
        path,
        anchor=ClockAnchor(T0_HOST_NS, T0_EPOCH_NS),
        background_flush=False,
        metadata={
            "links": {"radio": "udp://synthetic", "wifi": "synthetic", "serial": ""},
            "map": {"name": gen.map.name, "sha256": gen.map.sha256},
            "synthetic": {k: str(v) for k, v in spec.__dict__.items()},
        },
    )
    first = last = None
    try:
        if decoded:
            recorder.write_map(gen.map)
            loop = CoreLoop([RecordingSink(recorder)], SessionDecoder())
            feed = loop.process
        else:
            feed = recorder.write_raw
        for pkt in gen:
            if first is None:
                first = pkt.t_host_ns
            last = pkt.t_host_ns
            feed(pkt)
    finally:
        recorder.close()
    result = GenerationResult(path, gen.packets, gen.expected)
    result.duration_s = 0.0 if first is None else (last - first) / 1e9
    result.wall_s = time.perf_counter() - wall0
    result.file_bytes = path.stat().st_size
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("-o", "--output", type=Path, required=True)
    p.add_argument("--duration", type=float, default=600.0, help="seconds (default 600)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--decoded", action="store_true", help="also write the Foxglove channels")
    p.add_argument(
        "--gap9-particles", type=int, default=0, help="run the mock GAP9's MCL (default off)"
    )
    args = p.parse_args(argv)
    spec = RecordingSpec(
        duration_s=args.duration, seed=args.seed, gap9_particles=args.gap9_particles
    )
    res = write_recording(args.output, spec, decoded=args.decoded)
    print(
        f"wrote {res.path}: {res.file_bytes / 1e6:.2f} MB, {res.duration_s:.1f} s, "
        f"{sum(res.packets.values())} packets {dict(res.packets)} in {res.wall_s:.1f} s"
    )
    print("expected messages: " + ", ".join(f"{k} {v}" for k, v in sorted(res.expected.items())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
