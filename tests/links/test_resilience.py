"""The links survive the mock drone's faults, count the damage, and recover.

One mock drone flies its tour behind real sockets and one Session receives it through the real
RadioLink (cflib over UDP) and WifiLink (CPX over TCP), as ``groundstation record`` would. Each
test switches one fault on for a couple of seconds (faults.py: loss, duplication, reordering
and corruption per link, a dead radio for 5 s, a dead or stalled TCP peer), then checks that
the session went on, that the loss shows in its counters (decode errors by kind, the
decoders' statistics, the link counters), and that messages flow again at their rates
afterwards. The tests share the rig and run in file order; the link drops come last.
"""

from __future__ import annotations

import threading
import time
from collections import Counter

import pytest

from groundstation.mock.drone import MockDrone
from groundstation.mock.faults import Direction, LinkFaults
from groundstation.mock.sim.camera import CameraConfig
from groundstation.mock.sim.gap9 import Gap9Config
from groundstation.session import Session, SessionConfig

FAULT_S = 2.0
SETTLE_S = 0.6  # reassembly windows (200 ms), held reordered packets, TCP buffers
MEASURE_S = 1.5

# nominal rates of the mock: ToF frames 15 Hz, the state log block 20 Hz, images 5 Hz
TOF_HZ, STATE_HZ, IMAGE_HZ = 15.0, 20.0, 5.0


class Collector:
    """A sink keeping (arrival time, link, payload type, block id) of every decoded message."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.items: list[tuple[float, str, str]] = []

    def on_raw(self, pkt) -> None:
        pass

    def on_message(self, msg) -> None:
        name = type(msg.payload).__name__
        if name == "LogData" and len(msg.payload.names) != 6:
            name = "LogData/status"
        with self.lock:
            self.items.append((time.monotonic(), str(msg.link), name))

    def close(self) -> None:
        pass

    def count_since(self, t0: float) -> Counter[str]:
        with self.lock:
            return Counter(name for t, _, name in self.items if t >= t0)


class DownlinkOnly(LinkFaults):
    """A link's faults applied to what the drone sends only. Corrupting the uplink would
    turn some of cflib's pings into malformed commander packets, on which the mock, like the
    firmware, reboots (a different story: a reboot, not a damaged link)."""

    def apply(self, data: bytes, direction: Direction, now: float) -> list[bytes]:
        if direction is Direction.UP:
            if self.is_down(now):  # a dead link is dead both ways
                self.counters.dropped_while_down += 1
                return []
            return [data]
        return super().apply(data, direction, now)


class Rig:
    def __init__(self, drone: MockDrone, session: Session, seen: Collector) -> None:
        self.drone = drone
        self.session = session
        self.seen = seen

    @property
    def crtp_faults(self) -> LinkFaults:
        return self.drone.crtp.faults

    @property
    def cpx_faults(self) -> LinkFaults:
        return self.drone.faults.cpx

    def errors(self) -> Counter[str]:
        return Counter(self.session.loop.decode_errors)

    def decoder(self) -> dict:
        return self.session.decoder.status()

    def rates_after_recovery(self) -> Counter[str]:
        time.sleep(SETTLE_S)
        t0 = time.monotonic()
        time.sleep(MEASURE_S)
        return self.seen.count_since(t0)

    def assert_flowing(self, counts: Counter[str], *, images: bool = True) -> None:
        # flowing again at about their rates (loose bounds: the machine is shared)
        assert counts["TofMeasurementFrame"] >= 0.5 * TOF_HZ * MEASURE_S, counts
        assert counts["LogData"] >= 0.5 * STATE_HZ * MEASURE_S, counts
        if images:
            assert counts["ImageBuffer"] >= 0.3 * IMAGE_HZ * MEASURE_S, counts

    def crtp_fault(self, kind: str, probability: float) -> dict:
        """Switch a CRTP rate fault on for FAULT_S; returns the fault counters it caused."""
        faults = self.crtp_faults
        before = faults.counters.as_dict()
        faults.set_rate(kind, probability, now=self.drone.crtp.elapsed())
        time.sleep(FAULT_S)
        faults.set_rate(kind, 0.0)
        after = faults.counters.as_dict()
        return {k: after[k] - before[k] for k in after}

    def cpx_fault(self, kind: str, probability: float) -> dict:
        faults = self.cpx_faults
        before = faults.counters.as_dict()
        faults.set_rate(kind, probability, now=self.drone.cpx.elapsed())
        time.sleep(FAULT_S)
        faults.set_rate(kind, 0.0)
        after = faults.counters.as_dict()
        return {k: after[k] - before[k] for k in after}


def _new(errors_after: Counter[str], errors_before: Counter[str], prefix: str) -> int:
    return sum(v - errors_before.get(k, 0) for k, v in errors_after.items() if k.startswith(prefix))


@pytest.fixture(scope="module")
def rig():
    options = {
        "gap9": Gap9Config(mcl=False),  # RESULTS still flow (boxes, zero pose); saves CPU
        "camera": CameraConfig(image_format="jpeg", width=96, height=72),
    }
    with MockDrone(udp_port=0, cpx_port=0, pattern="tour", sim_options=options) as drone:
        drone.crtp.faults = DownlinkOnly("crtp", seed=7)
        host, port = drone.cpx_address
        seen = Collector()
        session = Session(SessionConfig(uri=drone.crtp_uri, wifi=f"{host}:{port}"), sinks=[seen])
        session.start()
        try:
            assert session.radio.wait_connected(15), "radio link did not connect to the mock"
            r = Rig(drone, session, seen)
            r.assert_flowing(r.rates_after_recovery())
            yield r
        finally:
            session.stop()


def test_crtp_loss_is_counted_and_the_stream_recovers(rig):
    errors = rig.errors()
    expired = rig.decoder()["appchannel"]["expired"]
    caused = rig.crtp_fault("loss", 0.2)
    assert caused["lost"] > 50
    # a lost fragment leaves its GAP9 frame incomplete: it expires (200 ms) and is counted
    assert rig.decoder()["appchannel"]["expired"] > expired
    assert _new(rig.errors(), errors, "crtp/appchannel/") > 0
    rig.assert_flowing(rig.rates_after_recovery())


def test_crtp_duplication_and_reordering_are_absorbed(rig):
    dups = rig.decoder()["appchannel"]["duplicates"]
    t0 = time.monotonic()
    faults = rig.crtp_faults
    before = faults.counters.as_dict()
    now = rig.drone.crtp.elapsed()
    faults.set_rate("dup", 0.2, now=now)
    faults.set_rate("reorder", 0.2, now=now)
    time.sleep(FAULT_S)
    faults.set_rate("dup", 0.0)
    faults.set_rate("reorder", 0.0)
    after = faults.counters.as_dict()
    assert after["duplicated"] - before["duplicated"] > 30
    assert after["reordered"] - before["reordered"] > 30
    # duplicate fragments are recognised, reordered ones still complete their frame
    assert rig.decoder()["appchannel"]["duplicates"] > dups
    during = rig.seen.count_since(t0)
    assert during["TofMeasurementFrame"] >= 0.5 * TOF_HZ * FAULT_S, during
    rig.assert_flowing(rig.rates_after_recovery())


def test_crtp_corruption_is_counted_never_fatal(rig):
    errors = rig.errors()
    caused = rig.crtp_fault("corrupt", 0.1)
    assert caused["corrupted"] > 30
    new = rig.errors() - errors
    # a flipped bit in a GAP9 frame fails its checksum; in a fragment header it breaks the
    # reassembly; in a log packet it may name a block that does not exist
    assert sum(new.values()) > 0, new
    assert any(k.startswith("crtp/") for k in new), new
    rig.assert_flowing(rig.rates_after_recovery())


def test_cpx_loss_is_counted_and_images_resume(rig):
    errors = rig.errors()
    caused = rig.cpx_fault("loss", 0.2)
    assert caused["lost"] > 3
    # a lost streamer packet leaves its buffer incomplete: the next BEGIN drops it
    assert _new(rig.errors(), errors, "cpx/") > 0, rig.errors() - errors
    rig.assert_flowing(rig.rates_after_recovery())


def test_cpx_duplication_reordering_and_corruption_are_counted(rig):
    errors = rig.errors()
    faults = rig.cpx_faults
    before = faults.counters.as_dict()
    now = rig.drone.cpx.elapsed()
    for kind in ("dup", "reorder", "corrupt"):
        faults.set_rate(kind, 0.1, now=now)
    time.sleep(FAULT_S)
    for kind in ("dup", "reorder", "corrupt"):
        faults.set_rate(kind, 0.0)
    after = faults.counters.as_dict()
    assert after["duplicated"] > before["duplicated"]
    assert after["reordered"] > before["reordered"]
    assert after["corrupted"] > before["corrupted"]
    assert _new(rig.errors(), errors, "cpx/") > 0, rig.errors() - errors
    rig.assert_flowing(rig.rates_after_recovery())


def test_stalled_tcp_peer_never_blocks_the_radio(rig):
    wifi = rig.session.links["cpx"]
    connects = wifi.stats.connects
    errors = rig.errors()
    t0 = time.monotonic()
    rig.cpx_faults.stall_for(3.0, rig.drone.cpx.elapsed())
    time.sleep(1.0)
    t_mid = time.monotonic()
    time.sleep(1.5)
    during = rig.seen.count_since(t_mid)
    # the peer neither reads nor writes: no image gets through, the radio goes on at rate
    assert during["ImageBuffer"] == 0, during
    assert during["TofMeasurementFrame"] >= 0.5 * TOF_HZ * 1.5, during
    assert rig.cpx_faults.is_stalled(rig.drone.cpx.elapsed())
    time.sleep(max(0.0, t0 + 3.2 - time.monotonic()))
    # what the NINA queued meanwhile (whole messages, bounded) comes late, still decodable
    rig.assert_flowing(rig.rates_after_recovery())
    assert _new(rig.errors(), errors, "cpx/") == 0, rig.errors() - errors
    assert wifi.stats.connects == connects  # 3 s < the link's idle timeout: no reconnect


def test_tcp_peer_drop_reconnects_and_images_resume(rig):
    wifi = rig.session.links["cpx"]
    connects = wifi.stats.connects
    restarts = rig.session.loop.messages.get("StreamRestart", 0)
    rig.cpx_faults.drop_for(1.5, rig.drone.cpx.elapsed())
    time.sleep(1.5)
    assert rig.drone.cpx.stats.fault_drops >= 1
    deadline = time.monotonic() + 10
    while wifi.stats.connects == connects and time.monotonic() < deadline:
        time.sleep(0.05)
    assert wifi.stats.connects > connects, wifi.stats
    assert wifi.stats.disconnects >= 1
    # the reconnect restarts the byte stream: the decoder is told, partial frames dropped
    assert rig.session.loop.messages.get("StreamRestart", 0) > restarts
    rig.assert_flowing(rig.rates_after_recovery())


def test_radio_drop_of_5s_is_survived_and_the_gap9_frames_resume(rig):
    drone = rig.drone
    resets = drone.crtp.stats.log_resets
    t0 = time.monotonic()
    rig.crtp_faults.drop_for(5.0, drone.crtp.elapsed())
    time.sleep(2.0)
    # the firmware drops its log blocks after a second of radio silence
    assert drone.crtp.stats.log_resets > resets
    during = rig.seen.count_since(time.monotonic() - 0.8)
    assert during["LogData"] == 0 and during["TofMeasurementFrame"] == 0, during
    assert during["ImageBuffer"] > 0, during  # the WiFi link is not affected
    time.sleep(max(0.0, t0 + 5.0 - time.monotonic()))
    assert rig.crtp_faults.counters.dropped_while_down > 50
    # the link notices the silence and reconnects once the drone is back in reach
    radio = rig.session.radio
    deadline = time.monotonic() + 12.0
    while radio.stats.connects < 2 and time.monotonic() < deadline:
        time.sleep(0.1)
    assert radio.stats.connects >= 2, radio.stats
    assert radio.stats.disconnects >= 1, radio.stats  # it noticed the silence
    # the app channel's GAP9 frames come back with the link, at their rate
    counts = rig.rates_after_recovery()
    assert counts["TofMeasurementFrame"] >= 0.5 * TOF_HZ * MEASURE_S, counts
    assert counts["ImageBuffer"] >= 0.3 * IMAGE_HZ * MEASURE_S, counts
    assert rig.session.loop.status()["backlog"] < 100


def test_after_the_radio_drop_the_radio_link_recreates_its_log_blocks(rig):
    """Runs after the drop above: the firmware's blocks are gone; the link must notice."""
    radio = rig.session.radio
    drone = rig.drone
    deadline = time.monotonic() + 12.0
    while not drone.crtp.log_blocks and time.monotonic() < deadline:
        time.sleep(0.1)
    assert drone.crtp.log_blocks, f"log blocks not re-created; radio stats {radio.stats}"
    assert radio.stats.connects >= 2  # it reconnected
    rig.assert_flowing(rig.rates_after_recovery())
