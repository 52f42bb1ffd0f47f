"""Zenoh commands fly the mock drone through a real RadioLink (cflib over UDP loopback).

The chain under test: zenoh client -> ZenohCommandServer -> SteeringController ->
RadioLink.send -> cflib -> MockDrone; and back: log data -> CoreLoop -> ZenohPublisher
(odometry) and OdometryTracker (the controller's state source).
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
import zenoh

from groundstation.core import CoreLoop
from groundstation.links.radio import RadioLink
from groundstation.mock.drone import MockDrone
from groundstation.steering import Alignment, Geofence, Mode, OdometryTracker, SteeringController
from groundstation.zenoh_bridge.commands import ZenohCommandServer
from groundstation.zenoh_bridge.config import loopback_config
from groundstation.zenoh_bridge.publisher import ZenohPublisher
from tests.mock.conftest import fast_options
from tests.zenoh_bridge.conftest import Collector, free_port, wait_for, wait_matched

pytestmark = pytest.mark.timeout(90)
FLYING = 1 << 4


def _safe_direction(drone: MockDrone, distance: float) -> tuple[float, float]:
    """An odometry-frame unit direction with free space for ``distance`` + 0.4 m."""
    truth = drone.true_state()
    c, s = math.cos(truth.yaw), math.sin(truth.yaw)
    for dx, dy in ((1, 0), (0, 1), (-1, 0), (0, -1)):
        ok = True
        for d in np.linspace(0, distance + 0.4, 30):
            wx = truth.x + d * (c * dx - s * dy)
            wy = truth.y + d * (s * dx + c * dy)
            for ox, oy in ((0.25, 0), (-0.25, 0), (0, 0.25), (0, -0.25), (0, 0)):
                ok &= bool(drone.map.is_free(wx + ox, wy + oy))
        if ok:
            return float(dx), float(dy)
    raise AssertionError("no free direction around the start pose")


class Rig:
    def __init__(self) -> None:
        self.drone = MockDrone(udp_port=0, cpx_port=None, seed=3, sim_options=fast_options())
        self.drone.start()
        truth = self.drone.true_state()
        self.start = (truth.x, truth.y, truth.yaw)
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.bridge = zenoh.open(loopback_config(listen=[endpoint]))
        self.client = zenoh.open(loopback_config(listen=[], connect=[endpoint]))
        self.tracker = OdometryTracker()
        self.link: RadioLink | None = None
        self.publisher = ZenohPublisher(self.bridge, "cf",
                                        connected=lambda: bool(self.link and self.link.stats.connected))  # fmt: skip
        self.core = CoreLoop(sinks=[self.tracker, self.publisher])
        self.core.start()
        self.link = RadioLink(self.drone.crtp_uri, self.core.push, connect_timeout=10.0,
                              reconnect=False)  # fmt: skip
        self.link.start()
        assert self.link.wait_connected(15.0), f"no link: {self.link.stats.last_error}"
        self.steering = SteeringController(
            self.link.send, self.tracker.latest,
            geofence=Geofence(self.drone.map, margin_m=0.15),
            alignment=Alignment.from_start_pose(*self.start),
        ).start()  # fmt: skip
        self.server = ZenohCommandServer(self.bridge, self.steering, "cf")
        self.got = Collector()
        self.sub = self.client.declare_subscriber("cf/cf/**", self.got)
        assert wait_matched(self.bridge, "cf/cf/cmd/reply")
        assert wait_matched(self.client, "cf/cf/cmd/takeoff")
        assert self.got.wait("cf/cf/odometry", 3, timeout=5.0), "no odometry over zenoh"

    def command(self, name: str, body: dict | None = None) -> dict:
        n = len(self.got.on("cf/cf/cmd/reply"))
        self.client.put(f"cf/cf/cmd/{name}", json.dumps(body or {}).encode())
        assert self.got.wait("cf/cf/cmd/reply", n + 1, timeout=3.0), f"no reply to {name}"
        return self.got.json("cf/cf/cmd/reply")[n]

    def odometry_since(self, t: float) -> list[dict]:
        return [json.loads(p) for ts, _, p, _, _ in self.got.on("cf/cf/odometry") if ts >= t]

    def close(self) -> None:
        for step in (self.sub.undeclare, self.server.close, self.steering.close,
                     lambda: self.link.stop(3.0), lambda: self.core.stop(2.0),
                     self.client.close, self.bridge.close, self.drone.stop):  # fmt: skip
            try:
                step()
            except Exception:  # noqa: BLE001 - tear down everything that can be
                pass


@pytest.fixture
def rig():
    r = Rig()
    try:
        yield r
    finally:
        r.close()


def _settled(rig: Rig, seconds: float = 0.3) -> list[dict]:
    t = time.monotonic()
    time.sleep(seconds)
    samples = rig.odometry_since(t)
    assert samples, "odometry stopped"
    return samples


def test_zenoh_takeoff_goto_land_fly_the_mock(rig):
    r = rig.command("takeoff", {"height": 0.5, "duration": 1.5})
    assert r["accepted"], r["reason"]
    assert wait_for(lambda: rig.drone.supervisor_info() & FLYING, 2.0)
    time.sleep(1.8)
    for d in _settled(rig):
        assert d["z"] == pytest.approx(0.5, abs=0.05)
        assert math.hypot(d["x"], d["y"]) < 0.05
    # into a wall of the lab map (in map coordinates): refused, nothing flies
    wall = None
    x, y, yaw = rig.start
    for k in range(1, 400):
        px, py = x + 0.025 * k * math.cos(yaw), y + 0.025 * k * math.sin(yaw)
        if not rig.drone.map.is_free(px, py):
            wall = (px, py)
            break
    assert wall is not None
    r = rig.command("goto", {"x": wall[0], "y": wall[1], "z": 0.5, "frame": "map"})
    assert not r["accepted"] and "geofence" in r["reason"]
    # a free target 0.6 m away, in the odometry frame
    dx, dy = _safe_direction(rig.drone, 0.6)
    target = (0.6 * dx, 0.6 * dy)
    r = rig.command("goto", {"x": target[0], "y": target[1], "z": 0.6, "duration": 2.0})
    assert r["accepted"], r["reason"]
    time.sleep(2.4)
    for d in _settled(rig):
        assert d["x"] == pytest.approx(target[0], abs=0.06)
        assert d["y"] == pytest.approx(target[1], abs=0.06)
        assert d["z"] == pytest.approx(0.6, abs=0.05)
    truth = rig.drone.true_state()
    assert truth.z == pytest.approx(0.6, abs=0.05)
    r = rig.command("land", {"duration": 1.5})
    assert r["accepted"], r["reason"]
    assert wait_for(lambda: not rig.drone.supervisor_info() & FLYING, 4.0)
    assert wait_for(lambda: rig.steering.mode == Mode.LANDED, 3.0)
    assert _settled(rig)[-1]["z"] < 0.05
    assert rig.drone.true_state().z < 0.05
    assert not rig.drone.supervisor_info() & (1 << 6)  # never locked


def test_zenoh_velocity_streams_then_operator_silence_lands_the_mock(rig):
    assert rig.command("takeoff", {"height": 0.4, "duration": 1.0})["accepted"]
    time.sleep(1.4)
    dx, dy = _safe_direction(rig.drone, 0.5)
    t0 = time.monotonic()
    for _ in range(8):  # heartbeat: the remote operator re-sends every 0.2 s for 1.6 s
        r = rig.command("velocity", {"vx": 0.25 * dx, "vy": 0.25 * dy})
        assert r["accepted"], r["reason"]
        time.sleep(0.2)
    moving = rig.odometry_since(t0)
    assert moving[-1]["x"] * dx + moving[-1]["y"] * dy > 0.2  # it flew that way
    assert rig.steering.mode == Mode.VELOCITY
    # the operator goes silent: after 1 s the drone lands (and does not lock)
    assert wait_for(lambda: rig.steering.mode == Mode.LANDING, 2.0)
    assert wait_for(lambda: not rig.drone.supervisor_info() & FLYING, 5.0)
    assert rig.drone.true_state().z < 0.05
    assert not rig.drone.supervisor_info() & (1 << 6)


def test_operator_lost_lands_the_mock_and_emergency_stops_it(rig):
    assert rig.command("takeoff", {"height": 0.5, "duration": 1.0})["accepted"]
    time.sleep(1.3)
    assert rig.drone.supervisor_info() & FLYING
    r = rig.steering.operator_lost("test: process exit")
    assert r.accepted
    assert wait_for(lambda: not rig.drone.supervisor_info() & FLYING, 5.0)
    assert rig.drone.true_state().z < 0.05
    # and an emergency stop latches the mock's supervisor
    assert rig.command("emergency")["accepted"]
    assert wait_for(lambda: rig.drone.supervisor_info() & (1 << 6), 2.0)


def test_zenoh_bridge_on_a_session_flies_and_lands_on_close():
    from groundstation.session import Session, SessionConfig
    from groundstation.zenoh_bridge.commands import ZenohBridge

    drone = MockDrone(udp_port=0, cpx_port=None, seed=4, sim_options=fast_options())
    drone.start()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session: Session | None = None
    bridge = ZenohBridge(
        loopback_config(listen=[endpoint]),
        lambda raw: session is not None and session.radio is not None and session.radio.send(raw),
        name="s1",
        semantic_map=drone.map,
        start_pose=(drone.true_state().x, drone.true_state().y, drone.true_state().yaw),
        connected=lambda: bool(session and session.radio and session.radio.stats.connected),
    )  # fmt: skip
    client = zenoh.open(loopback_config(listen=[], connect=[endpoint]))
    got = Collector()
    try:
        session = Session(SessionConfig(uri=drone.crtp_uri), sinks=bridge.sinks)
        session.start()
        bridge.start()
        sub = client.declare_subscriber("cf/s1/**", got)
        assert session.radio.wait_connected(15.0)
        assert got.wait("cf/s1/odometry", 3, timeout=5.0)
        assert got.wait("cf/s1/status", 1, timeout=5.0)
        assert wait_matched(client, "cf/s1/cmd/takeoff")
        client.put("cf/s1/cmd/takeoff", json.dumps({"height": 0.5, "duration": 1.0}))
        assert got.wait("cf/s1/cmd/reply", 1, timeout=3.0)
        assert got.json("cf/s1/cmd/reply")[0]["accepted"]
        assert wait_for(lambda: drone.supervisor_info() & FLYING, 3.0)
        time.sleep(1.2)
        assert drone.true_state().z == pytest.approx(0.5, abs=0.05)
        result = bridge.close()  # the run command's exit path: lands before the radio closes
        assert result is not None and result.accepted
        assert not drone.supervisor_info() & FLYING
        assert drone.true_state().z < 0.05
        sub.undeclare()
    finally:
        bridge.close(land=False)  # idempotent: a no-op after the close above
        if session is not None:
            session.stop()
        client.close()
        drone.stop()
