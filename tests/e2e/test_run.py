"""``groundstation run`` as a user starts it: a subprocess against the mock drone over real
cflib/UDP and CPX/TCP, watched through a plain zenoh subscriber on loopback."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections import Counter

import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader

from groundstation.evaluate import model_trajectory, recorded_trajectory
from groundstation.mock.drone import MockDrone
from groundstation.mock.sim.camera import CameraConfig
from groundstation.mock.sim.gap9 import Gap9Config
from groundstation.model_stage import ModelConfig
from groundstation.zenoh_bridge.config import loopback_config
from tests.zenoh_bridge.conftest import Collector, free_port, wait_for, wait_matched

pytestmark = pytest.mark.timeout(120)
FLYING = 1 << 4
PARTICLES = 512


def _start_run(drone: MockDrone, endpoint: str, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "groundstation", "run", "--uri", drone.crtp_uri,
           "--zenoh-listen", endpoint, "--name", "t1", "--particles", str(PARTICLES), *extra]  # fmt: skip
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def _stop(proc: subprocess.Popen, timeout: float = 40.0) -> tuple[int, str, str]:
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def test_run_publishes_poses_records_and_stops_on_ctrl_c(tmp_path):
    options = {
        "gap9": Gap9Config(mcl=True, particle_num=PARTICLES),
        "camera": CameraConfig(image_format="jpeg", width=160, height=120),
    }
    out_file = tmp_path / "run.mcap"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with MockDrone(
        udp_port=0, cpx_port=0, pattern="tour", sim_options=options, gap9_boot="link"
    ) as drone:
        host, port = drone.cpx_address
        proc = _start_run(drone, endpoint, "--wifi", f"{host}:{port}", "-o", str(out_file))
        client = zenoh.open(loopback_config(listen=[], connect=[endpoint]))
        got = Collector()
        try:
            assert wait_for(lambda: _declare(client, got), 20.0), "bridge not reachable"
            assert got.wait("cf/t1/pose", 1, timeout=25.0), "no model pose on Zenoh"
            t0 = time.monotonic()
            time.sleep(6.0)
            stamps = [t for t, *_ in got.on("cf/t1/pose") if t >= t0]
            code, out, err = _stop(proc)
        finally:
            if proc.poll() is None:
                proc.kill()
            client.close()
    assert code == 0, err[-3000:]
    # at least 5 Hz (repeats fill the gaps between model updates), no long gap
    assert len(stamps) >= 5 * 5
    assert max(b - a for a, b in zip(stamps, stamps[1:], strict=False)) < 0.35
    body = json.loads(got.on("cf/t1/pose")[-1][2])
    assert body["frame"] == "map" and all(math.isfinite(body[k]) for k in ("x", "y", "yaw"))
    assert got.on("cf/t1/odometry") and got.on("cf/t1/tof") and got.on("cf/t1/status")
    assert "wrote" in out and "drops and decode errors" in out
    with open(out_file, "rb") as f:
        reader = make_reader(f)
        counts = Counter(ch.topic for _, ch, _ in reader.iter_messages())
    assert counts["/model/pose"] > 10
    assert any(topic.startswith("/raw/") for topic in counts), counts
    # what the bridge computed live is what the model computes again from the raw packets
    live = recorded_trajectory(out_file)
    rerun = model_trajectory(out_file, ModelConfig(particle_num=PARTICLES))
    assert live is not None and len(live.tick_ms) == len(rerun.tick_ms) > 50
    assert (live.tick_ms == rerun.tick_ms).all()
    both = np.isfinite(live.model[:, 0]) & np.isfinite(rerun.model[:, 0])
    assert both.sum() > 0.9 * len(both)
    # x, y bit for bit; yaw went through a quaternion in the Foxglove pose
    assert (live.model[both, :2] == rerun.model[both, :2]).all()
    assert np.abs(live.model[both, 2] - rerun.model[both, 2]).max() < 1e-9


def _declare(client: zenoh.Session, got: Collector) -> bool:
    if getattr(got, "_sub", None) is None:
        got._sub = client.declare_subscriber("cf/t1/**", got)  # type: ignore[attr-defined]
    return bool(got.on("cf/t1/status") or got.on("cf/t1/odometry"))


def test_run_takes_zenoh_commands_refuses_a_wall_and_lands_on_ctrl_c():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with MockDrone(udp_port=0, cpx_port=None, seed=5) as drone:
        truth = drone.true_state()
        proc = _start_run(drone, endpoint, "--start-pose", str(truth.x), str(truth.y),
                          str(truth.yaw), "--no-model")  # fmt: skip
        client = zenoh.open(loopback_config(listen=[], connect=[endpoint]))
        got = Collector()
        try:
            assert wait_for(lambda: _declare(client, got), 20.0), "bridge not reachable"
            assert got.wait("cf/t1/odometry", 3, timeout=15.0)
            assert wait_matched(client, "cf/t1/cmd/takeoff")
            client.put("cf/t1/cmd/takeoff", json.dumps({"height": 0.5, "duration": 1.0}))
            assert got.wait("cf/t1/cmd/reply", 1, timeout=5.0)
            assert json.loads(got.on("cf/t1/cmd/reply")[0][2])["accepted"]
            assert wait_for(lambda: drone.supervisor_info() & FLYING, 5.0)
            assert wait_for(lambda: abs(drone.true_state().z - 0.5) < 0.05, 5.0)
            # a goto target far outside the map is refused, with a reason
            client.put("cf/t1/cmd/goto", json.dumps({"x": 100.0, "y": 0.0, "z": 0.5}))
            assert got.wait("cf/t1/cmd/reply", 2, timeout=5.0)
            reply = json.loads(got.on("cf/t1/cmd/reply")[1][2])
            assert not reply["accepted"] and reply.get("reason")
            code, out, err = _stop(proc)
        finally:
            if proc.poll() is None:
                proc.kill()
            client.close()
        assert code == 0, err[-3000:]
        assert "landed before closing the link" in out
        assert not drone.supervisor_info() & FLYING
        assert drone.true_state().z < 0.05
