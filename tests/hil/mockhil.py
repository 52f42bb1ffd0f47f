"""Helpers for the HIL tests: a short mock recording, and a mock whose GAP9 boots into HIL.

:func:`hil_mock` is a mock with ``gap9_boot="hil"``: its deck starts (MCL initialised from
its seed) with the first injected frame of a run, atomically with applying it, and no
RESULTS of an earlier deck reaches the ground. :func:`boot_gap9_into_hil` watches that deck:
it logs every RESULTS frame the mock forwards after the boot (the truth the tests compare the
report with) and can alter one injected frame on its way to the GAP9 (a perturbation from a
known frame on).
"""

from __future__ import annotations

import dataclasses
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from groundstation.mock.drone import MockDrone, results_frame
from groundstation.mock.sim import events as ev
from groundstation.mock.sim.camera import CameraConfig
from groundstation.mock.sim.gap9 import Gap9Config
from groundstation.session import Session, SessionConfig
from protocol.spi import ResultsFrame, SpiCommand

PARTICLES = 512
SEED = 13


def gap9_config(**kw) -> Gap9Config:
    kw.setdefault("profile", "intended")
    return Gap9Config(particle_num=PARTICLES, seed=SEED, **kw)


def sim_options(gap9: Gap9Config) -> dict[str, object]:
    # detections only: nobody looks at the images, and rendering costs CPU
    return {"gap9": gap9, "camera": CameraConfig(render=False)}


def make_recording(path: Path, seconds: float) -> None:
    """``seconds`` of a touring mock recorded by a Session, as ``groundstation record`` does."""
    with MockDrone(
        udp_port=0, cpx_port=None, pattern="tour", seed=3, sim_options=sim_options(gap9_config())
    ) as drone:
        session = Session(SessionConfig(uri=drone.crtp_uri, output=path))
        session.start()
        try:
            assert session.radio is not None and session.radio.wait_connected(15.0)
            time.sleep(seconds)
        finally:
            session.stop()


@dataclass
class HilDeck:
    """What :func:`boot_gap9_into_hil` saw on the mock side."""

    t_boot: float | None = None  # simulation time of the boot
    injected_tof: int = 0
    results_after_boot: list[ResultsFrame] = field(default_factory=list)
    fused_at: list[float] = field(default_factory=list)  # their fuse times (simulation)
    tof_at_fuse: list[int] = field(default_factory=list)  # injected TOF frames before each fuse
    t_tamper: float | None = None  # when the altered frame reached the GAP9
    dropped_before_boot: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)


def boot_gap9_into_hil(drone: MockDrone, *, tamper_tof: int | None = None) -> HilDeck:
    """``tamper_tof``: the GAP9 receives that injected TOF frame (0-based) with its odometry
    x moved by 0.3 m (the ground model gets the frame as sent)."""
    sim = drone.sim
    inject = sim.inject_frame
    deck = HilDeck()
    last: list[float] = []

    def inject_booting(frame: bytes) -> bool:
        # The CRTP server calls this under drone.lock, as it calls the original.
        if not last or sim.t - last[0] > sim.config.hil_timeout_s:
            # the mock (gap9_boot="hil") has just restarted its deck for this frame; only
            # watch the new one
            deck.t_boot = sim.t
            on_camera = sim.gap9.on_camera

            def counting_on_camera(*args, **kw):
                deck.tof_at_fuse.append(deck.injected_tof)
                return on_camera(*args, **kw)

            sim.gap9.on_camera = counting_on_camera  # type: ignore[method-assign]
        if len(frame) == 210 and frame[1] == SpiCommand.TOF_MEASUREMENT:
            if deck.injected_tof == tamper_tof:
                data = bytearray(frame)
                (x,) = struct.unpack_from("<f", data, 6)
                struct.pack_into("<f", data, 6, x + 0.3)
                frame = bytes(data)
                deck.t_tamper = sim.t
            deck.injected_tof += 1
        accepted = inject(frame)
        if accepted:
            last[:] = [sim.t]
        return accepted

    route = drone._route

    def route_after_boot(event: object) -> None:
        # A RESULTS fused before the boot (t_stamp: when the GAP9 fused it) never reaches
        # the ground; one fused after it is logged as the truth.
        results = getattr(event, "results", None)
        if isinstance(event, ev.TofEvent) and results is not None:
            t_boot = deck.t_boot
            if t_boot is None or results.t_stamp <= t_boot:
                deck.dropped_before_boot += 1
                event = dataclasses.replace(event, results=None)
            else:
                with deck.lock:
                    deck.results_after_boot.append(results_frame(results))
                    deck.fused_at.append(results.t_stamp)
        route(event)

    sim.inject_frame = inject_booting  # type: ignore[method-assign]
    drone._route = route_after_boot  # type: ignore[method-assign]
    return deck


def hil_mock(gap9: Gap9Config, *, tamper_tof: int | None = None) -> tuple[MockDrone, HilDeck]:
    drone = MockDrone(
        udp_port=0, cpx_port=None, seed=7, sim_options=sim_options(gap9), gap9_boot="hil"
    )
    return drone, boot_gap9_into_hil(drone, tamper_tof=tamper_tof)
