"""SerialLink on pyserial's loop:// and WifiLink against a real TCP server on loopback."""

from __future__ import annotations

import socket
import threading
import time

import pytest
import serial

from groundstation.links.serial import SerialLink
from groundstation.links.wifi import WifiLink, parse_host_port
from groundstation.packets import Direction, Link


def wait_for(cond, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def test_serial_link_frames_lines_and_flushes_partial_line():
    got = []
    link = SerialLink("loop://", got.append, line_timeout=0.1)
    link.start()
    try:
        assert wait_for(lambda: link.stats.connected)
        # loop:// echoes what is written: our send is also what the console "prints".
        assert link.send(b"prediction x: 1.0 y: 2.0 yaw: 0.5\nconfidence: 0.9\npartial")
        assert wait_for(lambda: len([p for p in got if p.direction == Direction.RX]) >= 3)
    finally:
        link.stop()
    rx = [p.data for p in got if p.direction == Direction.RX]
    assert rx[:3] == [b"prediction x: 1.0 y: 2.0 yaw: 0.5\n", b"confidence: 0.9\n", b"partial"]
    tx = [p for p in got if p.direction == Direction.TX]
    assert len(tx) == 1 and tx[0].link == Link.SERIAL
    stamps = [p.t_host_ns for p in got]
    assert stamps == sorted(stamps)


def test_serial_link_keeps_retrying_a_missing_port():
    link = SerialLink("/dev/does-not-exist-cfgs", lambda p: None)
    link.start()
    try:
        assert wait_for(lambda: link.stats.last_error != "", 3.0)
        assert not link.stats.connected
        assert link.send(b"x") is False
    finally:
        link.stop()
    assert link.stats.send_dropped == 1
    with pytest.raises(serial.SerialException):
        serial.serial_for_url("/dev/does-not-exist-cfgs")


class OneShotServer:
    """A NINA stand-in: accepts one client at a time and runs ``handler(conn)``."""

    def __init__(self, handler):
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.handler = handler
        self.accepted = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        self.sock.settimeout(0.1)
        while not self.stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except TimeoutError:
                continue
            self.accepted += 1
            with conn:
                self.handler(conn, self.accepted)

    def close(self):
        self.stop.set()
        self.thread.join(2)
        self.sock.close()


def test_wifi_link_records_the_byte_stream_and_reconnects():
    payload = bytes(range(256)) * 40

    def handler(conn, n):
        # Dribble the stream in odd-sized pieces, then hang up: the link must reconnect.
        for i in range(0, len(payload), 997):
            conn.sendall(payload[i : i + 997])
            time.sleep(0.001)
        if n == 1:
            return
        time.sleep(0.5)

    server = OneShotServer(handler)
    got = []
    link = WifiLink("127.0.0.1", server.port, got.append, idle_timeout=2.0)
    link.start()
    try:
        assert wait_for(lambda: server.accepted >= 2 and link.stats.connects >= 2, 10)
        assert wait_for(lambda: sum(len(p.data) for p in got) >= 2 * len(payload), 10)
    finally:
        link.stop()
        server.close()
    rx = [p for p in got if p.direction == Direction.RX]
    markers = [i for i, p in enumerate(rx) if p.data == b""]
    assert len(markers) >= 2 and markers[0] == 0  # one restart marker per connection
    first = b"".join(p.data for p in rx[markers[0] + 1 : markers[1]])
    assert first == payload


def test_wifi_link_send_never_blocks_on_a_stalled_peer():
    release = threading.Event()

    def handler(conn, n):
        conn.sendall(b"\x04\x00\x1b\x06\x02\x00")  # some traffic, then stop reading
        release.wait(5)

    server = OneShotServer(handler)
    got = []
    link = WifiLink("127.0.0.1", server.port, got.append, idle_timeout=30.0)
    link.start()
    try:
        assert wait_for(lambda: link.stats.connected)
        big = b"\xff" * 60000
        t0 = time.monotonic()
        results = [link.send(big) for _ in range(400)]
        elapsed = time.monotonic() - t0
        assert elapsed < 1.0, "send() must queue, not block on the peer"
        assert results.count(False) > 0
        assert link.stats.send_dropped == results.count(False)
    finally:
        release.set()
        link.stop()
        server.close()


def test_parse_host_port():
    assert parse_host_port("192.168.4.1:5000") == ("192.168.4.1", 5000)
    assert parse_host_port("aideck.local") == ("aideck.local", 5000)
    with pytest.raises(ValueError, match="bad port"):
        parse_host_port("host:http")
    with pytest.raises(ValueError, match="out of range"):
        parse_host_port("host:70000")
