"""CRTP through cflib: ``radio://``, ``usb://``, and ``udp://`` for the mock drone.

cflib owns the transport; this link taps cflib's ``packet_received`` and ``packet_sent``
hooks so that every CRTP packet in both directions is captured raw (header byte + payload)
in the order cflib saw it. The TOC replies and the log-block create packets are therefore
in the raw stream too, which is what lets the core loop decode log data from the recording
alone, and replay it exactly.

On connect it creates the telemetry log blocks of DESIGN 2.2. The firmware silently
deletes every log block when its radio has been silent for a second, and a reconnect gives
a fresh firmware session anyway, so after any loss the link reconnects with backoff and
creates the blocks again.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

import cflib.crtp
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.log import LogConfig
from cflib.crtp.crtpstack import CRTPPacket

from groundstation.links.base import Backoff, LinkStats, PacketSink, StampingPusher
from groundstation.packets import Link

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LogBlockSpec:
    name: str
    period_ms: int
    variables: tuple[str, ...]


# DESIGN 2.2: the stock services the bridge runs beside the app channel.
DEFAULT_LOG_BLOCKS: tuple[LogBlockSpec, ...] = (
    LogBlockSpec(
        "state",
        50,
        tuple(f"stateEstimate.{v}" for v in ("x", "y", "z", "roll", "pitch", "yaw")),
    ),
    LogBlockSpec("status", 500, ("pm.vbat", "radio.rssi", "supervisor.info")),
)


@functools.cache
def _init_drivers() -> None:
    # cflib keeps its driver list module-wide; initialise it once per process.
    cflib.crtp.init_drivers()


class RadioLink:
    def __init__(
        self,
        uri: str,
        sink: PacketSink,
        *,
        log_blocks: Sequence[LogBlockSpec] = DEFAULT_LOG_BLOCKS,
        connect_timeout: float = 10.0,
        reconnect: bool = True,
        silence_timeout: float | None = 2.0,
    ) -> None:
        """``silence_timeout``: a connected link that receives nothing for this long is
        treated as lost and reconnected (cflib's udp:// driver never reports a loss, and the
        firmware drops its log blocks after 1 s without radio traffic, so they must be
        created again). The log blocks alone arrive every 50 ms; None turns it off."""
        if silence_timeout is not None and silence_timeout <= 0:
            raise ValueError("silence_timeout must be positive or None")
        self.uri = uri
        self.log_blocks = tuple(log_blocks)
        self.silence_timeout = silence_timeout
        self._last_rx = time.monotonic()
        self._last_connect_s: float | None = None
        self.connect_timeout = connect_timeout
        self.reconnect = reconnect
        self.stats = LinkStats("crtp")
        self._push = StampingPusher(sink, Link.CRTP, self.stats)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._cf: Crazyflie | None = None
        self._cf_lock = threading.Lock()
        self.connected_event = threading.Event()
        self.protocol_version: int | None = None
        self.firmware_version: str | None = None

    # public -----------------------------------------------------------------------------
    def start(self) -> None:
        _init_drivers()
        self._thread = threading.Thread(target=self._run, name=f"radio:{self.uri}", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread:
            self._thread.join(timeout)

    def wait_connected(self, timeout: float | None = None) -> bool:
        return self.connected_event.wait(timeout)

    def send(self, data: bytes) -> bool:
        """Sends one raw CRTP packet (header byte + ≤ 30 bytes). False if not connected."""
        if not 1 <= len(data) <= 31:
            raise ValueError(f"a CRTP packet is 1..31 bytes, got {len(data)}")
        with self._cf_lock:
            cf = self._cf
            if cf is None or not self.stats.connected:
                self.stats.send_dropped += 1
                return False
            pk = CRTPPacket(data[0], data[1:])
            cf.send_packet(pk)  # captured by the packet_sent hook
        return True

    @property
    def crazyflie(self) -> Crazyflie | None:
        """The live cflib object, for services that want cflib's own API (steering)."""
        return self._cf

    # internals --------------------------------------------------------------------------
    def _on_rx(self, pk: CRTPPacket) -> None:
        self._last_rx = time.monotonic()
        self._push.rx(bytes([pk.header]) + bytes(pk.data))

    def _on_tx(self, pk: CRTPPacket) -> None:
        self._push.tx(bytes([pk.header]) + bytes(pk.data))

    def _run(self) -> None:
        backoff = Backoff(0.2, 5.0)
        while not self._stop.is_set():
            ended = self._session()
            if self._stop.is_set() or not self.reconnect:
                break
            if ended == "ok":
                backoff.reset()
            self._stop.wait(backoff.next())

    def _session(self) -> str:
        cf = Crazyflie()
        connected = threading.Event()
        finished = threading.Event()
        reason: list[str] = []

        def on_connected(uri: str) -> None:
            connected.set()

        def on_failed(uri: str, msg: str) -> None:
            reason.append(f"connection failed: {msg}")
            finished.set()

        def on_lost(uri: str, msg: str) -> None:
            reason.append(f"connection lost: {msg}")
            finished.set()

        cf.packet_received.add_callback(self._on_rx)
        cf.packet_sent.add_callback(self._on_tx)
        cf.connected.add_callback(on_connected)
        cf.connection_failed.add_callback(on_failed)
        cf.connection_lost.add_callback(on_lost)
        cf.link_statistics.link_quality_updated.add_callback(self._stat("link_quality"))
        cf.link_statistics.latency_updated.add_callback(self._stat("latency_ms"))
        cf.link_statistics.uplink_rate_updated.add_callback(self._stat("uplink_rate"))
        cf.link_statistics.downlink_rate_updated.add_callback(self._stat("downlink_rate"))
        with self._cf_lock:
            self._cf = cf
        log.info("radio %s: connecting", self.uri)
        cf.open_link(self.uri)
        try:
            timeout = self._attempt_timeout()
            t_open = time.monotonic()
            if not self._wait_any(connected, finished, timeout):
                self.stats.last_error = f"no connection within {timeout:.1f} s"
                return "timeout"
            if finished.is_set():
                self.stats.last_error = reason[-1] if reason else "failed"
                log.warning("radio %s: %s", self.uri, self.stats.last_error)
                return "failed"
            self._last_connect_s = time.monotonic() - t_open
            self.stats.connected = True
            self.stats.connects += 1
            self.protocol_version = cf.platform.get_protocol_version()
            self._create_log_blocks(cf)
            self.connected_event.set()
            log.info("radio %s: connected (protocol %s)", self.uri, self.protocol_version)
            self._last_rx = time.monotonic()
            while not self._stop.is_set() and not finished.wait(0.1):
                quiet = time.monotonic() - self._last_rx
                if self.silence_timeout is not None and quiet > self.silence_timeout:
                    reason.append(f"nothing received for {quiet:.1f} s")
                    finished.set()
            if finished.is_set():
                self.stats.last_error = reason[-1] if reason else "lost"
                log.warning("radio %s: %s; reconnecting", self.uri, self.stats.last_error)
            return "ok"
        finally:
            self.connected_event.clear()
            if self.stats.connected:
                self.stats.disconnects += 1
            self.stats.connected = False
            with self._cf_lock:
                self._cf = None
            try:
                cf.close_link()
            except Exception as exc:  # noqa: BLE001 - cflib raises bare Exceptions on close
                log.debug("radio %s: close_link: %s", self.uri, exc)

    def _attempt_timeout(self) -> float:
        """The first connect gets ``connect_timeout``; a reconnect gets three times what the
        last successful connect took (at least 3 s), so an attempt made while the drone is
        still out of reach fails soon and the next one can catch it coming back."""
        if self._last_connect_s is None:
            return self.connect_timeout
        return min(self.connect_timeout, max(3.0, 3.0 * self._last_connect_s))

    def _wait_any(self, a: threading.Event, b: threading.Event, timeout: float) -> bool:
        steps = max(1, int(timeout / 0.05))
        for _ in range(steps):
            if a.is_set() or b.is_set() or self._stop.is_set():
                return a.is_set() or b.is_set()
            a.wait(0.05)
        return a.is_set() or b.is_set()

    def _stat(self, key: str):
        def update(value: float) -> None:
            self.stats.extra[key] = float(value)

        return update

    def _create_log_blocks(self, cf: Crazyflie) -> None:
        toc = cf.log.toc
        for spec in self.log_blocks:
            names = [v for v in spec.variables if toc.get_element_by_complete_name(v)]
            missing = sorted(set(spec.variables) - set(names))
            if missing:
                log.warning("radio %s: log variables not in the TOC: %s", self.uri, missing)
            if not names:
                continue
            conf = LogConfig(name=spec.name, period_in_ms=spec.period_ms)
            for v in names:
                conf.add_variable(v, toc.get_element_by_complete_name(v).ctype)
            try:
                cf.log.add_config(conf)
                conf.start()
            except (AttributeError, KeyError) as exc:
                log.warning("radio %s: log block %s refused: %s", self.uri, spec.name, exc)
