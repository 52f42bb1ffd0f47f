"""SteeringController against a fake ``send`` that decodes every packet it is given."""

from __future__ import annotations

import math
import threading
import time

import pytest

from groundstation.steering import (
    Alignment,
    Geofence,
    Mode,
    Odometry,
    OdometryTracker,
    SteeringController,
)
from onboard_model.map import SemanticMap
from protocol.commander import (
    EmergencyStop,
    HlGoTo,
    HlLand,
    HlTakeoff,
    NotifySetpointStop,
    StopSetpoint,
    VelocityWorldSetpoint,
    decode_request,
)
from protocol.crtp import CrtpPacket

pytestmark = pytest.mark.timeout(30)


class FakeLink:
    """Captures (monotonic time, decoded command) for every packet sent."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.sent: list[tuple[float, object]] = []
        self.accept = True

    def send(self, raw: bytes) -> bool:
        cmd = decode_request(CrtpPacket.decode(raw))
        with self.lock:
            self.sent.append((time.monotonic(), cmd))
        return self.accept

    def of(self, kind: type) -> list[tuple[float, object]]:
        with self.lock:
            return [(t, c) for t, c in self.sent if isinstance(c, kind)]

    def kinds(self) -> list[type]:
        with self.lock:
            return [type(c) for _, c in self.sent]

    def clear(self) -> None:
        with self.lock:
            self.sent.clear()


class FakeState:
    def __init__(self, x: float = 0.0, y: float = 0.0, z: float = 0.0, yaw: float = 0.0):
        self.pose = (x, y, z, yaw)

    def __call__(self) -> Odometry:
        x, y, z, yaw = self.pose
        return Odometry(time.monotonic(), x, y, z, 0.0, 0.0, yaw)


@pytest.fixture
def link() -> FakeLink:
    return FakeLink()


@pytest.fixture
def state() -> FakeState:
    return FakeState()


@pytest.fixture
def ctl(link, state):
    c = SteeringController(link.send, state, stream_hz=20.0)
    c.start()
    yield c
    c.close()


def _fly(ctl: SteeringController, state: FakeState, link: FakeLink, z: float = 0.5) -> None:
    r = ctl.takeoff(z, 0.2)
    assert r.accepted, r.reason
    state.pose = (*state.pose[:2], z, state.pose[3])
    assert ctl.wait_until_done(r, 2.0)
    assert ctl.mode == Mode.HOLDING
    link.clear()


def _wait(cond, timeout: float = 3.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return bool(cond())


def test_takeoff_sends_hl_takeoff_and_goto_then_land(ctl, link, state):
    r = ctl.takeoff(0.6, 1.5)
    assert r.accepted
    ((_, takeoff),) = link.of(HlTakeoff)
    assert takeoff.height == pytest.approx(0.6) and takeoff.duration == pytest.approx(1.5)
    assert ctl.takeoff(0.6).accepted is False  # already flying
    state.pose = (0.0, 0.0, 0.6, 0.0)
    r = ctl.goto(1.0, 0.5, 0.7, 0.3, 2.0)
    assert r.accepted, r.reason
    ((_, goto),) = link.of(HlGoTo)
    assert (goto.x, goto.y, goto.z, goto.yaw, goto.duration) == pytest.approx(
        (1.0, 0.5, 0.7, 0.3, 2.0), abs=1e-6
    )
    assert not goto.relative
    r = ctl.land(1.0)
    assert r.accepted
    ((_, land),) = link.of(HlLand)
    assert land.height == 0.0 and land.duration == pytest.approx(1.0)
    assert ctl.mode == Mode.LANDING


def test_commands_refused_when_not_flying(ctl, link):
    for r in (ctl.goto(1, 1, 0.5), ctl.velocity(0.1, 0, 0, 0), ctl.land(), ctl.stop()):
        assert not r.accepted
        assert "not flying" in r.reason
    assert link.sent == []


def test_invalid_values_are_refused_with_a_reason(ctl, link, state):
    _fly(ctl, state, link)
    assert "finite" in ctl.goto(math.nan, 0, 0.5).reason
    assert "limit" in ctl.velocity(5.0, 0, 0, 0).reason
    assert "'for'" in ctl.velocity(0.1, 0, 0, 0, for_s=-1).reason
    assert "height" in ctl.takeoff(9.0).reason or "already" in ctl.takeoff(9.0).reason
    assert link.sent == []


def test_velocity_streams_at_least_10hz_and_ends_after_for_with_a_hold(ctl, link, state):
    _fly(ctl, state, link)
    t0 = time.monotonic()
    r = ctl.velocity(0.3, -0.2, 0.0, 0.5, for_s=0.8)
    assert r.accepted, r.reason
    assert _wait(lambda: link.of(HlGoTo), timeout=3.0)
    vel = link.of(VelocityWorldSetpoint)
    times = [t for t, _ in vel]
    # counted over the window the command was active
    window = times[-1] - times[0]
    assert window > 0.6
    assert (len(times) - 1) / window >= 10.0
    assert max(b - a for a, b in zip(times, times[1:], strict=False)) < 0.1
    _, sp = vel[0]
    assert (sp.vx, sp.vy, sp.vz) == pytest.approx((0.3, -0.2, 0.0), abs=1e-6)
    assert sp.yawrate == pytest.approx(math.degrees(0.5), rel=1e-5)  # deg/s on the wire
    # ended after its 'for' (not much later), then notify + go_to the current position
    t_end = link.of(NotifySetpointStop)[0][0]
    assert 0.75 <= t_end - t0 <= 1.0
    kinds = link.kinds()
    i = kinds.index(NotifySetpointStop)
    assert kinds[i + 1] is HlGoTo and VelocityWorldSetpoint not in kinds[i:]
    ((_, hold),) = link.of(HlGoTo)
    assert (hold.x, hold.y, hold.z) == pytest.approx(state.pose[:3], abs=1e-6)
    assert ctl.mode == Mode.HOLDING
    time.sleep(0.2)
    assert len(link.of(VelocityWorldSetpoint)) == len(vel)  # streaming really stopped


def test_heartbeats_keep_velocity_alive_and_silence_holds(ctl, link, state):
    _fly(ctl, state, link)
    assert ctl.velocity(0.2, 0, 0, 0, source="teleop").accepted
    for _ in range(6):  # 1.2 s of re-sends every 0.2 s
        time.sleep(0.2)
        assert ctl.velocity(0.2, 0, 0, 0, source="teleop").accepted
    assert not link.of(HlGoTo)  # still streaming
    assert ctl.mode == Mode.VELOCITY
    t_last = time.monotonic()
    assert _wait(lambda: link.of(HlGoTo), timeout=3.0)
    t_hold = link.of(NotifySetpointStop)[0][0]
    assert 1.0 <= t_hold - t_last <= 1.3
    assert not link.of(HlLand)
    assert "silent" in ctl.last_reason


def test_silence_of_a_land_on_silence_source_lands(ctl, link, state):
    _fly(ctl, state, link)
    assert ctl.velocity(0.2, 0, 0, 0, source="zenoh", on_silence="land").accepted
    assert _wait(lambda: link.of(HlLand), timeout=3.0)
    assert not link.of(HlGoTo)
    assert ctl.mode == Mode.LANDING
    assert "operator lost" in ctl.last_reason


def test_operator_loss_lands_and_stops_the_stream(ctl, link, state):
    _fly(ctl, state, link)
    assert ctl.velocity(0.2, 0.1, 0, 0).accepted
    time.sleep(0.2)
    r = ctl.operator_lost("terminal lost")
    assert r.accepted and "terminal lost" in r.reason
    kinds = link.kinds()
    i = kinds.index(NotifySetpointStop)
    assert kinds[i + 1] is HlLand
    n = len(link.of(VelocityWorldSetpoint))
    time.sleep(0.2)
    assert len(link.of(VelocityWorldSetpoint)) == n


def test_operator_loss_on_the_ground_sends_nothing(ctl, link):
    r = ctl.operator_lost("exit")
    assert not r.accepted
    assert link.sent == []


def test_operator_loss_lands_when_only_the_height_says_flying(link):
    # a fresh controller (e.g. a restarted teleop) facing a drone already in the air
    c = SteeringController(link.send, FakeState(z=0.8))
    assert c.operator_lost("exit").accepted
    assert link.kinds() == [HlLand]


def test_emergency_preempts_streaming_and_latches(ctl, link, state):
    _fly(ctl, state, link)
    assert ctl.velocity(0.2, 0, 0, 0, for_s=5.0).accepted
    time.sleep(0.15)
    # Hold the controller's lock as a long-running command would: e-stop must not wait.
    results = []
    with ctl._lock:
        t = threading.Thread(target=lambda: results.append(ctl.emergency("test")))
        t.start()
        # the packets are out while the lock is still held elsewhere
        assert _wait(lambda: link.of(StopSetpoint), timeout=1.0)
        assert isinstance(link.sent[-2][1], EmergencyStop)
        assert isinstance(link.sent[-1][1], StopSetpoint)
    t.join(1.0)
    assert results and results[0].accepted
    n = len(link.sent)
    time.sleep(0.2)
    assert len(link.sent) == n  # nothing after the stop
    assert ctl.mode == Mode.EMERGENCY
    for r in (ctl.takeoff(0.5), ctl.stop(), ctl.land(), ctl.velocity(0.1, 0, 0, 0)):
        assert not r.accepted and "emergency" in r.reason
    assert ctl.emergency().accepted


def test_stop_holds_current_position(ctl, link, state):
    _fly(ctl, state, link)
    assert ctl.velocity(0.3, 0, 0, 0).accepted
    state.pose = (0.4, 0.1, 0.5, 0.2)
    r = ctl.stop()
    assert r.accepted
    ((_, hold),) = link.of(HlGoTo)
    assert (hold.x, hold.y, hold.z, hold.yaw) == pytest.approx((0.4, 0.1, 0.5, 0.2), abs=1e-6)


def test_odometry_tracker_converts_degrees():
    from groundstation.messages import Decoded
    from groundstation.packets import Link
    from protocol.log import LogData

    tr = OdometryTracker()
    names = tuple(f"stateEstimate.{n}" for n in ("x", "y", "z", "roll", "pitch", "yaw"))
    tr.on_message(Decoded(0, Link.CRTP, LogData(1, 10, names, (1.0, 2.0, 0.5, 10.0, -5.0, 90.0))))
    o = tr.latest()
    assert (o.x, o.y, o.z) == (1.0, 2.0, 0.5)
    assert o.yaw == pytest.approx(math.pi / 2)
    assert o.roll == pytest.approx(math.radians(10.0))


# geofence ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def lab() -> SemanticMap:
    return SemanticMap.lab()


def _free_point(m: SemanticMap, fence: Geofence) -> tuple[float, float]:
    x0, y0, x1, y1 = m.bounds
    for fx in (0.5, 0.45, 0.55, 0.4, 0.6, 0.3, 0.7):
        for fy in (0.5, 0.45, 0.55, 0.4, 0.6, 0.3, 0.7):
            p = (x0 + fx * (x1 - x0), y0 + fy * (y1 - y0))
            if fence.check(*p) is None:
                return p
    raise AssertionError("no free point found")


def _wall_point(m: SemanticMap, near: tuple[float, float]) -> tuple[float, float]:
    """The first occupied cell walking +x from a free point: a wall of the map."""
    x, y = near
    x1 = m.bounds[2]
    while x < x1:
        x += m.resolution / 2
        if not m.is_free(x, y):
            return x + m.resolution / 4, y
    raise AssertionError("no wall found")


def test_geofence_checks_bounds_walls_and_margin(lab):
    fence = Geofence(lab, margin_m=0.2)
    p = _free_point(lab, fence)
    wall = _wall_point(lab, p)
    assert not lab.is_free(*wall)  # independent check against the map itself
    assert "obstacle or wall" in fence.check(*wall)
    x0, y0, x1, y1 = lab.bounds
    assert "outside the map bounds" in fence.check(x1 + 1.0, (y0 + y1) / 2)
    assert "outside the map bounds" in fence.check(x0 + 0.1, (y0 + y1) / 2)
    near_wall = (wall[0] - 0.1, wall[1])
    if lab.is_free(*near_wall):
        assert "within" in fence.check(*near_wall)
    assert "height" in fence.check(*p, 5.0)
    assert fence.check(*p, 0.5) is None


def test_goto_refused_in_a_wall_and_outside_the_bounds(link, lab):
    fence = Geofence(lab, margin_m=0.2)
    start = _free_point(lab, fence)
    wall = _wall_point(lab, start)
    state = FakeState()
    c = SteeringController(link.send, state, geofence=fence,
                           alignment=Alignment.from_start_pose(*start, 0.0))  # fmt: skip
    _fly(c, state, link)
    # targets in the odometry frame: the start pose is the odometry origin
    r = c.goto(wall[0] - start[0], wall[1] - start[1], 0.5)
    assert not r.accepted and "geofence" in r.reason and "wall" in r.reason
    r = c.goto(lab.bounds[2] + 2.0, 0.0, 0.5, frame="map")
    assert not r.accepted and "outside the map bounds" in r.reason
    assert link.of(HlGoTo) == []
    # a small free move is accepted, in map coordinates too
    r = c.goto(start[0] + 0.05, start[1], 0.5, frame="map")
    assert r.accepted, r.reason
    ((_, g),) = link.of(HlGoTo)
    assert (g.x, g.y) == pytest.approx((0.05, 0.0), abs=1e-5)


def test_goto_refused_without_an_alignment_when_fenced(link, lab):
    state = FakeState()
    c = SteeringController(link.send, state, geofence=Geofence(lab))
    _fly(c, state, link)
    r = c.goto(0.1, 0.0, 0.5)
    assert not r.accepted and "unknown" in r.reason


def test_alignment_round_trip():
    a = Alignment.from_poses((2.0, 1.0, 0.5), (0.3, -0.2, 0.1))
    mx, my = a.to_map(0.3, -0.2)
    assert (mx, my) == pytest.approx((2.0, 1.0))
    assert a.to_odom(mx, my) == pytest.approx((0.3, -0.2))
    assert a.theta == pytest.approx(0.4)


def test_velocity_toward_a_wall_is_ended_by_the_fence(link, lab):
    fence = Geofence(lab, margin_m=0.2)
    start = _free_point(lab, fence)
    wall = _wall_point(lab, start)
    # put the drone 0.35 m before the wall, flying at it at 1 m/s: 0.5 s lookahead trips
    state = FakeState(x=wall[0] - start[0] - 0.45, y=0.0)
    c = SteeringController(link.send, state, geofence=fence,
                           alignment=Alignment.from_start_pose(*start, 0.0))  # fmt: skip
    c.start()
    try:
        _fly(c, state, link)
        assert c.velocity(1.0, 0.0, 0.0, 0.0, for_s=5.0).accepted
        assert _wait(lambda: link.of(HlGoTo), timeout=2.0)
        assert "geofence" in c.last_reason
    finally:
        c.close()


def test_a_dead_link_refuses_instead_of_pretending(link, state):
    c = SteeringController(link.send, state)
    link.accept = False
    r = c.takeoff(0.5)
    assert not r.accepted and "link" in r.reason
    assert c.mode == Mode.LANDED
    link.accept = True
    _fly(c, state, link)
    link.accept = False
    r = c.goto(0.2, 0.0, 0.5)
    assert not r.accepted and "link" in r.reason
    r = c.operator_lost("exit")
    assert not r.accepted and "link" in r.reason
    assert link.of(HlLand)  # it was still tried


def test_map_aligner_waits_for_a_converged_model(link):
    import numpy as np

    from groundstation.messages import Decoded, ModelParticles, ModelPose
    from groundstation.packets import Link
    from groundstation.steering import MapAligner, particle_spread

    state = FakeState(x=0.5, y=0.0, yaw=0.0)
    c = SteeringController(link.send, state)
    aligner = MapAligner(c, state, max_spread_m=0.3)
    rng = np.random.default_rng(1)

    def feed(payload):
        aligner.on_message(Decoded(0, Link.CRTP, payload))

    spread = np.column_stack([rng.uniform(-5, 5, (500, 2)), np.zeros(500), np.ones(500)])
    assert particle_spread(spread) > 2.0
    feed(ModelParticles(spread))
    feed(ModelPose(3.0, 1.0, math.pi / 2, "predict"))
    assert c.alignment is None  # not converged: the fence keeps refusing
    tight = np.column_stack([rng.normal(3.0, 0.05, (500, 2)), np.zeros(500), np.ones(500)])
    feed(ModelParticles(tight))
    feed(ModelPose(3.0, 1.0, math.pi / 2, "predict"))
    a = c.alignment
    assert a is not None and aligner.updates == 1
    # the odometry pose (0.5, 0, yaw 0) maps onto the model's (3, 1, pi/2)
    assert a.to_map(0.5, 0.0) == pytest.approx((3.0, 1.0))
    assert a.theta == pytest.approx(math.pi / 2)


def test_velocity_inside_the_margin_may_fly_away_from_the_wall(link, lab):
    fence = Geofence(lab, margin_m=0.2)
    start = _free_point(lab, fence)
    wall = _wall_point(lab, start)
    # 0.1 m from the wall: inside the margin; flying away (-x) must not be stopped
    state = FakeState(x=wall[0] - start[0] - 0.1 - lab.resolution, y=0.0)
    c = SteeringController(link.send, state, geofence=fence,
                           alignment=Alignment.from_start_pose(*start, 0.0))  # fmt: skip
    c.start()
    try:
        state.pose = (state.pose[0], 0.0, 0.5, 0.0)
        c._mode = Mode.HOLDING  # as if it had flown there
        assert c.velocity(-0.3, 0.0, 0.0, 0.0, for_s=0.5).accepted
        time.sleep(0.3)
        assert c.mode == Mode.VELOCITY and not link.of(HlGoTo)
        # but into the wall it is stopped
        assert c.velocity(1.0, 0.0, 0.0, 0.0, for_s=2.0).accepted
        assert _wait(lambda: link.of(HlGoTo), timeout=2.0)
        assert "geofence" in c.last_reason
    finally:
        c.close()
