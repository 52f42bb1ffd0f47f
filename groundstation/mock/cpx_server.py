"""The mock drone's WiFi face: a NINA-like CPX-over-TCP server.

Like the ESP32 firmware it serves one TCP client at a time (``listen(1)``; the next client
is accepted only once the current one has gone), frames every CPX packet as
``[length u16 LE = 2 + data][CPX header][data]`` and sends nothing unless a client is
connected (the GAP streamer starts on the NINA's "client connected" message).

What it streams is up to the caller: :meth:`CpxServer.send_packets` queues already built
CPX packets (the drone encodes camera images, TIME_SYNC and RESULTS with
:mod:`protocol.streamer`, or the stock AI-deck 0xBC stream with :mod:`protocol.aideck`).
Packets the client sends are decoded and handed to ``on_packet`` (the CRTP bridge, or
nothing). The send queue is bounded in bytes: when the client does not read (a stalled
peer, or the ``cpx.stall`` fault) whole messages are dropped and counted, never a piece
of one, so the stream stays decodable.
"""

from __future__ import annotations

import collections
import logging
import select
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from groundstation.mock.faults import Direction, LinkFaults
from protocol.cpx import CpxPacket, CpxStreamDecoder, encode_tcp
from protocol.errors import DecodeError

log = logging.getLogger(__name__)

MAX_QUEUED_BYTES = 1024 * 1024  # bounded like the NINA's buffers: about two images


@dataclass
class CpxStats:
    connections: int = 0
    refused: int = 0
    messages_sent: int = 0
    messages_dropped: int = 0  # queue full or no reader (stall)
    packets_sent: int = 0
    bytes_sent: int = 0
    packets_received: int = 0
    decode_errors: int = 0
    fault_drops: int = 0  # connections closed by a cpx.drop fault

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class CpxServer:
    """One-client-at-a-time CPX/TCP server. ``clock`` gives host seconds (monotonic)."""

    def __init__(
        self,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        faults: LinkFaults | None = None,
        on_packet: Callable[[CpxPacket], None] | None = None,
        on_connect: Callable[[bool], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        max_queued_bytes: int = MAX_QUEUED_BYTES,
    ) -> None:
        self.faults = faults if faults is not None else LinkFaults("cpx")
        self.on_packet = on_packet
        self.on_connect = on_connect
        self.clock = clock
        self.max_queued_bytes = max_queued_bytes
        self.stats = CpxStats()
        self._requested = (host, port)
        self._listener: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._queue: collections.deque[bytes] = collections.deque()  # whole messages, framed
        self._queued_bytes = 0
        self._client_connected = threading.Event()
        self._t0 = clock()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)

    # lifecycle ----------------------------------------------------------------------
    def start(self) -> CpxServer:
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(self._requested)
        listener.listen(1)
        listener.setblocking(False)
        self._listener = listener
        self._t0 = self.clock()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="mock-cpx", daemon=True)
        self._thread.start()
        log.info("CPX server listening on tcp://%s:%d", *self.address)
        return self

    def stop(self) -> None:
        self._stop.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout=3.0)
            self._thread = None
        if self._listener is not None:
            self._listener.close()
            self._listener = None
        for sock in (self._wake_r, self._wake_w):
            try:
                sock.close()
            except OSError:
                pass

    def __enter__(self) -> CpxServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def address(self) -> tuple[str, int]:
        if self._listener is None:
            raise RuntimeError("server not started")
        host, port = self._listener.getsockname()[:2]
        return host, port

    @property
    def port(self) -> int:
        return self.address[1]

    @property
    def client_connected(self) -> bool:
        return self._client_connected.is_set()

    def wait_for_client(self, timeout: float) -> bool:
        return self._client_connected.wait(timeout)

    def elapsed(self) -> float:
        return self.clock() - self._t0

    # producing ----------------------------------------------------------------------
    def send_packets(self, packets: Sequence[CpxPacket]) -> bool:
        """Queue one message (a sequence of CPX packets sent back to back).

        Returns False when nobody listens (no client) or the queue is full; the message is
        then dropped whole. The ``cpx`` faults (loss, dup, reorder, corruption) apply per
        packet here.
        """
        if not self._client_connected.is_set():
            return False
        now = self.elapsed()
        frames: list[bytes] = []
        for packet in packets:
            for body in self.faults.apply(packet.encode(), Direction.DOWN, now):
                frames.append(len(body).to_bytes(2, "little") + body)
        blob = b"".join(frames)
        with self._lock:
            # An empty queue takes any one message (an image may be larger than the bound).
            if self._queued_bytes and self._queued_bytes + len(blob) > self.max_queued_bytes:
                self.stats.messages_dropped += 1
                return False
            self._queue.append(blob)
            self._queued_bytes += len(blob)
            self.stats.messages_sent += 1
            self.stats.packets_sent += len(frames)
        self._wake()
        return True

    def send_bytes(self, data: bytes) -> bool:
        """Queue TCP bytes exactly as given: already framed CPX, e.g. a recording's NINA
        stream re-emitted by :mod:`groundstation.mock.replay_drone`. No faults, no framing.

        Returns False, queueing nothing, when no client is connected or the queue is full,
        so a caller that must not lose a byte of the stream waits and tries again.
        """
        if not self._client_connected.is_set():
            return False
        with self._lock:
            if self._queued_bytes and self._queued_bytes + len(data) > self.max_queued_bytes:
                return False
            self._queue.append(bytes(data))
            self._queued_bytes += len(data)
        self._wake()
        return True

    @property
    def queued_bytes(self) -> int:
        """Bytes waiting to be written to the client."""
        return self._queued_bytes

    def _wake(self) -> None:
        try:
            self._wake_w.send(b"\x00")
        except OSError:
            pass

    def _drain_wake(self) -> None:
        try:
            while self._wake_r.recv(4096):
                pass
        except OSError:
            pass

    # the server thread ---------------------------------------------------------------
    def _run(self) -> None:
        listener = self._listener
        assert listener is not None
        while not self._stop.is_set():
            readable, _, _ = select.select([listener, self._wake_r], [], [], 0.2)
            if self._wake_r in readable:
                self._drain_wake()
            if listener not in readable:
                continue
            try:
                conn, peer = listener.accept()
            except OSError:
                continue
            if self.faults.is_down(self.elapsed()):
                self.stats.refused += 1
                conn.close()
                continue
            self.stats.connections += 1
            log.info("CPX client %s:%d connected", *peer[:2])
            try:
                self._serve(conn)
            except OSError as exc:
                log.info("CPX client %s:%d: %s", *peer[:2], exc)
            finally:
                self._client_connected.clear()
                with self._lock:
                    self._queue.clear()
                    self._queued_bytes = 0
                conn.close()
                if self.on_connect is not None:
                    self.on_connect(False)
                log.info("CPX client %s:%d gone", *peer[:2])

    def _serve(self, conn: socket.socket) -> None:
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        decoder = CpxStreamDecoder()
        pending = b""
        self._client_connected.set()
        if self.on_connect is not None:
            self.on_connect(True)
        while not self._stop.is_set():
            now = self.elapsed()
            if self.faults.is_down(now):
                self.stats.fault_drops += 1
                log.info("cpx.drop fault: closing the client")
                return
            stalled = self.faults.is_stalled(now)
            late = self.faults.flush(Direction.DOWN, now)  # reordered packets, now due
            if late:
                with self._lock:
                    self._queue.append(b"".join(len(b).to_bytes(2, "little") + b for b in late))
            if not pending and not stalled:
                with self._lock:
                    if self._queue:
                        pending = self._queue.popleft()
                        self._queued_bytes -= len(pending)
            want_write = [conn] if pending and not stalled else []
            want_read = [self._wake_r] + ([] if stalled else [conn])
            readable, writable, _ = select.select(want_read, want_write, [], 0.05)
            if self._wake_r in readable:
                self._drain_wake()
            if conn in readable:
                data = conn.recv(65536)
                if not data:
                    return
                self._on_bytes(decoder, data)
            if conn in writable and pending:
                sent = conn.send(pending)
                self.stats.bytes_sent += sent
                pending = pending[sent:]

    def _on_bytes(self, decoder: CpxStreamDecoder, data: bytes) -> None:
        for item in decoder.feed(data):
            if isinstance(item, DecodeError):
                self.stats.decode_errors += 1
                continue
            self.stats.packets_received += 1
            if self.on_packet is not None:
                try:
                    self.on_packet(item)
                except Exception:
                    log.exception("CPX packet handler failed")


def frame_packets(packets: Sequence[CpxPacket]) -> bytes:
    """The TCP bytes of ``packets`` (for tests and tools)."""
    return b"".join(encode_tcp(p) for p in packets)
