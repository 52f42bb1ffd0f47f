"""``groundstation run --firmware nano-smcl`` against the mock's Nano-SMCL persona: rows at the
firmware's rate holding what the sensors measured, the console pose on Zenoh."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import zenoh

from groundstation.core import CoreLoop
from groundstation.decoding import SessionDecoder
from groundstation.mock.drone import MockDrone
from groundstation.nanosmcl import session_stages
from groundstation.recording.reader import iter_raw_packets
from groundstation.zenoh_bridge.config import loopback_config
from protocol.spi import TofMeasurementFrame
from tests.zenoh_bridge.conftest import Collector, free_port, wait_for

pytestmark = pytest.mark.timeout(120)
RUN_S = 8.0


class _Frames:
    def __init__(self) -> None:
        self.frames: list[TofMeasurementFrame] = []

    def on_raw(self, pkt) -> None:
        pass

    def on_message(self, msg) -> None:
        if isinstance(msg.payload, TofMeasurementFrame):
            self.frames.append(msg.payload)

    def close(self) -> None:
        pass


def test_run_nano_smcl_records_rows_and_publishes_the_console_pose(tmp_path):
    out = tmp_path / "nano.mcap"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with MockDrone(udp_port=0, cpx_port=None, pattern="tour", firmware="nano-smcl") as drone:
        cmd = [sys.executable, "-m", "groundstation", "run", "--uri", drone.crtp_uri,
               "--firmware", "nano-smcl", "-o", str(out), "--particles", "256",
               "--zenoh-listen", endpoint, "--name", "n1"]  # fmt: skip
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=env)  # fmt: skip
        client = zenoh.open(loopback_config(listen=[], connect=[endpoint]))
        got = Collector()
        try:
            sub = None

            def attached() -> bool:
                nonlocal sub
                if sub is None:
                    sub = client.declare_subscriber("cf/n1/**", got)
                return bool(got.on("cf/n1/status"))

            assert wait_for(attached, 20.0), "bridge not reachable"
            assert got.wait("cf/n1/onboard/pose", 3, timeout=20.0), "no console pose on Zenoh"
            time.sleep(RUN_S)
            proc.send_signal(signal.SIGINT)
            stdout, stderr = proc.communicate(timeout=40)
        finally:
            if proc.poll() is None:
                proc.kill()
            client.close()
        truth = {tick: ranges for tick, ranges in drone.persona.truth}
    assert proc.returncode == 0, stderr[-3000:]
    pose = json.loads(got.on("cf/n1/onboard/pose")[-1][2])
    assert pose["source"] == "console" and pose["frame"] == "map"

    # the recording gives the rows again; each holds one sensor cycle exactly as measured
    stages = session_stages()
    frames = _Frames()
    loop = CoreLoop([frames], SessionDecoder(), processors=stages.before_model)
    packets = list(iter_raw_packets(out, log_time_order=False))
    for pkt in packets:
        loop.process(pkt)
    loop.stop()
    span_s = (packets[-1].t_host_ns - packets[0].t_host_ns) / 1e9
    rate = len(frames.frames) / span_s
    assert 9.0 < rate < 13.5, (len(frames.frames), span_s)  # the app's 82 ms cycle: 12.2 Hz
    truth_rows = set(truth.values())
    intact = [f for f in frames.frames if tuple(f.ranges_mm) in truth_rows]
    assert len(intact) >= 0.95 * len(frames.frames), (len(intact), len(frames.frames))
