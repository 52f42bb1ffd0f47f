"""Zenoh on loopback: latency from ZenohPublisher.on_message to a subscriber's callback
(pose JSON, a 256x256 RGB image), and the steering stream's setpoint period."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import zenoh

from groundstation.messages import Decoded, ModelPose
from groundstation.packets import Link
from groundstation.steering import Odometry, SteeringController
from groundstation.zenoh_bridge.config import loopback_config
from groundstation.zenoh_bridge.publisher import ZenohPublisher
from protocol.streamer import ImageBuffer, ImageFormat


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _latency(pub: ZenohPublisher, make, key: str, client: zenoh.Session, n: int,
             period: float) -> np.ndarray:  # fmt: skip
    got: list[int] = []
    sent: list[int] = []
    done = threading.Event()

    def on_sample(_sample: zenoh.Sample) -> None:
        got.append(time.perf_counter_ns())
        if len(got) >= n:
            done.set()

    sub = client.declare_subscriber(key, on_sample)
    time.sleep(0.5)
    for k in range(n):
        sent.append(time.perf_counter_ns())
        pub.on_message(make(k))
        time.sleep(period)
    done.wait(5.0)
    sub.undeclare()
    m = min(len(got), len(sent))
    return (np.array(got[:m]) - np.array(sent[:m])) / 1e6


def main() -> None:
    endpoint = f"tcp/127.0.0.1:{_port()}"
    bridge = zenoh.open(loopback_config(listen=[endpoint]))
    client = zenoh.open(loopback_config(listen=[], connect=[endpoint]))
    # a long repeat period, so that only the measured puts arrive
    pub = ZenohPublisher(bridge, "bench", pose_rate_hz=0.01)
    try:
        pose = _latency(
            pub,
            lambda k: Decoded(time.monotonic_ns(), Link.CRTP, ModelPose(k * 0.001, 1.0, 0.1, "predict")),
            "cf/bench/pose", client, 1000, 0.005,
        )  # fmt: skip
        pixels = bytes(256 * 256 * 3)
        image = _latency(
            pub,
            lambda k: Decoded(time.monotonic_ns(), Link.CPX, ImageBuffer(
                256, 256, 3, ImageFormat.RGB888, k, 0, 0, 0, pixels)),
            "cf/bench/image", client, 200, 0.02,
        )  # fmt: skip
    finally:
        pub.close()
        client.close()
        bridge.close()
    for name, lat in (("pose JSON", pose), ("image 196 KB", image)):
        p50, p99, mx = np.percentile(lat, [50, 99, 100])
        print(f"zenoh {name:13s} publish->subscriber  n={len(lat):5d}  "
              f"p50 {p50:6.3f} ms  p99 {p99:6.3f} ms  max {mx:6.3f} ms")  # fmt: skip

    stamps: list[float] = []
    ctl = SteeringController(lambda raw: stamps.append(time.monotonic()) or True,
                             lambda: Odometry(time.monotonic(), 0.0, 0.0, 0.5)).start()  # fmt: skip
    ctl.takeoff(0.5, 0.1)
    time.sleep(0.2)
    stamps.clear()
    ctl.velocity(0.1, 0.0, 0.0, 0.0, for_s=3.0)
    time.sleep(3.2)
    ctl.close()
    periods = np.diff(stamps[:-2]) * 1000  # the last two are the hold
    print(f"steering stream  n={len(periods)} setpoints  period p50 {np.median(periods):.2f} ms  "
          f"p99 {np.percentile(periods, 99):.2f} ms  max {periods.max():.2f} ms "
          f"(rate {1000 / periods.mean():.1f} Hz)")  # fmt: skip


if __name__ == "__main__":
    main()
