"""The composed simulation: determinism, frames, the GAP9's fusion order, HIL injection."""

from __future__ import annotations

import math
import struct
import sys
import types

import numpy as np
import pytest

from groundstation.mock.sim import (
    CameraConfig,
    CameraEvent,
    Gap9Config,
    ResultsEvent,
    SimConfig,
    Simulation,
    TimestampEvent,
    TofConfig,
    TofEvent,
    TofModel,
    pack_boxes,
    unpack_boxes,
)
from groundstation.mock.sim import commands as c


def quick(**kw) -> SimConfig:
    kw.setdefault("gap9", Gap9Config(mcl=False))
    kw.setdefault("camera", CameraConfig(render=False))
    return SimConfig(**kw)


def fly(sim: Simulation, until: float) -> list:
    events = sim.advance_to(0.5)
    sim.apply(c.HlTakeoff(0.9, 2.0))
    events += sim.advance_to(3.0)
    sim.apply(c.HlGoTo(1.5, 0.0, 0.9, 0.6, 3.0))
    events += sim.advance_to(until)
    return events


def fingerprint(events) -> list:
    out = []
    for e in events:
        if isinstance(e, TofEvent):
            out.append(("tof", e.t, e.tick_ms, e.estimate.tobytes(), e.ranges_mm.tobytes()))
        elif isinstance(e, CameraEvent):
            out.append(("cam", e.t, e.frame_id, e.detections.tobytes(), e.pixels))
        elif isinstance(e, ResultsEvent):
            out.append(("res", e.t, e.boxes.tobytes(), e.pose.tobytes()))
        else:
            out.append(("ts", e.t, e.tick_ms, e.t_gap9_us))
    return out


def test_same_seed_same_everything_other_seed_differs():
    cfg = quick(seed=42, camera=CameraConfig(width=160, height=120))
    a = fingerprint(fly(Simulation(config=cfg), 6.0))
    b = fingerprint(fly(Simulation(config=cfg), 6.0))
    assert a == b
    other = fingerprint(fly(Simulation(config=quick(seed=43, camera=cfg.camera)), 6.0))
    assert len(other) == len(a) and other != a
    # the same seed stepped differently gives the same result (fixed physics grid)
    sim = Simulation(config=cfg)
    ev = sim.advance_to(0.5)
    sim.apply(c.HlTakeoff(0.9, 2.0))
    while sim.t < 3.0 - 1e-9:
        ev += sim.advance_to(min(sim.t + 0.0137, 3.0))
    sim.apply(c.HlGoTo(1.5, 0.0, 0.9, 0.6, 3.0))
    ev += sim.advance_to(6.0)
    assert fingerprint(ev) == a


def test_tof_frames_match_a_ray_cast_from_the_true_pose():
    sim = Simulation(config=quick(tof=TofConfig.ideal(), frame_angle_unit="deg"))
    events = fly(sim, 5.0)
    tofs = [e for e in events if isinstance(e, TofEvent)]
    assert len(tofs) == 75
    caster = TofModel(sim.map, TofConfig.ideal())
    for e in tofs[::7]:
        np.testing.assert_array_equal(e.ranges_mm, caster.measure(*e.true_pose))
        assert e.ranges_mm.dtype == np.uint16 and e.ranges_mm.shape == (88,)
    # the estimate floats: x, y, z, roll, pitch, yaw, here in degrees (the firmware's log units)
    last = tofs[-1]
    est = sim.state_estimate()
    assert last.estimate.dtype == np.float32
    assert abs(float(last.estimate[5]) - est.yaw) < 2.0 and abs(est.yaw) > 10


def test_frame_angle_unit_radians_default():
    sim = Simulation(config=quick())
    events = fly(sim, 5.0)
    last = [e for e in events if isinstance(e, TofEvent)][-1]
    assert float(last.estimate[5]) == pytest.approx(
        math.radians(sim.state_estimate().yaw), abs=0.05
    )


def test_results_without_mcl_carry_the_boxes_and_reach_the_next_tof_exchange():
    sim = Simulation(config=quick(start=(-1.0, 0.2, math.pi)))  # facing the corridor's length
    events = fly(sim, 8.0)
    cams = [e for e in events if isinstance(e, CameraEvent)]
    results = [e for e in events if isinstance(e, ResultsEvent)]
    assert len(cams) == 40 and len(results) in (39, 40)
    by_id = {e.frame_id: e for e in cams}
    assert any(len(r.detections) for r in results)
    tofs = [e for e in events if isinstance(e, TofEvent)]
    carried = [e.results for e in tofs if e.results is not None]
    assert [r.frame_id for r in carried] == [r.frame_id for r in results][: len(carried)]
    for r in results:
        cam = by_id[r.frame_id]
        assert r.t_stamp == pytest.approx(cam.t_stamp + sim.config.camera.latency_s)
        np.testing.assert_array_equal(r.detections, cam.detections)
        assert not r.pose.any()  # no MCL: zeros
        back = unpack_boxes(r.boxes)
        assert len(back) == min(5, len(r.detections))
        if len(back):
            np.testing.assert_allclose(back[:, 1:5], r.detections[: len(back), 1:5], atol=4.2)
    for tof in tofs:
        if tof.results is not None:  # the next exchange after the result was ready
            earlier = [t for t in tofs if tof.results.t_stamp < t.t_stamp < tof.t_stamp]
            assert not earlier


class _RecordingMcl:
    """Stands in for onboard_model.mcl.OnboardMcl and records what the GAP9 feeds it."""

    instances: list[_RecordingMcl] = []

    def __init__(self, map=None, particle_num=4096, seed=13, profile="intended"):
        self.args = (particle_num, seed, profile)
        self.calls: list[tuple] = []
        _RecordingMcl.instances.append(self)

    def on_tof(self, tick_ms, odometry6, ranges_mm88):
        self.calls.append(("tof", tick_ms, np.array(odometry6), np.array(ranges_mm88)))
        return ["predict"]

    def on_detections(self, t_ms, rows):
        self.calls.append(("det", t_ms, np.array(rows)))
        return ["fuse", "resample"]

    @property
    def prediction(self):
        return (float(len(self.calls)), 2.0, 0.5)


def _rows_from_boxes(boxes, profile):
    rows = unpack_boxes(boxes)
    rows[:, 0] += 100 if profile == "deployed" else 0  # tags the profile it was given
    return rows


@pytest.fixture
def recording_mcl(monkeypatch):
    fake = types.ModuleType("onboard_model.mcl")
    fake.OnboardMcl = _RecordingMcl
    fake.detection_rows_from_results = _rows_from_boxes
    _RecordingMcl.instances = []
    monkeypatch.setitem(sys.modules, "onboard_model.mcl", fake)
    return _RecordingMcl


def test_gap9_fuses_each_tof_frame_then_camera_results_in_arrival_order(recording_mcl):
    cfg = quick(
        gap9=Gap9Config(mcl=True, particle_num=1024, seed=7, profile="deployed"),
        start=(-1.0, 0.2, math.pi),  # facing down the corridor: doors in view
    )
    sim = Simulation(config=cfg)
    events = fly(sim, 4.0)
    (mcl,) = recording_mcl.instances
    assert mcl.args == (1024, 7, "deployed")
    tofs = [e for e in events if isinstance(e, TofEvent)]
    results = [e for e in events if isinstance(e, ResultsEvent)]
    ts = [e for e in events if isinstance(e, TimestampEvent)]
    cams = {e.frame_id: e for e in events if isinstance(e, CameraEvent)}
    # expected call sequence: every ToF frame at its arrival, each camera result after all
    # ToF frames that arrived at or before it was ready
    expected = [("tof", e.t_stamp, e.tick_ms) for e in tofs] + [
        ("det", r.t_stamp, r.frame_id) for r in results
    ]
    expected.sort(key=lambda x: (x[1], 0 if x[0] == "tof" else 1))
    got = [call[0] for call in mcl.calls]
    assert got == [kind for kind, _, _ in expected]
    tof_calls = [call for call in mcl.calls if call[0] == "tof"]
    for call, e in zip(tof_calls, tofs, strict=True):
        assert call[1] == e.tick_ms
        np.testing.assert_array_equal(call[2], e.estimate)
        np.testing.assert_array_equal(call[3], e.ranges_mm)
    det_calls = [call for call in mcl.calls if call[0] == "det"]
    assert sum(len(call[2]) for call in det_calls) > 10
    for call, r in zip(det_calls, results, strict=True):
        cam = cams[r.frame_id]
        # exposure time on the STM32 tick scale, via the newest TIMESTAMP before exposure
        sync = max((e for e in ts if e.t_stamp <= cam.t_stamp), key=lambda e: e.t_stamp)
        assert (cam.sync_tick_ms, cam.sync_t_gap9_us) == (sync.tick_ms, sync.t_gap9_us)
        assert call[1] == sync.tick_ms + (cam.t_gap9_us - sync.t_gap9_us) // 1000
        assert abs(call[1] - sim.clocks.stm32.tick_ms(cam.t_stamp)) <= 1
        # fused: the RESULTS boxes (first 5) through the postprocess of the profile
        n = min(5, len(cam.detections))
        np.testing.assert_array_equal(call[2], _rows_from_boxes(r.boxes[:n], "deployed"))
        np.testing.assert_array_equal(r.boxes, pack_boxes(cam.detections))
        assert r.pose.dtype == np.float32
    # the pose in a RESULTS frame is the prediction right after fusing that image
    n_before = [i for i, call in enumerate(mcl.calls) if call[0] == "det"]
    for i, r in zip(n_before, results, strict=True):
        assert float(r.pose[0]) == float(i + 1)


def test_hil_injected_frames_replace_the_gap9s_own(recording_mcl):
    sim = Simulation(config=quick(gap9=Gap9Config(mcl=True)))
    sim.advance_to(1.0)
    (mcl,) = recording_mcl.instances
    own = len(mcl.calls)
    assert own >= 14
    frame = bytearray(210)
    frame[0], frame[1], frame[209] = 0x53, 1, 0x45
    struct.pack_into("<I6f", frame, 2, 123456, 1.0, 2.0, 0.9, 0.0, 0.0, 45.0)
    struct.pack_into("<88H", frame, 30, *range(1000, 1088))
    assert sim.inject_frame(bytes(frame))
    kind, tick, odo, ranges = mcl.calls[-1]
    assert (kind, tick) == ("tof", 123456)
    np.testing.assert_array_equal(odo, np.array([1, 2, 0.9, 0, 0, 45], np.float32))
    np.testing.assert_array_equal(ranges, np.arange(1000, 1088))
    n = len(mcl.calls)
    sim.advance_to(1.3)  # own ToF frames keep coming out but are not fed to the GAP9
    assert all(call[0] != "tof" for call in mcl.calls[n:])
    assert any(isinstance(e, TofEvent) for e in sim.advance_to(1.4))
    ts = bytearray(210)
    ts[0], ts[1], ts[209] = 0x53, 0, 0x45
    struct.pack_into("<I", ts, 2, 777)
    assert sim.inject_frame(bytes(ts))
    assert sim.gap9.sync_tick_ms == 777
    assert not sim.inject_frame(b"\x00" * 210)
    assert not sim.inject_frame(bytes(frame[:100]))
    sim.advance_to(3.0)  # injection stopped: the GAP9 takes its own frames again
    assert mcl.calls[-1][0] in ("tof", "det") and any(
        call[0] == "tof" and call[1] != 123456 for call in mcl.calls[-5:]
    )


def test_perturbed_gap9_uses_another_seed(recording_mcl):
    Simulation(config=quick(gap9=Gap9Config(mcl=True, seed=13, perturbed=True)))
    Simulation(config=quick(gap9=Gap9Config(mcl=True, seed=13, perturb_seed=99, perturbed=True)))
    assert [m.args[1] for m in recording_mcl.instances] == [14, 99]


def test_without_mcl_module_the_gap9_still_answers(monkeypatch):
    monkeypatch.setitem(sys.modules, "onboard_model.mcl", None)  # import fails
    sim = Simulation(config=quick(gap9=Gap9Config(mcl=True)))
    assert not sim.gap9.mcl_running
    results = [e for e in sim.advance_to(2.0) if isinstance(e, ResultsEvent)]
    assert results and all(not r.pose.any() for r in results)


def test_real_onboard_mcl_runs_as_the_gap9():
    pytest.importorskip("onboard_model.mcl")
    cfg = SimConfig(
        pattern="tour",
        gap9=Gap9Config(mcl=True, particle_num=256, seed=3),
        camera=CameraConfig(render=False),
    )
    sim = Simulation(config=cfg)
    results = [e for e in sim.advance_to(6.0) if isinstance(e, ResultsEvent)]
    assert results and sim.gap9.mcl_running and sim.gap9.tof_frames > 50
    assert all(np.all(np.isfinite(r.pose)) for r in results)
    perturbed = Simulation(
        config=SimConfig(
            pattern="tour",
            gap9=Gap9Config(mcl=True, particle_num=256, seed=3, perturbed=True),
            camera=CameraConfig(render=False),
        )
    )
    other = [e for e in perturbed.advance_to(6.0) if isinstance(e, ResultsEvent)]
    assert any(not np.array_equal(a.pose, b.pose) for a, b in zip(results, other, strict=False))


def test_state_estimate_supervisor_and_battery():
    sim = Simulation(config=quick())
    assert sim.vbat == pytest.approx(4.15)
    fly(sim, 6.0)
    e = sim.state_estimate()
    assert e.z == pytest.approx(0.9, abs=0.05)
    assert sim.vbat < 4.0  # sag under load
    assert sim.supervisor_info & (1 << 4)


def test_a_ground_side_model_reproduces_the_gap9_from_the_frames():
    """The fusion-order contract: replaying the TOF frames and the RESULTS boxes into a fresh
    OnboardMcl in (t_stamp, ToF first) order gives the GAP9's poses bit for bit."""
    mcl_mod = pytest.importorskip("onboard_model.mcl")
    gap9 = Gap9Config(mcl=True, particle_num=256, seed=11)
    sim = Simulation(config=quick(pattern="tour", gap9=gap9))
    events = sim.advance_to(12.0)
    ground = mcl_mod.OnboardMcl(map=sim.map, particle_num=256, seed=11)
    cams = {e.frame_id: e for e in events if isinstance(e, CameraEvent)}
    feed = [e for e in events if isinstance(e, TofEvent | ResultsEvent)]
    feed.sort(key=lambda e: (e.t_stamp, 0 if isinstance(e, TofEvent) else 1))
    n_results = 0
    for e in feed:
        if isinstance(e, TofEvent):
            ground.on_tof(e.tick_ms, e.estimate, e.ranges_mm)
            continue
        cam = cams[e.frame_id]
        n = int(np.count_nonzero(e.boxes[:, 4]))
        rows = mcl_mod.detection_rows_from_results(e.boxes[:n], "intended")
        ground.on_detections(cam.sync_tick_ms + (cam.t_gap9_us - cam.sync_t_gap9_us) // 1000, rows)
        assert np.array_equal(np.asarray(ground.prediction, np.float32), e.pose)
        n_results += 1
    assert n_results > 50
