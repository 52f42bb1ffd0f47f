"""Shared pieces: camera images as the CPX decoder delivers them, a real detector, sinks."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from groundstation.messages import Decoded
from groundstation.packets import Link
from onboard_model.detector import Detector
from protocol import streamer
from tests.zenoh_bridge.conftest import zenoh_pair  # noqa: F401 - a fixture for test_sinks

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample_gap9_input_256x256_rgb.bin"


@pytest.fixture(scope="session")
def detector() -> Detector:
    return Detector()  # one real onnxruntime session for the whole run


def sample_image(frame_id: int = 1) -> streamer.ImageBuffer:
    """The real sample frame (chairs and drawers) as an RGB888 streamer image."""
    return streamer.ImageBuffer(
        width=256,
        height=256,
        bpp=3,
        format=streamer.ImageFormat.RGB888,
        frame_id=frame_id,
        t_gap9_us=1_000_000 + 200_000 * frame_id,
        sync_tick_ms=0,
        sync_t_gap9_us=0,
        pixels=SAMPLE.read_bytes(),
    )


def image_msg(frame_id: int = 1, t_ns: int | None = None) -> Decoded:
    t = time.monotonic_ns() if t_ns is None else t_ns
    return Decoded(t, Link.CPX, sample_image(frame_id), t + 1000, None, "streamer")


def wait_for(cond, timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.005)
    return bool(cond())


class ListSink:
    """Keeps every message; ``wait`` for a condition on them from another thread."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.messages: list[Decoded] = []
        self.closed = False

    def on_raw(self, pkt: object) -> None:
        pass

    def on_message(self, msg: Decoded) -> None:
        with self.cond:
            self.messages.append(msg)
            self.cond.notify_all()

    def close(self) -> None:
        self.closed = True

    def of(self, kind: type) -> list[Decoded]:
        with self.cond:
            return [m for m in self.messages if isinstance(m.payload, kind)]

    def wait(self, pred, timeout: float = 10.0) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: pred(self), timeout)


class BlockingDetector:
    """A real detector whose ``detect`` waits until released: holds a frame in flight."""

    def __init__(self, real: Detector) -> None:
        self.real = real
        self.release = threading.Event()
        self.entered = threading.Event()
        self.calls = 0

    def detect(self, rgb: np.ndarray, *, threshold: float | None = None):
        self.calls += 1
        self.entered.set()
        self.release.wait(30.0)
        return self.real.detect(rgb, threshold=threshold)
