"""Real zenoh sessions on loopback: a free port, scouting off, explicit endpoints."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Callable, Iterator

import pytest
import zenoh

from groundstation.zenoh_bridge.config import loopback_config


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Collector:
    """Subscriber callback target: keeps (monotonic time, key, payload, attachment)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.samples: list[tuple[float, str, bytes, bytes | None, str]] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        att = sample.attachment.to_bytes() if sample.attachment is not None else None
        with self.lock:
            self.samples.append(
                (time.monotonic(), str(sample.key_expr), sample.payload.to_bytes(), att,
                 str(sample.encoding))
            )  # fmt: skip

    def on(self, key: str) -> list[tuple[float, str, bytes, bytes | None, str]]:
        with self.lock:
            return [s for s in self.samples if s[1] == key]

    def json(self, key: str) -> list[dict]:
        return [json.loads(s[2]) for s in self.on(key)]

    def wait(self, key: str, n: int = 1, timeout: float = 5.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if len(self.on(key)) >= n:
                return True
            time.sleep(0.01)
        return len(self.on(key)) >= n


@pytest.fixture
def zenoh_pair() -> Iterator[tuple[zenoh.Session, zenoh.Session, str]]:
    """(bridge session listening on 127.0.0.1:PORT, client session connected to it, endpoint)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bridge = zenoh.open(loopback_config(listen=[endpoint]))
    client = zenoh.open(loopback_config(listen=[], connect=[endpoint]))
    try:
        yield bridge, client, endpoint
    finally:
        client.close()
        bridge.close()


def wait_for(cond: Callable[[], object], timeout: float = 5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return bool(cond())


def wait_matched(publisher_session: zenoh.Session, key: str, timeout: float = 5.0) -> bool:
    """Until a subscriber on the other side is known for ``key`` (declarations propagate
    asynchronously; a put before that is lost)."""
    pub = publisher_session.declare_publisher(key)
    try:
        return wait_for(lambda: pub.matching_status, timeout)
    finally:
        pub.undeclare()
