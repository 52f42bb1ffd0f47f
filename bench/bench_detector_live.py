"""Measurement (not a test): the live bridge with ``--detector ground`` against the mock.

What ``groundstation run --detector ground`` does, wired by hand until the command has the
option: a MockDrone flying the lab tour (cflib over UDP for the ToF frames, CPX over TCP
for 640x480 Bayer images rendered with ``object_style="patches"``), a Session with the model
(RESULTS boxes not fused) and the threaded DetectorStage. Prints the detector's counters and
latencies, and the model's error against the mock's true pose over time.

    .venv/bin/python -m bench.bench_detector_live --duration 120
"""

from __future__ import annotations

import argparse
import math
import os
import threading
import time

import numpy as np

from bench._windows import print_error_windows
from groundstation.detector_stage import add_detector_arguments, detector_stages
from groundstation.messages import Decoded, ModelPose
from groundstation.mock.drone import MockDrone
from groundstation.mock.sim.camera import CameraConfig
from groundstation.mock.sim.gap9 import Gap9Config
from groundstation.model_stage import ModelConfig
from groundstation.session import Session, SessionConfig


class PoseError:
    """Model pose vs the mock's true pose when the pose reaches the sinks."""

    def __init__(self, drone: MockDrone) -> None:
        self.drone = drone
        self.t0 = time.monotonic()
        self.lock = threading.Lock()
        self.errors: list[tuple[float, float]] = []
        self.link_to_loop_ms: list[float] = []

    def on_raw(self, pkt: object) -> None:
        pass

    def close(self) -> None:
        pass

    def on_message(self, msg: Decoded) -> None:
        p = msg.payload
        if isinstance(p, ModelPose):
            s = self.drone.true_state()
            with self.lock:
                self.errors.append((time.monotonic() - self.t0, math.hypot(p.x - s.x, p.y - s.y)))
        elif type(p).__name__ == "GroundDetections":
            # the image's host receive stamp -> its detections back in the loop
            with self.lock:
                self.link_to_loop_ms.append((time.monotonic_ns() - msg.t_host_ns) / 1e6)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_detector_arguments(p)
    p.add_argument(
        "--duration",
        type=float,
        default=float(os.environ.get("BENCH_DETECTOR_SECONDS", "120")),
        help="seconds (default: $BENCH_DETECTOR_SECONDS or 120)",
    )
    p.add_argument("--particles", type=int, default=4096)
    p.add_argument("--style", choices=("boxes", "patches"), default="patches")
    a = p.parse_args(["--detector", "ground", *__import__("sys").argv[1:]])
    options = {"gap9": Gap9Config(mcl=False), "camera": CameraConfig(object_style=a.style)}
    det = detector_stages(a)
    with MockDrone(udp_port=0, cpx_port=0, pattern="tour", sim_options=options) as drone:
        host, port = drone.cpx_address
        cfg = SessionConfig(uri=drone.crtp_uri, wifi=f"{host}:{port}",
                            model=det.model_config(ModelConfig(particle_num=a.particles)))  # fmt: skip
        errors = PoseError(drone)
        session = Session(cfg, sinks=[*det.sinks, errors], processors=det.processors)
        det.attach(session.loop, session.model)
        session.start()
        time.sleep(a.duration)
        final = session.stop()
    print(f"detector {a.detector}, {a.style}, {a.duration:.0f} s live")
    print("  stage:", det.summary())
    core = final.get("core", {})
    print("  core: queue_drops", core.get("queue_drops"), "sink_errors", core.get("sink_errors"))
    lat = np.array(errors.link_to_loop_ms)
    if lat.size:
        print(f"  image received -> detections in the loop: median {np.median(lat):.1f} ms, "
              f"p90 {np.percentile(lat, 90):.1f} ms, max {lat.max():.1f} ms (n={lat.size})")  # fmt: skip
    print_error_windows(errors.errors)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
