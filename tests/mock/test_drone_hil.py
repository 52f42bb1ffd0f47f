"""Exact HIL against the live mock: a ground session over real cflib runs the model on the
app-channel frames and reproduces every RESULTS pose of the mock's GAP9 bit for bit; a
GAP9 with another seed diverges from its first RESULTS.

The GAP9 boots with the ground link (``gap9_boot="link"``), so the session's model starts
from the same state as the deck; the RESULTS frame of an SPI exchange comes down before
that exchange's TOF frame (the fusion-order contract of ``groundstation/model_stage.py``).
"""

from __future__ import annotations

import threading
import time

from groundstation.messages import HilDivergence, ModelPose
from groundstation.mock.drone import MockDrone
from groundstation.mock.sim.camera import CameraConfig
from groundstation.mock.sim.gap9 import Gap9Config
from groundstation.model_stage import ModelConfig, occupied_boxes
from groundstation.session import Session, SessionConfig
from protocol.spi import ResultsFrame
from tests.mock.conftest import wait_for

PARTICLES = 512
SEED = 13


class _Collect:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.divergence: list[HilDivergence] = []
        self.model_poses = 0
        self.boxes = 0

    def on_raw(self, pkt) -> None:
        pass

    def on_message(self, msg) -> None:
        with self.lock:
            if isinstance(msg.payload, HilDivergence):
                self.divergence.append(msg.payload)
            elif isinstance(msg.payload, ModelPose):
                self.model_poses += 1
            elif isinstance(msg.payload, ResultsFrame):
                self.boxes += len(occupied_boxes(msg.payload.boxes))

    def close(self) -> None:
        pass


def _run_session(gap9: Gap9Config, seconds: float, min_results: int) -> tuple[_Collect, MockDrone]:
    options = {
        "gap9": gap9,
        # the camera on (detections, RESULTS boxes and small rendered images)
        "camera": CameraConfig(width=160, height=120),
    }
    drone = MockDrone(
        udp_port=0, cpx_port=None, pattern="tour", seed=3, gap9_boot="link", sim_options=options
    )
    sink = _Collect()
    with drone:
        assert not drone.gap9_on  # nobody connected yet: the deck waits
        config = SessionConfig(
            uri=drone.crtp_uri,
            model=ModelConfig(particle_num=PARTICLES, seed=SEED, profile="intended"),
        )
        session = Session(config, sinks=[sink])
        session.start()
        try:
            assert session.radio is not None and session.radio.wait_connected(15.0)
            time.sleep(seconds)
            assert wait_for(lambda: len(sink.divergence) >= min_results, timeout=10.0)
        finally:
            session.stop()
        assert drone.gap9_on
        assert drone.sim.gap9.mcl_running
    return sink, drone


def test_ground_model_reproduces_every_results_pose_of_the_live_mock():
    sink, drone = _run_session(
        Gap9Config(particle_num=PARTICLES, seed=SEED, profile="intended"), 20.0, 60
    )
    div = sink.divergence
    # 5 Hz of RESULTS from the moment the link connected, all of them on the app channel
    assert len(div) >= 80, len(div)
    assert [d.frame_index for d in div] == list(range(len(div)))
    assert all(d.bit_exact for d in div), [d for d in div if not d.bit_exact][:3]
    assert all(d.first_divergent_frame is None for d in div)
    assert all(d.dx == 0.0 and d.dy == 0.0 and d.dyaw == 0.0 for d in div)
    assert sink.model_poses > 0
    # the model had ToF frames to apply, and the RESULTS carried boxes it fused
    assert drone.crtp.stats.app_frames_tx > 15 * 15
    assert sink.boxes > 0


def test_a_perturbed_gap9_diverges_from_its_first_results():
    sink, _ = _run_session(
        Gap9Config(particle_num=PARTICLES, seed=SEED, profile="intended", perturbed=True), 3.0, 5
    )
    div = sink.divergence
    assert len(div) >= 5
    assert not div[0].bit_exact
    assert all(d.first_divergent_frame == 0 for d in div)


def test_gap9_boot_hil_starts_a_fresh_deck_with_each_injection_run():
    from protocol.appchannel import Fragmenter, Reassembler
    from protocol.spi import Odometry, TimestampFrame, TofMeasurementFrame, decode_frame
    from tests.mock.conftest import close_cflib, open_cflib

    options = {
        "gap9": Gap9Config(particle_num=256, seed=SEED),
        "camera": CameraConfig(render=False),
    }
    with MockDrone(udp_port=0, cpx_port=None, pattern="tour", seed=3, gap9_boot="hil",
                   sim_options=options) as drone:  # fmt: skip
        assert drone.deck_on and not drone.gap9_on
        scf = open_cflib(drone.crtp_uri)
        frames: list[object] = []
        reassembler = Reassembler()
        lock = threading.Lock()

        def on_packet(data: bytes) -> None:
            with lock:
                frames.extend(
                    decode_frame(m) for m in reassembler.push(bytes(data), time.monotonic())
                )

        def injection_run(base_tick: int) -> None:
            fragmenter = Fragmenter()
            for k in range(12):
                tick = base_tick + 67 * k
                for frame in (TimestampFrame(tick).encode(), TofMeasurementFrame(
                        tick, Odometry(0.01 * k, 0, 0.8, 0, 0, 0), (1500,) * 88).encode()):  # fmt: skip
                    for fragment in fragmenter.fragment(frame):
                        scf.cf.appchannel.send_packet(fragment)
                time.sleep(0.067)

        try:
            scf.cf.appchannel.packet_received.add_callback(on_packet)
            time.sleep(1.0)  # the deck waits for HIL: the STM32's frames go down, no RESULTS
            with lock:
                assert any(isinstance(f, TofMeasurementFrame) for f in frames)
                assert not any(isinstance(f, ResultsFrame) for f in frames)
            deck_before = drone.sim.gap9
            injection_run(9_000_000)
            assert wait_for(lambda: drone.schedule.injected_frames == 24, timeout=5)
            first = drone.sim.gap9
            assert first is not deck_before and drone.gap9_on and drone.gap9_boots == 1
            assert first.tof_frames == 12  # only the injected ones: it booted with the first
            assert first.sync_tick_ms == 9_000_000 + 67 * 11
            assert wait_for(lambda: drone.results_truth, timeout=2)
            assert all(r.t_stamp > drone._boot_t for _, r in drone.results_truth)
            time.sleep(0.8)  # > hil_timeout_s: the next injection is a new run
            injection_run(12_000_000)
            assert wait_for(lambda: drone.schedule.injected_frames == 48, timeout=5)
            assert drone.sim.gap9 is not first and drone.gap9_boots == 2
            assert drone.sim.gap9.tof_frames == 12
        finally:
            close_cflib(scf)
        with lock:
            assert any(isinstance(f, ResultsFrame) for f in frames)  # answers after the boot
