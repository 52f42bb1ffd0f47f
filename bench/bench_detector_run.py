"""Measurement (not a test): ``groundstation run --detector ground`` against the mock.

Starts a MockDrone in this process (lab tour, 640x480 Bayer images with
``object_style="patches"``, its own MCL off), runs the real command as a subprocess
(``--uri`` for the ToF frames, ``--wifi`` for the images, ``--detector ground``), subscribes
to ``cf/<name>/pose`` over loopback zenoh and compares each fresh pose with the mock's true
pose when it arrives. Ctrl-C (SIGINT) stops the command; its summary is printed.

    .venv/bin/python -m bench.bench_detector_run --duration 120
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from bench._windows import print_error_windows
from groundstation.mock.drone import MockDrone
from groundstation.mock.sim.camera import CameraConfig
from groundstation.mock.sim.gap9 import Gap9Config
from groundstation.zenoh_bridge.config import loopback_config


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--duration",
        type=float,
        default=float(os.environ.get("BENCH_DETECTOR_SECONDS", "120")),
        help="seconds (default: $BENCH_DETECTOR_SECONDS or 120)",
    )
    p.add_argument("--detector", choices=("ground", "onboard", "off"), default="ground")
    p.add_argument("--style", choices=("boxes", "patches"), default="patches")
    p.add_argument("--output", type=Path, default=Path("/tmp/detector_run.mcap"))
    a = p.parse_args()
    options = {"gap9": Gap9Config(mcl=False), "camera": CameraConfig(object_style=a.style)}
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    errors: list[tuple[float, float]] = []
    ground_msgs = [0]
    lock = threading.Lock()
    with MockDrone(udp_port=0, cpx_port=0, pattern="tour", sim_options=options) as drone:
        host, port = drone.cpx_address
        cmd = [sys.executable, "-m", "groundstation", "run", "--uri", drone.crtp_uri,
               "--wifi", f"{host}:{port}", "--zenoh-listen", endpoint, "--name", "m1",
               "--detector", a.detector, "-o", str(a.output)]  # fmt: skip
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=env)  # fmt: skip
        t0 = time.monotonic()

        def on_pose(sample: zenoh.Sample) -> None:
            body = json.loads(sample.payload.to_bytes())
            if body.get("repeat") or body.get("x") is None:
                return
            s = drone.true_state()
            with lock:
                errors.append((time.monotonic() - t0, math.hypot(body["x"] - s.x, body["y"] - s.y)))

        def on_det(sample: zenoh.Sample) -> None:
            if json.loads(sample.payload.to_bytes()).get("source") == "ground":
                with lock:
                    ground_msgs[0] += 1

        client = zenoh.open(loopback_config(listen=[], connect=[endpoint]))
        subs = [client.declare_subscriber("cf/m1/pose", on_pose),
                client.declare_subscriber("cf/m1/detections", on_det)]  # fmt: skip
        try:
            time.sleep(a.duration)
        finally:
            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=60)
            for s in subs:
                s.undeclare()
            client.close()
    print(f"groundstation run --detector {a.detector} ({a.style}), {a.duration:.0f} s, "
          f"exit {proc.returncode}; ground detections on zenoh: {ground_msgs[0]}")  # fmt: skip
    for line in out.splitlines()[-6:]:
        print("  run:", line[:300])
    if proc.returncode:
        print(err[-2000:])
    print_error_windows(errors, counts=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
