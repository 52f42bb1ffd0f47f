"""Every fault kind against the running mock drone, seen by real clients."""

from __future__ import annotations

import threading
import time

import numpy as np

from groundstation.mock.drone import MockDrone
from protocol import streamer
from tests.mock.conftest import close_cflib, fast_options, open_cflib, wait_for
from tests.mock.test_cpx_server import StreamClient
from tests.mock.test_drone import StateLog


def _stamps_during(state: StateLog, seconds: float) -> list[int]:
    """Stamps of complete samples (both blocks) that arrived within ``seconds``."""
    start = len(state.samples)
    time.sleep(seconds)
    return [ts for _, ts, _ in state.samples[start:]]


def _raw_during(state: StateLog, seconds: float, block: str = "state0") -> list[int]:
    """Stamps of every packet of one block that arrived within ``seconds``."""
    start = len(state.raw)
    time.sleep(seconds)
    return [ts for name, ts in state.raw[start:] if name == block]


class RawLog:
    """Collects the u24 stamps of one 10 ms log block, read by a raw UDP client."""

    def __init__(self, client) -> None:
        self.client = client
        assert client.request(5, 1, b"\x05") is not None
        assert client.request(5, 1, bytes([6, 1, 7, 0, 0])) == bytes([6, 1, 0])
        assert client.request(5, 1, bytes([3, 1, 1])) == bytes([3, 1, 0])

    def stamps(self, seconds: float) -> list[int]:
        end = time.monotonic() + seconds
        out = []
        while time.monotonic() < end:
            for packet in self.client.recv_all(0.1):
                if packet[:1] == b"\x52" and len(packet) >= 5:
                    out.append(int.from_bytes(packet[2:5], "little"))
            self.client.send(15, 0, b"\x00")  # keep the link alive, as cflib's pings do
        return out


def test_crtp_loss_duplication_and_reordering_seen_by_cflib():
    with MockDrone(udp_port=0, cpx_port=None, sim_options=fast_options()) as drone:
        scf = open_cflib(drone.crtp_uri)
        try:
            state = StateLog(scf.cf)
            assert wait_for(lambda: len(state.samples) > 20, timeout=10)
            clean = _stamps_during(state, 0.5)
            faults = drone.faults.crtp
            faults.set_rate("loss", 0.5)
            lossy = _stamps_during(state, 1.0)
            faults.set_rate("loss", 0.0)
            # the stream back to normal before the next phase (a loaded run can leave a gap
            # after half the packets were lost)
            n = len(state.raw)
            assert wait_for(lambda: len(state.raw) > n + 5, timeout=5), "no log after the loss"
            faults.set_rate("dup", 1.0)
            dup = _raw_during(state, 0.5)
            faults.set_rate("dup", 0.0)
            faults.set_rate("reorder", 0.3)
            shuffled = _raw_during(state, 0.5)
            faults.set_rate("reorder", 0.0)
            state.stop()
        finally:
            close_cflib(scf)
    assert (np.diff(clean) == 10).all()
    # both blocks must arrive for a sample: survival 0.5^2 (packets) -> ~25 of 100 per second
    assert 8 <= len(lossy) <= 50
    assert faults.counters.lost > 50
    assert len(dup) > 0 and len(set(dup)) < len(dup)  # every packet twice
    assert (np.diff(shuffled) < 0).any() and faults.counters.reordered > 0


def test_crtp_corruption_flips_bits_on_the_wire(raw_client_factory):
    with MockDrone(udp_port=0, cpx_port=None, sim_options=fast_options()) as drone:
        client = raw_client_factory(drone.crtp.address)
        good = client.request(13, 1, b"\x00")
        assert good is not None
        drone.faults.crtp.set_rate("corrupt", 1.0)
        for _ in range(20):
            client.send(13, 1, b"\x00")
        replies = client.recv_all(0.3)
        drone.faults.crtp.set_rate("corrupt", 0.0)
    assert drone.faults.crtp.counters.corrupted >= 20
    assert b"\xd1" + good not in replies  # every reply that came back is damaged


def test_crtp_link_drop_resets_logging_like_the_firmware():
    with MockDrone(udp_port=0, cpx_port=None, sim_options=fast_options()) as drone:
        scf = open_cflib(drone.crtp_uri)
        try:
            state = StateLog(scf.cf)
            assert wait_for(lambda: len(state.samples) > 20, timeout=10)
            drone.faults.crtp.drop_for(1.5, drone.crtp.elapsed())
            assert wait_for(lambda: drone.crtp.stats.log_resets == 1, timeout=10)
            assert wait_for(lambda: not drone.faults.crtp.is_down(drone.crtp.elapsed()), timeout=2)
            after = _stamps_during(state, 0.5)
            assert after == []  # the blocks are gone: the host must create them again
            assert drone.crtp.log_blocks == {}
            assert scf.cf.param.get_value("deck.bcAI") == "1"  # the link itself is back
            assert drone.faults.crtp.counters.dropped_while_down > 10
        finally:
            close_cflib(scf)


def test_stm32_clock_step_shows_in_log_timestamps(raw_client_factory):
    spec = "clock.stm32.step=500@1.0"
    with MockDrone(udp_port=0, cpx_port=None, faults=spec, sim_options=fast_options()) as drone:
        client = raw_client_factory(drone.crtp.address)
        log = RawLog(client)
        stamps = log.stamps(max(0.0, 1.6 - drone.sim_time()))
    gaps = np.diff(stamps)
    assert ((gaps >= 505) & (gaps <= 515)).sum() == 1
    assert (gaps[(gaps < 505) | (gaps > 515)] == 10).mean() > 0.9


def test_gap9_clock_step_shows_in_time_sync():
    spec = "clock.gap9.step=-20@1.0"
    with MockDrone(udp_port=0, cpx_port=0, faults=spec, sim_options=fast_options()) as drone:
        client = StreamClient(drone.cpx_address)
        try:
            client.pump(max(0.0, 1.8 - drone.sim_time()))
        finally:
            client.close()
    syncs = [m for m in client.messages if isinstance(m, streamer.TimeSyncBuffer)]
    offset_ms = np.array([m.t_gap9_us / 1000.0 - m.tick_ms for m in syncs])
    jumps = np.diff(offset_ms)
    assert len(syncs) > 10
    assert ((jumps < -19) & (jumps > -21)).sum() == 1
    assert (np.abs(jumps[(jumps > -19) | (jumps < -21)]) < 1.1).all()  # drift + tick rounding


def test_cpx_stall_from_a_spec_holds_the_stream_back():
    spec = "cpx.stall=0.8@0.3"
    with MockDrone(udp_port=0, cpx_port=0, faults=spec, sim_options=fast_options()) as drone:
        client = StreamClient(drone.cpx_address)
        arrivals: list[float] = []
        done = threading.Event()

        def pump() -> None:
            while not done.is_set():
                before = len(client.messages)
                client.pump(0.02)
                arrivals.extend([drone.sim_time()] * (len(client.messages) - before))

        thread = threading.Thread(target=pump, daemon=True)
        thread.start()
        time.sleep(max(0.0, 1.5 - drone.sim_time()))
        done.set()
        thread.join()
        client.close()
    arrivals_np = np.array(arrivals)
    assert not ((arrivals_np > 0.35) & (arrivals_np < 1.05)).any()  # nothing while stalled
    assert (arrivals_np < 0.3).any() and (arrivals_np > 1.1).any()  # before and after
