"""HilComparator on a simulated deck, no links: the fuse-point rules of groundstation/hil.py.

The simulator's GAP9 applies each TOF frame at its time and fuses each camera result when
it is ready; its RESULTS ride in the next TOF exchange (``TofEvent.results``). Fed to the
comparator as a drone would send them down, every RESULTS is reproduced bit for bit, with
echoes (exact rule) and without (matched within the window).
"""

from __future__ import annotations

import pytest

from groundstation.hil import HilComparator, clone_mcl
from groundstation.mock.drone import results_frame
from groundstation.mock.sim import events as ev
from groundstation.mock.sim.camera import CameraConfig
from groundstation.mock.sim.gap9 import Gap9Config
from groundstation.mock.sim.simulation import SimConfig, Simulation
from groundstation.model_stage import ModelConfig
from onboard_model.mcl import OnboardMcl
from protocol.spi import Odometry, TofMeasurementFrame

PARTICLES = 256
SEED = 21


@pytest.fixture(scope="module")
def exchanges():
    """(t_ns, TOF frame bytes, RESULTS frame or None) of 6 s of a touring mock."""
    sim = Simulation(
        config=SimConfig(
            seed=4,
            pattern="tour",
            gap9=Gap9Config(particle_num=PARTICLES, seed=SEED),
            camera=CameraConfig(render=False),
        )
    )
    out = []
    for event in sim.advance_to(6.0):
        if isinstance(event, ev.TofEvent):
            tof = TofMeasurementFrame(
                event.tick_ms,
                Odometry(*(float(v) for v in event.estimate)),
                tuple(int(r) for r in event.ranges_mm),
            ).encode()
            res = None if event.results is None else results_frame(event.results)
            out.append((round(event.t * 1e9), tof, res))
    assert sum(r is not None for _, _, r in out) >= 25
    return sim.map, out


def _comparator(semantic_map, **kw) -> HilComparator:
    return HilComparator(semantic_map, ModelConfig(particle_num=PARTICLES, seed=SEED), **kw)


def test_with_echoes_the_fuse_point_is_exact(exchanges):
    semantic_map, stream = exchanges
    c = _comparator(semantic_map)
    for t, tof, res in stream:
        c.on_sent(t, tof)
        if res is not None:  # the exchange of this frame carried it: it comes down first
            c.on_downlink(t + 1_000_000, res.encode())
        c.on_downlink(t + 1_000_000, tof)  # the echo
    s = c.finish()
    assert s.echoes == len(stream)
    assert s.compared == sum(r is not None for _, _, r in stream)
    assert s.equal == s.compared and s.first_divergence is None
    assert s.resolved == {"echo": s.compared}
    assert s.most_hypotheses == 1


def test_without_echoes_each_results_is_matched_in_its_window(exchanges):
    semantic_map, stream = exchanges
    c = _comparator(semantic_map)
    for t, tof, res in stream:
        if res is not None:  # down before this frame went up: fused after the ones before
            c.on_downlink(t, res.encode())
        c.on_sent(t, tof)
    s = c.finish()
    assert s.compared == sum(r is not None for _, _, r in stream)
    assert s.equal == s.compared and s.first_divergence is None
    assert s.resolved == {"matched": s.compared}
    # the model saw every frame, in the end
    assert c.stage.mcl._tof_frames == len(stream)


def test_another_seed_diverges_at_the_first_results(exchanges):
    semantic_map, stream = exchanges
    c = HilComparator(semantic_map, ModelConfig(particle_num=PARTICLES, seed=SEED + 1))
    for t, tof, res in stream:
        if res is not None:
            c.on_downlink(t, res.encode())
        c.on_sent(t, tof)
    s = c.finish()
    assert s.compared >= 25 and s.equal == 0
    assert s.first_divergence is not None and s.first_divergence.index == 0
    assert s.first_divergence.resolved == "nominal"
    assert s.max_divergence_m > 0


def test_results_before_the_first_frame_and_after_the_drain_are_not_compared(exchanges):
    semantic_map, stream = exchanges
    c = _comparator(semantic_map, drain_s=0.1)
    first_results = next(r for _, _, r in stream if r is not None)
    c.on_downlink(0, first_results.encode())
    t_last = stream[-1][0]
    for t, tof, _ in stream:
        c.on_sent(t, tof)
    c.sending_done = True
    c.on_downlink(t_last + 200_000_000, first_results.encode())
    s = c.finish()
    assert (s.pre_hil, s.late, s.compared) == (1, 1, 0)


def test_clone_mcl_is_independent():
    mcl = OnboardMcl(None, 64, 3)
    twin = clone_mcl(mcl)
    twin.on_tof(10, (0.0, 0.0, 0.9, 0.0, 0.0, 0.0), (1500,) * 88)
    twin.on_tof(80, (0.3, 0.0, 0.9, 0.0, 0.0, 0.0), (1500,) * 88)
    assert twin.rng_state != mcl.rng_state
    assert mcl.prediction == OnboardMcl(None, 64, 3).prediction
    assert not (twin.particles == mcl.particles).all()
