"""What every link shares: the sink it pushes to, its counters, reconnect backoff."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from groundstation.packets import Direction, Link, RawPacket

# Links push through a callable so that a bounded queue, a recorder or a test list all fit.
# It must never block for long: the core loop drains the queue, the link never waits on it.
PacketSink = Callable[[RawPacket], None]


@dataclass
class LinkStats:
    """Counters a link keeps; read by the status line and recorded on the status channel."""

    link: str
    connected: bool = False
    packets_rx: int = 0
    packets_tx: int = 0
    bytes_rx: int = 0
    bytes_tx: int = 0
    connects: int = 0
    disconnects: int = 0
    send_dropped: int = 0
    last_error: str = ""
    extra: dict[str, float] = field(default_factory=dict)

    def snapshot(self) -> dict[str, object]:
        d = {k: v for k, v in self.__dict__.items() if k != "extra"}
        d.update(self.extra)
        return d


class Backoff:
    """Exponential reconnect delay: 0.1 s doubling to ``maximum``, reset on success."""

    def __init__(self, initial: float = 0.1, maximum: float = 5.0) -> None:
        self.initial = initial
        self.maximum = maximum
        self.delay = initial

    def next(self) -> float:
        d = self.delay
        self.delay = min(self.delay * 2.0, self.maximum)
        return d

    def reset(self) -> None:
        self.delay = self.initial


class StampingPusher:
    """Stamps bytes with the host clock and pushes them as RawPackets, counting them."""

    def __init__(
        self,
        sink: PacketSink,
        link: Link,
        stats: LinkStats,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self._sink = sink
        self._link = link
        self._stats = stats
        self._clock = clock
        self._lock = threading.Lock()

    def rx(self, data: bytes) -> None:
        t = self._clock()
        with self._lock:
            self._stats.packets_rx += 1
            self._stats.bytes_rx += len(data)
        self._sink(RawPacket(t, self._link, Direction.RX, bytes(data)))

    def tx(self, data: bytes) -> None:
        t = self._clock()
        with self._lock:
            self._stats.packets_tx += 1
            self._stats.bytes_tx += len(data)
        self._sink(RawPacket(t, self._link, Direction.TX, bytes(data)))
