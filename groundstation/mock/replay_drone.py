"""ReplayDrone: the mock drone's second mode (DESIGN 8), re-emitting a recording's packets.

``groundstation replay FILE --through-mock`` serves a recording over the same real sockets the
simulated drone uses, so the ground station's real ``RadioLink`` (cflib over UDP) and
``WifiLink`` (CPX over TCP) run and are what the replay tests:

- a :class:`~groundstation.mock.crtp_server.CrtpServer` answers cflib's connect exchange live
  (link control, platform, the log TOC, the param TOC, block create/start) exactly like the
  simulated drone; when the recording holds a complete log TOC that differs from the mock's
  (a real drone's), that TOC is served instead, so variable ids and types match the data;
- then the recording's *downlink data* is re-emitted at the recorded pace (``rate``) or as
  fast as the client takes it (``rate=None``): log data (port 5 channel 2), app-channel
  fragments (port 13 channel 2) and console text (port 0). A log packet's block id is remapped
  to the block with the same variables that the new client created (cflib numbers blocks
  itself). Answers to requests (TOC items, params, versions, echo) are not replayed: they
  belong to the recorded session's exchange and the new client gets its own;
- a :class:`~groundstation.mock.cpx_server.CpxServer` re-emits the recorded CPX TCP byte
  stream unchanged (``/raw/cpx/rx``), waiting when its queue is full rather than dropping;
  a recorded reconnect (an empty rx message after the first) is replayed as a reconnect;
- a recorded serial console (``/raw/serial/rx``) is written to a TCP socket that the
  Session's ``SerialLink`` opens as the pyserial URL ``socket://HOST:PORT``.

What comes out on the ground is then the recorded decoded stream except for host time: the
packets are received anew, so ``t_host_ns`` and everything the clock model derives from it
(``t_device_host_ns``) differ, and the links interleave differently. :class:`ReplayDigest`
fingerprints exactly what is preserved: per link, every decoded message in order with its
host stamps left out (device stamps, ticks and payloads kept), without the status messages
and the connect exchange's version replies, which the replay drone answers live.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from groundstation.decoding import SessionDecoder
from groundstation.digest import DigestSink
from groundstation.links.radio import DEFAULT_LOG_BLOCKS, LogBlockSpec
from groundstation.messages import Decoded
from groundstation.mock.cpx_server import CpxServer
from groundstation.mock.crtp_server import LOG_VARIABLES, CrtpServer, LogVariable
from groundstation.mock.sim import commands as cmd
from groundstation.packets import Direction, Link, RawPacket
from groundstation.recording.reader import iter_raw_packets
from protocol import log as plog
from protocol.crtp import LogChannel, PlatformChannel, Port
from protocol.errors import DecodeError

log = logging.getLogger(__name__)

# CRTP downlink the replay re-emits besides the console (port 0, every channel)
_REPLAYED = {(Port.LOGGING, LogChannel.DATA), (Port.PLATFORM, PlatformChannel.APPCHANNEL)}
FLOW_WINDOW = 128  # CRTP packets in flight to the client at most (UDP has no backpressure)
FLOW_WAIT_S = 0.2  # then assume the missing ones were lost and go on
PROGRESS_PERIOD_S = 0.25
LOG_REPLY_DELAY_S = 0.01  # see ReplayCrtpServer._log_reply


def _port_channel(header: int) -> tuple[int, int]:
    return header >> 4, header & 0x03


def _is_replayed(data: bytes) -> bool:
    if not data:
        return False
    port, channel = _port_channel(data[0])
    return port == Port.CONSOLE or (port, channel) in _REPLAYED


# --- what a recording holds ---------------------------------------------------------------


@dataclass(frozen=True)
class RecordedBlock:
    """A log block the recorded session created: recorded id, variables, period."""

    block_id: int
    variables: tuple[tuple[str, int], ...]  # (group.name, fetch type id)
    period_ms: int

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.variables)


@dataclass
class RecordingScan:
    """What the replay needs to know before the client connects."""

    blocks: list[RecordedBlock] = field(default_factory=list)  # in creation order
    toc: tuple[LogVariable, ...] | None = None  # the recorded log TOC, when complete
    toc_crc: int | None = None
    crtp_downlink: int = 0  # packets the replay will send
    cpx_rx_chunks: int = 0
    cpx_rx_bytes: int = 0
    cpx_connections: int = 0
    serial_rx_bytes: int = 0
    t_first_ns: int | None = None
    t_last_ns: int | None = None

    @property
    def duration_s(self) -> float:
        if self.t_first_ns is None or self.t_last_ns is None:
            return 0.0
        return (self.t_last_ns - self.t_first_ns) / 1e9

    def log_blocks(self) -> tuple[LogBlockSpec, ...]:
        """The blocks the replaying client should create: the recorded ones (named like the
        default blocks when they are those), or the defaults when none was recorded."""
        if not self.blocks:
            return DEFAULT_LOG_BLOCKS
        known = {spec.variables: spec.name for spec in DEFAULT_LOG_BLOCKS}
        specs: list[LogBlockSpec] = []
        seen: set[tuple[str, ...]] = set()
        for block in self.blocks:
            if block.names in seen:
                continue  # created again after a reconnect
            seen.add(block.names)
            name = known.get(block.names, f"block{block.block_id}")
            specs.append(LogBlockSpec(name, max(block.period_ms, 10), block.names))
        return tuple(specs)


class _LogTracker:
    """Follows the recorded log service (TOC replies, block requests and their replies) with
    the session decoder's own logic, so a log packet's layout is known where it occurs."""

    def __init__(self) -> None:
        self.decoder = SessionDecoder()
        self.toc_info: plog.LogTocInfo | None = None
        self.toc: dict[int, LogVariable] = {}
        self.periods: dict[int, int] = {}
        self.created: list[int] = []

    def feed(self, pkt: RawPacket) -> None:
        data = pkt.data
        if pkt.link != Link.CRTP or len(data) < 2:
            return
        port, channel = _port_channel(data[0])
        if port != Port.LOGGING or channel == LogChannel.DATA:
            return
        if pkt.direction == Direction.RX and channel == LogChannel.TOC:
            try:
                reply = plog.decode_toc_reply(data[1:])
            except DecodeError:
                reply = None
            if isinstance(reply, plog.LogTocInfo):
                self.toc_info = reply
            elif isinstance(reply, plog.LogTocItem):
                self.toc[reply.index] = LogVariable(reply.group, reply.name, reply.type_id)
        elif pkt.direction == Direction.TX and channel == LogChannel.CONTROL:
            try:
                req = plog.decode_control_request(data[1:])
            except DecodeError:
                req = None
            if isinstance(req, plog.LogStartBlock | plog.LogStartBlockV2):
                self.periods[req.block_id] = req.period_ms
            elif isinstance(req, plog.LogCreateBlock):
                self.created.append(req.block_id)
        self.decoder.decode(pkt)

    def layout(self, block_id: int) -> plog.BlockLayout | None:
        return self.decoder.layouts.get(block_id)


def scan_recording(path: str | Path) -> RecordingScan:
    """One pass over the raw channels: recorded log blocks, log TOC, what will be sent."""
    tracker = _LogTracker()
    scan = RecordingScan()
    blocks: dict[tuple[tuple[str, int], ...], RecordedBlock] = {}
    for pkt in iter_raw_packets(path, log_time_order=False):
        if pkt.direction != Direction.RX:
            tracker.feed(pkt)
            continue
        if scan.t_first_ns is None:
            scan.t_first_ns = pkt.t_host_ns
        scan.t_last_ns = pkt.t_host_ns
        if pkt.link == Link.CPX:
            if pkt.data:
                scan.cpx_rx_chunks += 1
                scan.cpx_rx_bytes += len(pkt.data)
            else:
                scan.cpx_connections += 1
            continue
        if pkt.link == Link.SERIAL:
            scan.serial_rx_bytes += len(pkt.data)
            continue
        if pkt.link != Link.CRTP:
            continue
        tracker.feed(pkt)
        if _is_replayed(pkt.data):
            scan.crtp_downlink += 1
            port, channel = _port_channel(pkt.data[0])
            if port == Port.LOGGING and len(pkt.data) > 1:
                bid = pkt.data[1]
                layout = tracker.layout(bid)
                if layout is not None and layout.variables not in blocks:
                    blocks[layout.variables] = RecordedBlock(
                        bid, layout.variables, tracker.periods.get(bid, 0)
                    )
    scan.blocks = sorted(blocks.values(), key=lambda b: b.block_id)
    info = tracker.toc_info
    if info is not None and len(tracker.toc) == info.count:
        scan.toc = tuple(tracker.toc[i] for i in range(info.count))
        scan.toc_crc = info.crc
    return scan


# --- the CRTP face ----------------------------------------------------------------------


class ReplayVehicle:
    """The CrtpVehicle behind the replay: nothing flies; commands are counted, not obeyed."""

    def __init__(self) -> None:
        self.tick_ms = 0
        self.commands: Counter[str] = Counter()
        self.injected_frames = 0

    def stm32_tick_ms(self) -> int:
        return self.tick_ms

    def log_values(self) -> Mapping[str, float]:
        return {}

    def apply(self, command: cmd.Command) -> int:
        self.commands[type(command).__name__] += 1
        return 0

    def supervisor_bitfield(self) -> int:
        return 0

    def arm_state(self) -> tuple[bool, bool]:
        return (False, False)

    def recover_state(self) -> tuple[bool, bool]:
        return (False, False)

    def param_written(self, name: str, value: float) -> None:
        pass

    def inject_frame(self, frame: bytes) -> None:
        self.injected_frames += 1


class ReplayCrtpServer(CrtpServer):
    """The mock's CRTP server, optionally serving a recorded log TOC. It never fires log
    blocks itself (nobody calls :meth:`service`): the recording's log data is what goes down."""

    def __init__(
        self,
        vehicle: ReplayVehicle,
        *,
        toc: tuple[LogVariable, ...] | None = None,
        toc_crc: int | None = None,
        **kw: object,
    ) -> None:
        if toc is not None:
            kw["log_variables"] = toc
            kw["log_toc_crc"] = toc_crc or 1
        super().__init__(vehicle, **kw)  # type: ignore[arg-type]

    def _log_reply(self, command: int, block_id: int, result: int) -> None:
        # cflib reports a sent packet (RadioLink's tx capture) only after the link has sent
        # it, so an instant loopback reply to a block request can be captured before the
        # request, and the ground decoder then never learns the block's layout. A radio's
        # reply never comes that fast; keep the replay drone's as slow as a radio's.
        time.sleep(LOG_REPLY_DELAY_S)
        super()._log_reply(command, block_id, result)


# --- the serial face ------------------------------------------------------------------------


class SerialConsoleServer:
    """A console behind a TCP socket, what pyserial opens as ``socket://HOST:PORT``: the
    replay writes the recorded serial bytes to the one connected client."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self._requested = (host, port)
        self._listener: socket.socket | None = None
        self._client: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.connected = threading.Event()

    def start(self) -> SerialConsoleServer:
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(self._requested)
        listener.listen(1)
        listener.settimeout(0.1)
        self._listener = listener
        self._thread = threading.Thread(target=self._accept, name="replay-serial", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        for sock in (self._client, self._listener):
            if sock is not None:
                sock.close()

    @property
    def url(self) -> str:
        assert self._listener is not None, "server not started"
        host, port = self._listener.getsockname()[:2]
        return f"socket://{host}:{port}"

    def _accept(self) -> None:
        assert self._listener is not None
        while not self._stop.is_set():
            try:
                conn, _ = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.settimeout(2.0)
            old, self._client = self._client, conn
            if old is not None:
                old.close()
            self.connected.set()

    def send(self, data: bytes) -> bool:
        client = self._client
        if client is None:
            return False
        try:
            client.sendall(data)
        except OSError as exc:
            log.info("replay serial client gone: %s", exc)
            self._client = None
            self.connected.clear()
            return False
        return True


# --- the replay -----------------------------------------------------------------------------


class ReplayConsumer(Protocol):
    """How far the ground has got: the replay's flow control at full speed, and its drain."""

    def crtp_received(self) -> int:
        """CRTP packets the ground has taken so far (any counter that only grows)."""
        ...

    def cpx_bytes_received(self) -> int: ...

    def serial_bytes_received(self) -> int: ...


@dataclass
class ReplayStats:
    crtp_sent: int = 0
    cpx_chunks_sent: int = 0
    cpx_bytes_sent: int = 0
    log_unmapped: int = 0  # log packets of a block the client did not create: not sent
    cpx_lost: int = 0  # chunks re-emitted while no CPX client was connected
    cpx_restarts: int = 0  # recorded TCP reconnects replayed as reconnects
    serial_bytes_sent: int = 0
    serial_lost: int = 0  # serial reads re-emitted with no client
    flow_timeouts: int = 0
    crtp_base: int = 0  # the consumer's CRTP count the replay started from
    cpx_base: int = 0  # and its CPX byte count
    serial_base: int = 0  # and its serial byte count
    duration_s: float = 0.0  # recording time covered
    wall_s: float = 0.0

    @property
    def speed(self) -> float:
        return self.duration_s / self.wall_s if self.wall_s > 0 else float("inf")


ProgressFn = Callable[[float, ReplayStats], None]


class ReplayDrone:
    """Serves ``path`` over UDP (CRTP) and, when it holds a CPX stream, TCP. Start it, point a
    Session at :attr:`crtp_uri` and :attr:`cpx_address`, :meth:`wait_for_client`, then
    :meth:`replay`."""

    def __init__(
        self,
        path: str | Path,
        *,
        host: str = "127.0.0.1",
        udp_port: int = 0,
        cpx_port: int | None = 0,
        serial_port: int | None = 0,
        scan: RecordingScan | None = None,
    ) -> None:
        self.path = Path(path)
        self.scan = scan if scan is not None else scan_recording(self.path)
        toc = self.scan.toc
        if toc is not None and toc == LOG_VARIABLES:
            toc = None  # the mock's own: serve it with the mock's CRC
        self.vehicle = ReplayVehicle()
        self.crtp = ReplayCrtpServer(
            self.vehicle, toc=toc, toc_crc=self.scan.toc_crc, host=host, port=udp_port
        )
        has_cpx = cpx_port is not None and (self.scan.cpx_rx_chunks or self.scan.cpx_connections)
        self.cpx: CpxServer | None = CpxServer(host=host, port=cpx_port) if has_cpx else None
        has_serial = serial_port is not None and self.scan.serial_rx_bytes > 0
        self.serial = SerialConsoleServer(host, serial_port or 0) if has_serial else None
        self._block_map: dict[tuple[str, ...], int] = {}
        self._block_map_source: dict[int, tuple[str, ...]] | None = None

    # lifecycle ---------------------------------------------------------------------------
    def start(self) -> ReplayDrone:
        self.crtp.start()
        try:
            if self.cpx is not None:
                self.cpx.start()
            if self.serial is not None:
                self.serial.start()
        except OSError:
            self.stop()
            raise
        return self

    def stop(self) -> None:
        self.crtp.stop()
        if self.cpx is not None:
            self.cpx.stop()
        if self.serial is not None:
            self.serial.stop()

    def __enter__(self) -> ReplayDrone:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def crtp_uri(self) -> str:
        return self.crtp.uri

    @property
    def cpx_address(self) -> tuple[str, int] | None:
        return None if self.cpx is None else self.cpx.address

    @property
    def serial_url(self) -> str | None:
        """A pyserial URL of the recorded console, when the recording has one."""
        return None if self.serial is None else self.serial.url

    # readiness ---------------------------------------------------------------------------
    def missing_blocks(self) -> list[tuple[str, ...]]:
        """Recorded blocks the client has not created (yet)."""
        have = set(self.crtp.log_blocks.values())
        return [b.names for b in self.scan.blocks if b.names not in have]

    def wait_for_client(self, timeout: float, stop: threading.Event | None = None) -> bool:
        """True once the client created every recorded log block and, if the recording has
        a CPX stream or a serial console, their clients are connected."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if stop is not None and stop.is_set():
                return False
            cpx_ok = self.cpx is None or self.cpx.client_connected
            serial_ok = self.serial is None or self.serial.connected.is_set()
            others_ok = cpx_ok and serial_ok
            if self.crtp.client is not None and others_ok and not self.missing_blocks():
                return True
            time.sleep(0.02)
        return False

    def _client_block(self, names: tuple[str, ...]) -> int | None:
        blocks = self.crtp.log_blocks
        if blocks != self._block_map_source:  # the client (re)created its blocks
            self._block_map_source = blocks
            self._block_map = {}
            for bid, vars_ in sorted(blocks.items()):
                self._block_map.setdefault(vars_, bid)
        return self._block_map.get(names)

    # the replay ----------------------------------------------------------------------------
    def replay(
        self,
        *,
        rate: float | None = 1.0,
        start: float | None = None,
        end: float | None = None,
        consumer: ReplayConsumer | None = None,
        stop: threading.Event | None = None,
        progress: ProgressFn | None = None,
    ) -> ReplayStats:
        """Re-emit the downlink of ``[start, end)`` (seconds from the file's first message).

        ``rate``: speed factor, None as fast as the client takes it. With a ``consumer``
        at most :data:`FLOW_WINDOW` CRTP packets are in flight (UDP would drop the rest).
        """
        stats = ReplayStats()
        tracker = _LogTracker()
        if start:
            for pkt in iter_raw_packets(self.path, None, start, log_time_order=False):
                tracker.feed(pkt)
        base = consumer.crtp_received() if consumer is not None else 0
        cpx_base = consumer.cpx_bytes_received() if consumer is not None else 0
        serial_base = consumer.serial_bytes_received() if consumer is not None else 0
        t_first: int | None = None
        t_last = 0
        wall0 = time.monotonic()
        last_progress = 0.0
        for pkt in iter_raw_packets(self.path, start, end, log_time_order=False):
            if stop is not None and stop.is_set():
                break
            tracker.feed(pkt)
            if pkt.direction != Direction.RX:
                continue
            out: tuple[int, int, bytes] | None = None
            if pkt.link == Link.CRTP and _is_replayed(pkt.data):
                out = self._crtp_out(pkt.data, tracker, stats)
                if out is None:
                    continue
            elif pkt.link in (Link.CPX, Link.SERIAL) and pkt.data:
                pass
            elif pkt.link == Link.CPX:
                # A new TCP connection in the recording. The first is the client's own;
                # a later one (the live link reconnected) is replayed as a reconnect.
                if stats.cpx_chunks_sent:
                    self._cpx_restart(consumer, cpx_base, stats, stop)
                continue
            else:
                continue  # answers to requests, nulls
            if t_first is None:
                t_first = pkt.t_host_ns
                wall0 = time.monotonic()
            t_last = pkt.t_host_ns
            rel = (pkt.t_host_ns - t_first) / 1e9
            if rate is not None:
                delay = wall0 + rel / rate - time.monotonic()
                if delay > 0:
                    if stop is not None:
                        if stop.wait(delay):
                            break
                    else:
                        time.sleep(delay)
            if out is not None:
                if consumer is not None:
                    base = self._flow(consumer, base, stats)
                self.crtp.send(out[0], out[1], out[2])
                stats.crtp_sent += 1
            elif pkt.link == Link.CPX:
                self._cpx_out(pkt.data, stats, stop)
            elif self.serial is not None:
                if self.serial.send(pkt.data):
                    stats.serial_bytes_sent += len(pkt.data)
                else:
                    stats.serial_lost += 1
            if progress is not None:
                now = time.monotonic()
                if now - last_progress >= PROGRESS_PERIOD_S:
                    last_progress = now
                    stats.duration_s, stats.wall_s = rel, now - wall0
                    progress(rel, stats)
        stats.duration_s = 0.0 if t_first is None else (t_last - t_first) / 1e9
        stats.wall_s = time.monotonic() - wall0
        stats.crtp_base = base
        stats.cpx_base = cpx_base
        stats.serial_base = serial_base
        return stats

    def _crtp_out(
        self, data: bytes, tracker: _LogTracker, stats: ReplayStats
    ) -> tuple[int, int, bytes] | None:
        port, channel = _port_channel(data[0])
        payload = data[1:]
        if port == Port.LOGGING and payload:
            layout = tracker.layout(payload[0])
            if layout is not None:
                bid = self._client_block(layout.names)
                if bid is None:
                    stats.log_unmapped += 1
                    return None
                payload = bytes([bid]) + payload[1:]
            if len(payload) >= 4:
                self.vehicle.tick_ms = int.from_bytes(payload[1:4], "little")
        return port, channel, payload

    def _flow(self, consumer: ReplayConsumer, base: int, stats: ReplayStats) -> int:
        """Waits until fewer than FLOW_WINDOW packets are in flight; returns the new base."""
        in_flight = stats.crtp_sent - (consumer.crtp_received() - base)
        if in_flight < FLOW_WINDOW:
            return base
        deadline = time.monotonic() + FLOW_WAIT_S
        while time.monotonic() < deadline:
            time.sleep(0.0005)
            if stats.crtp_sent - (consumer.crtp_received() - base) < FLOW_WINDOW // 2:
                return base
        # Lost on the way (faults, a full socket buffer): stop waiting for those.
        stats.flow_timeouts += 1
        taken = consumer.crtp_received() - base
        return base - (stats.crtp_sent - taken - FLOW_WINDOW // 2)

    def _cpx_out(self, data: bytes, stats: ReplayStats, stop: threading.Event | None) -> None:
        cpx = self.cpx
        if cpx is None:
            return
        while not cpx.send_bytes(data):
            if not cpx.client_connected:
                stats.cpx_lost += 1
                return
            # queue full: the client reads slower than we replay; TCP-like backpressure
            if stop is not None and stop.wait(0.001):
                return
            time.sleep(0.0005)
        stats.cpx_chunks_sent += 1
        stats.cpx_bytes_sent += len(data)

    def _cpx_restart(
        self,
        consumer: ReplayConsumer | None,
        cpx_base: int,
        stats: ReplayStats,
        stop: threading.Event | None,
    ) -> None:
        """Closes the CPX client's connection once it has everything sent so far (so the
        partial frame it drops at the reconnect is the recorded one) and waits for it to
        come back."""
        cpx = self.cpx
        if cpx is None or not cpx.client_connected:
            return
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not (stop is not None and stop.is_set()):
            got = consumer.cpx_bytes_received() - cpx_base if consumer is not None else None
            if cpx.queued_bytes == 0 and (got is None or got >= stats.cpx_bytes_sent):
                break
            time.sleep(0.002)
        if consumer is None:
            time.sleep(0.1)  # no way to know what the client has read: give it a moment
        # the server closes a client while a drop window is open (and refuses accepts)
        cpx.faults.drop_for(0.05, cpx.elapsed())
        for want in (False, True):
            deadline = time.monotonic() + 10.0
            while cpx.client_connected != want and time.monotonic() < deadline:
                if stop is not None and stop.is_set():
                    return
                time.sleep(0.005)
        stats.cpx_restarts += 1

    def drain(self, consumer: ReplayConsumer, stats: ReplayStats, timeout: float = 5.0) -> bool:
        """Waits until the client has received what was sent (or ``timeout``)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            # Only the replay writes to the CPX client: its byte count is ours.
            got = consumer.cpx_bytes_received() - stats.cpx_base
            cpx_done = self.cpx is None or (
                self.cpx.queued_bytes == 0 and got >= stats.cpx_bytes_sent
            )
            crtp_done = consumer.crtp_received() - stats.crtp_base >= stats.crtp_sent
            serial_got = consumer.serial_bytes_received() - stats.serial_base
            serial_done = serial_got >= stats.serial_bytes_sent
            if cpx_done and crtp_done and serial_done:
                return True
            time.sleep(0.01)
        return False


# --- the digest of what replay through the mock preserves ---------------------------------

_LIVE_ANSWERED = frozenset({"ProtocolVersionReply", "FirmwareVersionReply", "DeviceTypeReply"})


class ReplayDigest:
    """A sink: per link, a DigestSink over the decoded messages with host times removed.

    Covered: every decoded message of each link in that link's order, its payload, its
    device stamp (``tick_ms``) and ``via``. Not covered: ``t_host_ns`` and
    ``t_device_host_ns`` (host receive times and what the clock model derives from them),
    the order *between* links (two sockets), ``Status`` and the platform version replies
    (the replay drone answers the connect exchange live). Live, plain replay and replay
    through the mock give the same :attr:`hexdigest`.
    """

    def __init__(self, excluded: frozenset[str] = frozenset({"Status"}) | _LIVE_ANSWERED) -> None:
        self.excluded = excluded
        self.links: dict[str, DigestSink] = {}

    def on_raw(self, pkt: RawPacket) -> None:
        pass

    def on_message(self, msg: Decoded) -> None:
        name = type(msg.payload).__name__
        if name in self.excluded:
            return
        link = str(msg.link)
        sink = self.links.get(link)
        if sink is None:
            sink = self.links[link] = DigestSink(excluded=self.excluded)
        sink.on_message(dataclasses.replace(msg, t_host_ns=0, t_device_host_ns=None))

    def close(self) -> None:
        pass

    @property
    def counts(self) -> Counter[str]:
        total: Counter[str] = Counter()
        for sink in self.links.values():
            total.update(sink.counts)
        return total

    @property
    def per_link(self) -> dict[str, str]:
        return {link: sink.hexdigest for link, sink in sorted(self.links.items())}

    @property
    def hexdigest(self) -> str:
        h = hashlib.sha256()
        for link, digest in self.per_link.items():
            h.update(f"{link}={digest};".encode())
        return h.hexdigest()


__all__ = [
    "RecordedBlock",
    "RecordingScan",
    "ReplayConsumer",
    "ReplayCrtpServer",
    "ReplayDigest",
    "ReplayDrone",
    "ReplayStats",
    "ReplayVehicle",
    "SerialConsoleServer",
    "scan_recording",
]
