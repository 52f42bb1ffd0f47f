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
