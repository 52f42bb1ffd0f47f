"""A text console on any pyserial URL (``/dev/ttyUSB0``, ``loop://``, ``socket://...``).

Each complete line (bytes up to and including ``\\n``) becomes one RawPacket, so the
recording holds lines exactly as they arrived; a partial line is flushed after
``line_timeout`` seconds of silence so nothing waits forever for a newline.
"""

from __future__ import annotations

import logging
import threading
import time

import serial

from groundstation.links.base import Backoff, LinkStats, PacketSink, StampingPusher
from groundstation.packets import Link

log = logging.getLogger(__name__)

MAX_LINE = 4096  # a console line longer than this is cut: a runaway stream must not grow RAM


class SerialLink:
    def __init__(
        self, url: str, sink: PacketSink, *, baudrate: int = 115200, line_timeout: float = 0.2
    ) -> None:
        self.url = url
        self.baudrate = baudrate
        self.line_timeout = line_timeout
        self.stats = LinkStats("serial")
        self._push = StampingPusher(sink, Link.SERIAL, self.stats)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._port: serial.SerialBase | None = None
        self._port_lock = threading.Lock()

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name=f"serial:{self.url}", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread:
            self._thread.join(timeout)

    def send(self, data: bytes) -> bool:
        """Writes to the console (e.g. a command); False if the port is not open."""
        with self._port_lock:
            port = self._port
            if port is None:
                self.stats.send_dropped += 1
                return False
            try:
                port.write(data)
            except (serial.SerialException, OSError) as exc:
                self.stats.last_error = str(exc)
                self.stats.send_dropped += 1
                return False
        self._push.tx(data)
        return True

    def _open(self) -> serial.SerialBase:
        return serial.serial_for_url(self.url, baudrate=self.baudrate, timeout=0.05)

    def _run(self) -> None:
        backoff = Backoff()
        while not self._stop.is_set():
            try:
                port = self._open()
            except (serial.SerialException, OSError, ValueError) as exc:
                self.stats.last_error = str(exc)
                log.warning("serial %s: cannot open (%s); retrying", self.url, exc)
                self._stop.wait(backoff.next())
                continue
            backoff.reset()
            with self._port_lock:
                self._port = port
            self.stats.connected = True
            self.stats.connects += 1
            try:
                self._read_lines(port)
            except (serial.SerialException, OSError) as exc:
                self.stats.last_error = str(exc)
                log.warning("serial %s: lost (%s); reconnecting", self.url, exc)
            finally:
                with self._port_lock:
                    self._port = None
                self.stats.connected = False
                self.stats.disconnects += 1
                try:
                    port.close()
                except (serial.SerialException, OSError):
                    pass
            self._stop.wait(backoff.next())

    def _read_lines(self, port: serial.SerialBase) -> None:
        buf = bytearray()
        last_byte = time.monotonic()
        while not self._stop.is_set():
            chunk = port.read(port.in_waiting or 1)
            now = time.monotonic()
            if chunk:
                buf += chunk
                last_byte = now
                while True:
                    nl = buf.find(b"\n")
                    if nl < 0:
                        break
                    self._push.rx(bytes(buf[: nl + 1]))
                    del buf[: nl + 1]
                while len(buf) >= MAX_LINE:
                    self._push.rx(bytes(buf[:MAX_LINE]))
                    del buf[:MAX_LINE]
            elif buf and now - last_byte >= self.line_timeout:
                self._push.rx(bytes(buf))
                buf.clear()
