"""Device clocks: drift, offsets, steps, restarts and the schedules built on them."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.mock.sim import (
    CameraConfig,
    CameraEvent,
    ClockConfig,
    Clocks,
    DeviceClock,
    Gap9Config,
    SimConfig,
    Simulation,
    TimestampEvent,
    TofEvent,
)
from groundstation.mock.sim import commands as c


def test_drift_and_offset_math():
    clk = DeviceClock(drift_ppm=50.0, offset_s=2.0)
    assert clk.seconds(1000.0) == pytest.approx(2.0 + 1000.0 * (1 + 50e-6), abs=1e-12)
    assert clk.tick_ms(1000.0) == 1_002_050
    assert clk.time_us(1000.0) == 1_002_050_000
    assert clk.true_time(clk.seconds(123.456)) == pytest.approx(123.456, abs=1e-12)
    t = clk.true_time_of_tick(5000)
    assert clk.tick_ms(t) == 5000 and clk.tick_ms(t - 1e-6) == 4999
    slow = DeviceClock(drift_ppm=-100.0)
    assert slow.tick_ms(3600.0) == 3_600_000 - 360


def test_step_and_restart():
    clk = DeviceClock(drift_ppm=20.0)
    before = clk.seconds(10.0)
    clk.step(10.0, 0.25)
    assert clk.seconds(10.0) == pytest.approx(before + 0.25)
    assert clk.seconds(20.0) - clk.seconds(10.0) == pytest.approx(10.0 * (1 + 20e-6))
    clk.restart(30.0)
    assert clk.tick_ms(30.0) == 0 and clk.tick_ms(31.0) == 1000


def test_jitter_is_seeded_and_bounded():
    cfg = ClockConfig(jitter_ms={"tof": 20.0})
    a = Clocks(cfg, np.random.default_rng(1))
    b = Clocks(cfg, np.random.default_rng(1))
    ja = [a.jitter_s("tof") for _ in range(200)]
    assert ja == [b.jitter_s("tof") for _ in range(200)]
    assert 0.0 <= min(ja) and max(ja) <= 0.020 and max(ja) > 0.015
    assert a.jitter_s("timestamp") == 0.0
    hooked = Clocks(ClockConfig(jitter_fn=lambda kind, rng: 0.004 if kind == "tof" else 0.0))
    assert hooked.jitter_s("tof") == 0.004 and hooked.jitter_s("camera") == 0.0
    with pytest.raises(ValueError):
        Clocks(ClockConfig(jitter_fn=lambda kind, rng: -1.0)).jitter_s("tof")


def sim_with(clocks: ClockConfig, seconds: float = 3.0):
    sim = Simulation(
        config=SimConfig(
            clocks=clocks, gap9=Gap9Config(mcl=False), camera=CameraConfig(render=False)
        )
    )
    return sim, sim.advance_to(seconds)


def test_event_stamps_follow_the_device_clocks():
    cfg = ClockConfig(
        stm32_drift_ppm=50.0, stm32_offset_s=0.0, gap9_drift_ppm=-30.0, gap9_offset_s=5.0
    )
    sim, events = sim_with(cfg)
    stm32, gap9 = sim.clocks.stm32, sim.clocks.gap9
    ts = [e for e in events if isinstance(e, TimestampEvent)]
    tofs = [e for e in events if isinstance(e, TofEvent)]
    cams = [e for e in events if isinstance(e, CameraEvent)]
    # TIMESTAMP every 10 ms of STM32 time
    ticks = np.array([e.tick_ms for e in ts])
    assert np.all(np.diff(ticks) == 10) and np.all(ticks % 10 == 0)
    for e in ts:
        assert e.t_stamp == pytest.approx(stm32.true_time_of_tick(e.tick_ms), abs=1e-9)
        assert e.t_gap9_us == gap9.time_us(e.t_stamp)
        assert e.t == e.t_stamp  # no jitter configured
    # TOF at 15 Hz of STM32 time
    dev = np.array([stm32.seconds(e.t_stamp) for e in tofs])
    np.testing.assert_allclose(np.diff(dev), 1 / 15, atol=1e-9)
    assert [e.tick_ms for e in tofs] == [stm32.tick_ms(e.t_stamp) for e in tofs]
    assert len(tofs) == 45
    # camera at 5 Hz of GAP9 time, with the newest TIMESTAMP the GAP9 had
    g = np.array([e.t_gap9_us for e in cams])
    np.testing.assert_allclose(np.diff(g), 200_000, atol=1)
    for e in cams:
        last = max((x for x in ts if x.t_stamp <= e.t_stamp), key=lambda x: x.t_stamp)
        assert (e.sync_tick_ms, e.sync_t_gap9_us) == (last.tick_ms, last.t_gap9_us)
    # events come out sorted by emission time
    assert all(a.t <= b.t for a, b in zip(events, events[1:], strict=False))


def test_jitter_delays_emission_not_stamps():
    cfg = ClockConfig(jitter_ms={"tof": 20.0, "timestamp": 5.0})
    sim, events = sim_with(cfg)
    tofs = [e for e in events if isinstance(e, TofEvent)]
    delays = np.array([e.t - e.t_stamp for e in tofs])
    assert delays.min() >= 0 and delays.max() <= 0.020 and delays.std() > 0.002
    assert all(a.t <= b.t for a, b in zip(events, events[1:], strict=False))
    for e in tofs:
        assert e.tick_ms == sim.clocks.stm32.tick_ms(e.t_stamp)


def test_clock_step_and_reboot_restart_the_stm32_schedule():
    sim, _ = sim_with(ClockConfig(stm32_drift_ppm=0.0))
    before = sim.stm32_tick_ms()
    sim.step_clock("stm32", 0.5)
    assert sim.stm32_tick_ms() == before + 500
    ev = sim.step(0.1)
    ticks = [e.tick_ms for e in ev if isinstance(e, TimestampEvent)]
    assert ticks and ticks[0] > before + 500 and all(t % 10 == 0 for t in ticks)
    sim.apply(c.Reboot())
    ev = sim.step(0.1)
    ticks = [e.tick_ms for e in ev if isinstance(e, TimestampEvent)]
    assert ticks[0] == 10 and ticks == list(range(10, 10 * len(ticks) + 1, 10))
    g0 = sim.gap9_time_us()
    sim.step_clock("gap9", -0.002)
    assert sim.gap9_time_us() == g0 - 2000
