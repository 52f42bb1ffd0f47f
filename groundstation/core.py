"""The core loop: one thread consuming every link's RawPackets in order (DESIGN 1).

Links call :meth:`CoreLoop.push` (never blocks: a full queue drops and counts). The loop
decodes each packet, hands the raw packet and every decoded message to each sink, and keeps
counters per link: packets, bytes, drops, and decode errors by kind. A bad packet is
counted and logged once per kind; nothing a link delivers can stop the loop, and a sink that
raises is counted and logged, not fatal either.

Replay drives the same :meth:`process` directly (no thread) when it runs at full speed.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections import Counter
from collections.abc import Iterable
from typing import Protocol

from groundstation.decoding import SessionDecoder
from groundstation.messages import Decoded, DecodeFailure
from groundstation.packets import RawPacket

log = logging.getLogger(__name__)


class Sink(Protocol):
    """Anything fed by the core loop: recorder, Zenoh publisher, model, status line."""

    def on_raw(self, pkt: RawPacket) -> None: ...

    def on_message(self, msg: Decoded) -> None: ...

    def close(self) -> None: ...


class Processor(Protocol):
    """A stage between decoding and the sinks (the model, the HIL comparator): it sees every
    decoded message in order and returns derived messages, which the later processors and
    all sinks then see too."""

    def on_message(self, msg: Decoded) -> list[Decoded]: ...


class CoreLoop:
    def __init__(
        self,
        sinks: Iterable[Sink] = (),
        decoder: SessionDecoder | None = None,
        maxsize: int = 100_000,
        processors: Iterable[Processor] = (),
    ) -> None:
        self.decoder = decoder or SessionDecoder()
        self.sinks: list[Sink] = list(sinks)
        self.processors: list[Processor] = list(processors)
        self._queue: queue.Queue[RawPacket | Decoded | None] = queue.Queue(maxsize)
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.packets: Counter[str] = Counter()  # "crtp/rx" -> count
        self.bytes: Counter[str] = Counter()
        self.queue_drops: Counter[str] = Counter()
        self.decode_errors: Counter[str] = Counter()  # DecodeFailure.kind -> count
        self.messages: Counter[str] = Counter()  # payload type name -> count
        self.sink_errors: Counter[str] = Counter()
        self._logged: set[str] = set()

    # feeding ------------------------------------------------------------------------------
    def push(self, pkt: RawPacket) -> None:
        try:
            self._queue.put_nowait(pkt)
        except queue.Full:
            with self._lock:
                self.queue_drops[f"{pkt.link}/{pkt.direction}"] += 1

    def post(self, msg: Decoded) -> None:
        """Queues a message made outside the loop (status, ground detections) so that sinks
        see it in order with the decoded stream. Never blocks; dropped and counted if full."""
        try:
            self._queue.put_nowait(msg)
        except queue.Full:
            with self._lock:
                self.queue_drops["posted"] += 1

    def add_sink(self, sink: Sink) -> None:
        self.sinks.append(sink)

    def process(self, pkt: RawPacket) -> list[Decoded]:
        """Decode one packet and fan it out; returns the decoded messages."""
        key = f"{pkt.link}/{pkt.direction}"
        self.packets[key] += 1
        self.bytes[key] += len(pkt.data)
        for sink in self.sinks:
            self._call(sink, "on_raw", pkt)
        out: list[Decoded] = []
        for item in self.decoder.decode(pkt):
            if isinstance(item, DecodeFailure):
                self._failure(item)
                continue
            self._deliver(item, 0, out)
        return out

    def deliver(self, msg: Decoded) -> list[Decoded]:
        """Hands a message made outside the decoder to processors and sinks (same thread as
        :meth:`process`); returns it and what the processors derived from it."""
        out: list[Decoded] = []
        self._deliver(msg, 0, out)
        return out

    def _deliver(self, item: Decoded, first_processor: int, out: list[Decoded]) -> None:
        self.messages[type(item.payload).__name__] += 1
        out.append(item)
        for sink in self.sinks:
            self._call(sink, "on_message", item)
        for i in range(first_processor, len(self.processors)):
            proc = self.processors[i]
            try:
                derived = proc.on_message(item)
            except Exception:  # noqa: BLE001 - counted and logged like a sink failure
                name = f"{type(proc).__name__}.on_message"
                self.sink_errors[name] += 1
                if name not in self._logged:
                    self._logged.add(name)
                    log.exception("processor %s failed (logged once)", name)
                continue
            for d in derived:
                self._deliver(d, i + 1, out)

    def _call(self, sink: Sink, method: str, arg: object) -> None:
        try:
            getattr(sink, method)(arg)
        except Exception:  # noqa: BLE001 - one sink's bug must not stop the others
            name = f"{type(sink).__name__}.{method}"
            self.sink_errors[name] += 1
            if name not in self._logged:
                self._logged.add(name)
                log.exception("sink %s failed (logged once; counted after this)", name)

    def _failure(self, item: DecodeFailure) -> None:
        kind = item.kind
        self.decode_errors[kind] += 1
        if kind not in self._logged:
            self._logged.add(kind)
            log.warning("decode error %s: %s (logged once per kind)", kind, item.error)

    # thread -------------------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="core-loop", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            if isinstance(item, Decoded):
                self.deliver(item)
            else:
                self.process(item)

    def stop(self, timeout: float = 10.0) -> None:
        """Drains what is queued, stops the thread and closes the sinks."""
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join(timeout)
            self._thread = None
        for sink in self.sinks:
            self._close(sink)

    def _close(self, sink: Sink) -> None:
        try:
            sink.close()
        except Exception:  # noqa: BLE001
            log.exception("closing sink %s failed", type(sink).__name__)

    @property
    def backlog(self) -> int:
        return self._queue.qsize()

    def status(self) -> dict[str, object]:
        """Counters as a JSON-ready dict: the status message sinks record and publish."""
        return {
            "packets": dict(self.packets),
            "bytes": dict(self.bytes),
            "queue_drops": dict(self.queue_drops),
            "decode_errors": dict(self.decode_errors),
            "messages": dict(self.messages),
            "sink_errors": dict(self.sink_errors),
            "backlog": self.backlog,
            "decoder": self.decoder.status(),
        }
