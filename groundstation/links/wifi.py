"""CPX over TCP to the AI-deck's NINA (default 192.168.4.1:5000).

The link records the TCP byte stream exactly as read: each ``recv`` becomes one RawPacket,
and the core loop runs the incremental CPX decoder over them, so partial reads, resync and
replay all go through the same decoder. An EMPTY rx packet marks a new TCP connection:
the decoder must drop any half-received frame there (a reconnect restarts the stream).

The socket is served by this link's own thread with ``select``: a stalled peer never blocks
the core loop or a caller of :meth:`WifiLink.send` (sends are queued, bounded, and dropped
and counted when the peer stops reading); a peer silent for ``idle_timeout`` seconds is
treated as dead and the link reconnects with backoff.
"""

from __future__ import annotations

import collections
import logging
import select
import socket
import threading
import time

from groundstation.links.base import Backoff, LinkStats, PacketSink, StampingPusher
from groundstation.packets import Link

log = logging.getLogger(__name__)

DEFAULT_HOST = "192.168.4.1"
DEFAULT_PORT = 5000
RECV_SIZE = 65536
MAX_PENDING_SENDS = 256


def parse_host_port(text: str, default_port: int = DEFAULT_PORT) -> tuple[str, int]:
    """``HOST[:PORT]`` -> (host, port), with a clear error for a bad port."""
    host, sep, port = text.rpartition(":")
    if not sep:
        return text, default_port
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"bad port in {text!r}: expected HOST:PORT") from None
    if not 0 < p < 65536:
        raise ValueError(f"port out of range in {text!r}")
    return host, p


class WifiLink:
    def __init__(
        self,
        host: str,
        port: int,
        sink: PacketSink,
        *,
        idle_timeout: float = 5.0,
        connect_timeout: float = 2.0,
    ) -> None:
        self.host = host
        self.port = port
        self.idle_timeout = idle_timeout
        self.connect_timeout = connect_timeout
        self.stats = LinkStats("cpx")
        self._push = StampingPusher(sink, Link.CPX, self.stats)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pending: collections.deque[bytes] = collections.deque()
        self._pending_lock = threading.Lock()
        # A socketpair wakes the select loop when a send is queued.
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)

    @property
    def uri(self) -> str:
        return f"tcp://{self.host}:{self.port}"

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name=f"wifi:{self.uri}", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        self._wake()
        if self._thread:
            self._thread.join(timeout)
        self._wake_r.close()
        self._wake_w.close()

    def send(self, data: bytes) -> bool:
        """Queues framed CPX bytes for the peer; never blocks. False when dropped."""
        with self._pending_lock:
            if not self.stats.connected or len(self._pending) >= MAX_PENDING_SENDS:
                self.stats.send_dropped += 1
                return False
            self._pending.append(bytes(data))
        self._wake()
        return True

    def _wake(self) -> None:
        try:
            self._wake_w.send(b"\0")
        except OSError:
            pass  # buffer full (already awake) or closed

    def _run(self) -> None:
        backoff = Backoff()
        while not self._stop.is_set():
            try:
                sock = socket.create_connection((self.host, self.port), self.connect_timeout)
            except OSError as exc:
                self.stats.last_error = str(exc)
                log.debug("wifi %s: connect failed (%s)", self.uri, exc)
                self._stop.wait(backoff.next())
                continue
            backoff.reset()
            sock.setblocking(False)
            self.stats.connected = True
            self.stats.connects += 1
            self._push.rx(b"")  # stream restart marker
            log.info("wifi %s: connected", self.uri)
            try:
                self._serve(sock)
            except OSError as exc:
                self.stats.last_error = str(exc)
                log.warning("wifi %s: lost (%s); reconnecting", self.uri, exc)
            finally:
                with self._pending_lock:
                    self.stats.connected = False
                    self.stats.send_dropped += len(self._pending)
                    self._pending.clear()
                self.stats.disconnects += 1
                sock.close()
            self._stop.wait(backoff.next())

    def _serve(self, sock: socket.socket) -> None:
        last_rx = time.monotonic()
        out = b""  # the queued send in progress, recorded whole once fully written
        sent = 0
        while not self._stop.is_set():
            with self._pending_lock:
                if not out and self._pending:
                    out, sent = self._pending.popleft(), 0
            wlist = [sock] if out else []
            readable, writable, _ = select.select([sock, self._wake_r], wlist, [], 0.1)
            if self._wake_r in readable:
                try:
                    self._wake_r.recv(4096)
                except BlockingIOError:
                    pass
            if sock in readable:
                data = sock.recv(RECV_SIZE)
                if not data:
                    raise OSError("peer closed the connection")
                last_rx = time.monotonic()
                self._push.rx(data)
            if writable and out:
                sent += sock.send(out[sent:])
                if sent == len(out):
                    self._push.tx(out)
                    out = b""
            if time.monotonic() - last_rx > self.idle_timeout:
                raise OSError(f"peer silent for {self.idle_timeout:.1f} s")
