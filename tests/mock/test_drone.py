"""The whole mock drone (simulator + servers + stepping thread) flown by real cflib."""

from __future__ import annotations

import math
import struct
import threading
import time

import numpy as np
import pytest
from cflib.crazyflie.log import LogConfig

from groundstation.mock.drone import MockDrone
from groundstation.mock.sim.tof import TofConfig
from protocol.appchannel import Reassembler
from protocol.spi import ResultsFrame, TimestampFrame, TofMeasurementFrame, decode_frame
from tests.mock.conftest import close_cflib, fast_options, open_cflib, wait_for

STATE_VARS = tuple(
    f"stateEstimate.{n}" for n in ("x", "y", "z", "roll", "pitch", "yaw", "vx", "vy")
)


class StateLog:
    """stateEstimate logged by cflib at 100 Hz in two blocks (26-byte payload limit)."""

    def __init__(self, cf) -> None:
        self.samples: list[tuple[float, int, dict]] = []
        self.raw: list[tuple[str, int]] = []  # (block name, stamp) of every packet cflib got
        self._lock = threading.Lock()
        self._partial: dict[int, dict] = {}
        self.confs = []
        for i, names in enumerate((STATE_VARS[:6], STATE_VARS[6:] + ("stateEstimate.vz",))):
            conf = LogConfig(f"state{i}", period_in_ms=10)
            for name in names:
                conf.add_variable(name, "float")
            conf.data_received_cb.add_callback(self._on_data)
            cf.log.add_config(conf)
            self.confs.append(conf)
        for conf in self.confs:
            conf.start()

    def _on_data(self, timestamp: int, data: dict, conf) -> None:
        with self._lock:
            self.raw.append((conf.name, timestamp))
            merged = self._partial.setdefault(timestamp, {})
            merged.update(data)
            if len(merged) == len(STATE_VARS) + 1:
                del self._partial[timestamp]
                self.samples.append((time.monotonic(), timestamp, merged))
            for stale in [t for t in self._partial if t < timestamp - 100]:
                del self._partial[stale]

    def latest(self) -> dict:
        with self._lock:
            return dict(self.samples[-1][2])

    def since(self, t_host: float) -> list[dict]:
        with self._lock:
            return [d for t, _, d in self.samples if t >= t_host]

    def stop(self) -> None:
        for conf in self.confs:
            conf.stop()


def _safe_direction(drone: MockDrone, distance: float) -> tuple[float, float]:
    """An odometry-frame direction in which the drone can fly ``distance`` without a wall."""
    truth = drone.true_state()
    for dx, dy in ((1, 0), (0, 1), (-1, 0), (0, -1)):
        ok = True
        for s in np.linspace(0, distance + 0.4, 30):
            c, sn = math.cos(truth.yaw), math.sin(truth.yaw)
            wx = truth.x + s * (c * dx - sn * dy)
            wy = truth.y + s * (sn * dx + c * dy)
            for ox, oy in ((0.2, 0), (-0.2, 0), (0, 0.2), (0, -0.2), (0, 0)):
                ok &= bool(drone.map.is_free(wx + ox, wy + oy))
        if ok:
            return float(dx), float(dy)
    raise AssertionError("no free direction around the start pose")


@pytest.fixture
def drone():
    with MockDrone(udp_port=0, cpx_port=None, seed=1, sim_options=fast_options()) as d:
        yield d


def test_log_state_estimate_at_100hz_with_monotonic_timestamps(drone):
    scf = open_cflib(drone.crtp_uri)
    try:
        state = StateLog(scf.cf)
        assert wait_for(lambda: len(state.samples) >= 100, timeout=5)
        state.stop()
    finally:
        close_cflib(scf)
    stamps = [ts for _, ts, _ in state.samples]
    gaps = np.diff(stamps)
    assert (gaps > 0).all()
    assert np.median(gaps) == 10
    host = np.array([t for t, _, _ in state.samples])
    assert 70 <= (len(host) - 1) / (host[-1] - host[0]) <= 130  # about 100 Hz in host time
    est = drone.state_estimate()
    last = state.samples[-1][2]
    assert last["stateEstimate.z"] == pytest.approx(est.z, abs=0.01)  # on the floor


def test_high_level_takeoff_go_to_land_follows_the_commands(drone):
    scf = open_cflib(drone.crtp_uri)
    try:
        cf = scf.cf
        state = StateLog(cf)
        assert wait_for(lambda: state.samples, timeout=10)
        dx, dy = _safe_direction(drone, 0.6)
        hl = cf.high_level_commander
        hl.takeoff(0.5, 1.5)
        time.sleep(2.0)
        t_hold = time.monotonic()
        time.sleep(0.3)
        hold = state.since(t_hold)
        assert hold and all(abs(d["stateEstimate.z"] - 0.5) < 0.05 for d in hold)
        assert all(
            abs(d["stateEstimate.x"]) < 0.05 and abs(d["stateEstimate.y"]) < 0.05 for d in hold
        )
        assert drone.supervisor_info() & 1 << 4  # isFlying
        # cflib's supervisor reads it (each read waits 0.2 s at most and then answers 0, so
        # a loaded machine gets another try)
        assert wait_for(lambda: cf.supervisor.read_bitfield() & 0b11000 == 0b11000, timeout=2)
        assert cf.supervisor.is_flying and cf.supervisor.can_fly and not cf.supervisor.is_locked
        target = (0.6 * dx, 0.6 * dy)
        hl.go_to(target[0], target[1], 0.5, 0.0, 2.0)
        time.sleep(0.9)
        mid = state.latest()  # halfway: on its way, not there yet
        assert 0.1 < math.hypot(mid["stateEstimate.x"], mid["stateEstimate.y"]) < 0.5
        time.sleep(1.6)
        t_hold = time.monotonic()
        time.sleep(0.3)
        hold = state.since(t_hold)
        assert hold
        for d in hold:
            assert abs(d["stateEstimate.x"] - target[0]) < 0.05
            assert abs(d["stateEstimate.y"] - target[1]) < 0.05
            assert abs(d["stateEstimate.z"] - 0.5) < 0.05
        hl.land(0.0, 1.5)
        assert wait_for(lambda: not drone.supervisor_info() & 1 << 4, timeout=4)
        time.sleep(0.2)
        assert state.latest()["stateEstimate.z"] < 0.05
        state.stop()
    finally:
        close_cflib(scf)
    assert drone.true_state().z < 0.05


def test_streamed_velocity_that_stops_levels_out_after_half_a_second(drone):
    scf = open_cflib(drone.crtp_uri)
    try:
        cf = scf.cf
        state = StateLog(cf)
        # both blocks started and merging (slow on a loaded machine) before the timed part
        assert wait_for(lambda: len(state.samples) > 5, timeout=10.0), state.raw[-5:]
        dx, dy = _safe_direction(drone, 0.8)
        cf.high_level_commander.takeoff(0.4, 1.0)
        time.sleep(1.5)
        for _ in range(12):  # 0.6 s of 0.4 m/s at 20 Hz
            cf.commander.send_velocity_world_setpoint(0.4 * dx, 0.4 * dy, 0.0, 0.0)
            time.sleep(0.05)
        t_last = time.monotonic()
        moving = state.latest()
        z_before = moving["stateEstimate.z"]
        assert moving["stateEstimate.vx"] * dx + moving["stateEstimate.vy"] * dy > 0.2
        time.sleep(0.35)  # still inside the 500 ms: the last setpoint holds
        still_going = state.latest()
        assert still_going["stateEstimate.vx"] * dx + still_going["stateEstimate.vy"] * dy > 0.2
        speed_before = math.hypot(still_going["stateEstimate.vx"], still_going["stateEstimate.vy"])
        time.sleep(0.6)
        late = state.since(t_last + 0.65)  # past the 500 ms watchdog
        assert len(late) > 10
        speeds = [math.hypot(d["stateEstimate.vx"], d["stateEstimate.vy"]) for d in late]
        for d in late:  # level: no attitude, height kept; x/y free, so it coasts on drag
            assert abs(d["stateEstimate.roll"]) < 1.0 and abs(d["stateEstimate.pitch"]) < 1.0
            assert abs(d["stateEstimate.z"] - z_before) < 0.05
        assert speeds[-1] < speeds[0] < speed_before
        info = drone.supervisor_info()
        assert info & 1 << 4 and not info & 1 << 6  # flying, not locked
        # 2 s without a setpoint: the firmware locks (motors off, reboot required)
        assert wait_for(lambda: drone.supervisor_info() & 1 << 6, timeout=2.0)
        assert time.monotonic() - t_last >= 1.9
        state.stop()
    finally:
        close_cflib(scf)


def _expected_ranges(drone: MockDrone, pose) -> np.ndarray:
    """An independent ray cast from the true pose: march each ray on the map in 5 mm steps,
    take the depth along the sensor axis, clip to the floor/ceiling planes and the limits."""
    tof = drone.sim.tof
    cfg = tof.config
    x, y, z, yaw = pose
    angles = tof.angles
    out = []
    rays = [("F", h, angles[7 - v]) for v in range(8) for h in range(8)]
    rays += [(s, h, angles[3]) for s in ("R", "B", "L") for h in range(8)]
    for sensor, h, elevation in rays:
        ox, oy, mount = tof.origins[sensor]
        sx = x + math.cos(yaw) * ox - math.sin(yaw) * oy
        sy = y + math.sin(yaw) * ox + math.cos(yaw) * oy
        heading = yaw + mount + angles[h]
        steps = np.arange(1, int(5.0 / 0.005)) * 0.005
        free = np.asarray(
            drone.map.is_free(sx + steps * math.cos(heading), sy + steps * math.sin(heading))
        )
        dist = float(steps[np.argmin(free)]) if not free.all() else math.inf
        depth = dist * math.cos(angles[h])
        if elevation < 0:
            depth = min(depth, z / math.tan(-elevation))
        elif elevation > 0:
            depth = min(depth, (cfg.ceiling_m - z) / math.tan(elevation))
        mm = round(depth * 1000) if math.isfinite(depth) else 0
        out.append(mm if cfg.min_range_m * 1000 <= mm <= cfg.max_range_m * 1000 else 0)
    return np.array(out)


def test_app_channel_carries_tof_frames_at_15hz_matching_the_true_pose():
    options = fast_options(tof=TofConfig.ideal())
    with MockDrone(udp_port=0, cpx_port=None, pattern="hover", sim_options=options) as drone:
        scf = open_cflib(drone.crtp_uri)
        frames: list[tuple[float, object]] = []
        reassembler = Reassembler()
        lock = threading.Lock()

        def on_packet(data: bytes) -> None:
            now = time.monotonic()
            with lock:
                for message in reassembler.push(bytes(data), now):
                    frames.append((now, decode_frame(message)))

        try:
            scf.cf.appchannel.packet_received.add_callback(on_packet)
            time.sleep(2.2)
        finally:
            close_cflib(scf)
        tof = [(t, f) for t, f in frames if isinstance(f, TofMeasurementFrame)]
        results = [f for _, f in frames if isinstance(f, ResultsFrame)]
        assert 8 <= len(results) <= 13  # the GAP9's RESULTS at 5 Hz, forwarded too
        stamps = [f for _, f in frames if isinstance(f, TimestampFrame)]
        assert reassembler.stats.expired == 0
        assert 1 <= len(stamps) <= 3  # TIMESTAMP forwarded at most once a second
        ticks = np.array([f.tick_ms for _, f in tof])
        assert 30 <= len(tof) <= 35
        assert set(np.diff(ticks)) <= {66, 67}  # 15 Hz of STM32 time
        host = np.array([t for t, _ in tof])
        assert (len(host) - 1) / (host[-1] - host[0]) == pytest.approx(15.0, rel=0.1)
        checked = 0
        for _, frame in tof[-10:]:
            pose = drone.true_pose_at_tick(frame.tick_ms)
            assert pose is not None
            expected = _expected_ranges(drone, pose)
            got = np.array(frame.ranges_mm)
            close = np.abs(got - expected) <= 30 + 0.01 * expected
            assert close.mean() >= 0.9, (got, expected)
            checked += 1
        assert checked == 10
        assert np.count_nonzero(got) > 20  # it sees walls, not only nothing


def test_malformed_setpoint_reboots_the_mock_and_the_link_continues(drone):
    scf = open_cflib(drone.crtp_uri)
    try:
        cf = scf.cf
        state = StateLog(cf)
        assert wait_for(lambda: len(state.samples) > 10 and state.samples[-1][1] > 1000, timeout=10)
        tick_before = state.samples[-1][1]
        from cflib.crtp.crtpstack import CRTPPacket

        packet = CRTPPacket()
        packet.set_header(7, 0)
        packet.data = struct.pack("<Bfff", 8, 0.0, 0.0, 0.0)  # velocityWorld, 4 bytes short
        cf.send_packet(packet)
        assert wait_for(lambda: drone.crtp.stats.reboots == 1, timeout=2)
        n = len(state.samples)
        time.sleep(0.3)
        assert len(state.samples) <= n + 1  # log blocks are gone with the reboot (one in flight)
        assert drone.sim.stm32_tick_ms() < tick_before  # the STM32 tick restarted at 0
        assert cf.param.get_value("deck.bcAI") == "1"  # the link still works
    finally:
        close_cflib(scf)


def test_hil_frames_sent_up_replace_the_stm32_frames_at_the_gap9(drone):
    from protocol.appchannel import Fragmenter
    from protocol.spi import Odometry

    scf = open_cflib(drone.crtp_uri)
    try:
        fragmenter = Fragmenter()
        gap9 = drone.sim.gap9
        own_before = gap9.tof_frames
        sent = 0
        for k in range(10):
            for frame in (
                TimestampFrame(7_000_000 + 10 * k).encode(),
                TofMeasurementFrame(
                    7_000_000 + 10 * k, Odometry(0, 0, 0.3, 0, 0, 0), (1500,) * 88
                ).encode(),
            ):
                for fragment in fragmenter.fragment(frame):
                    scf.cf.appchannel.send_packet(fragment)
                sent += 1
            time.sleep(0.03)
        assert wait_for(lambda: drone.schedule.injected_frames == sent, timeout=5)
        # while injected frames keep coming the GAP9 ignores the STM32's own TIMESTAMPs
        assert gap9.sync_tick_ms == 7_000_090
        tof_during = gap9.tof_frames - own_before
        assert 10 <= tof_during <= 12  # the 10 injected, at most a stray own frame before
        time.sleep(0.8)  # no injection for > 0.5 s: back to the STM32's own frames
        assert gap9.sync_tick_ms < 100_000 and gap9.tof_frames > own_before + tof_during
    finally:
        close_cflib(scf)
