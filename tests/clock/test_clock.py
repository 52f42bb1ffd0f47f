"""ClockModel against synthetic truth: clocks with drift, ticks floored to ms, transport
latency from several laws, device resets and clock steps.

Every error is measured causally, the way the core loop uses the model: each sample is fed,
then the message that carried it is stamped with the fit as it stands at that moment.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from groundstation.clock import ClockFit, ClockFitConfig, ClockModel, ClockModelConfig

MS = 1_000_000  # ns
STM32_ORIGIN_MS = 86_400_123.456  # STM32 time (continuous ms) when the simulations start
HOST_ORIGIN_NS = 7_000_000_000_000  # host monotonic ns at that instant
GAP9_ORIGIN_US = 1e9


def latency_ns(law: str, n: int, rng: np.random.Generator) -> np.ndarray:
    if law == "uniform":  # 0-20 ms, flat
        return rng.uniform(0.0, 20e6, n)
    if law == "exponential":  # mean 4 ms, capped at 20 ms
        return np.minimum(rng.exponential(4e6, n), 20e6)
    if law == "pareto":  # heavy tail: most within a few ms, some seconds late
        return 1e6 * ((1.0 - rng.uniform(size=n)) ** (-1.0 / 1.5) - 1.0)
    raise ValueError(law)


@dataclass
class TickLink:
    """STM32 messages received by the host. ``true_ms`` is the continuous STM32 time at which
    each message was stamped, ``host_true`` the host clock at that same instant."""

    true_ms: np.ndarray
    tick: np.ndarray
    host_true: np.ndarray
    host_rx: np.ndarray

    def run(self, model: ClockModel) -> np.ndarray:
        """Causal aligned-time error (ns) of every message."""
        err = np.empty(len(self.tick))
        for k in range(len(self.tick)):
            model.observe_tick(int(self.host_rx[k]), int(self.tick[k]))
            err[k] = model.tick_to_host_ns(int(self.tick[k])) - self.host_true[k]
        return err


def tick_link(
    *,
    rate_hz: float = 50.0,
    duration_s: float = 120.0,
    drift_ppm: float = 50.0,
    law: str = "uniform",
    seed: int = 0,
    tick_jumps: tuple[tuple[float, float], ...] = (),
    stall: tuple[float, float] | None = None,
    phase_ms: float | None = None,
) -> TickLink:
    """``tick_jumps``: (at_s, new_minus_old_ms) steps of the STM32 clock (a reset is a jump
    back to near zero). ``stall``: (from_s, to_s) during which nothing is delivered; the
    backlog arrives at ``to_s``. ``phase_ms``: stamps taken that long after a tick boundary
    (timer-driven sampling) instead of at random phases."""
    rng = np.random.default_rng(seed)
    n = int(duration_s * rate_hz)
    elapsed_ms = np.arange(n) * (1000.0 / rate_hz) + rng.uniform(0, 500.0 / rate_hz, n)
    if phase_ms is not None:
        elapsed_ms = np.floor(elapsed_ms) + (1.0 - STM32_ORIGIN_MS % 1.0) + phase_ms
    # The host clock runs drift_ppm faster than the STM32's.
    host_true = HOST_ORIGIN_NS + elapsed_ms * MS * (1.0 + drift_ppm * 1e-6)
    true_ms = STM32_ORIGIN_MS + elapsed_ms
    for at_s, jump_ms in tick_jumps:
        true_ms = np.where(elapsed_ms >= at_s * 1000.0, true_ms + jump_ms, true_ms)
    host_rx = host_true + latency_ns(law, n, rng)
    if stall is not None:
        t0 = host_true[0] + stall[0] * 1e9
        t1 = host_true[0] + stall[1] * 1e9
        held = (host_rx >= t0) & (host_rx < t1)
        host_rx[held] = t1 + rng.uniform(0, 1e6, held.sum())
    # A link delivers in arrival order.
    order = np.argsort(host_rx, kind="stable")
    return TickLink(
        true_ms=true_ms[order],
        tick=np.floor(true_ms[order]).astype(np.int64),
        host_true=host_true[order],
        host_rx=np.round(host_rx[order]).astype(np.int64),
    )


def percentiles_ms(err_ns: np.ndarray) -> tuple[float, float]:
    a = np.abs(err_ns) / MS
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


WARMUP_S = 20.0


@pytest.mark.parametrize("law", ["uniform", "exponential", "pareto"])
@pytest.mark.parametrize("drift_ppm", [50.0, -50.0])
def test_tick_to_host_p99_below_1ms(law: str, drift_ppm: float) -> None:
    link = tick_link(law=law, drift_ppm=drift_ppm, seed=1)
    model = ClockModel()
    err = link.run(model)
    after = (link.host_true - link.host_true[0]) > WARMUP_S * 1e9
    p50, p99 = percentiles_ms(err[after])
    assert p99 < 1.0, (p50, p99)
    # The half-tick correction centres the error: no systematic offset left.
    assert abs(np.mean(err[after])) < 0.25 * MS
    est = model.tick_fit.estimate()
    assert est is not None and est.epoch == 0, "jitter alone must not look like a reset"
    assert est.drift_ppm == pytest.approx(drift_ppm, abs=5.0)


def test_without_half_tick_correction_the_error_is_biased() -> None:
    """The quantisation is real: mapping the tick itself (no +0.5 ms) is late by ~0.5 ms."""
    link = tick_link(seed=2)
    model = ClockModel()
    err = []
    for k in range(len(link.tick)):
        model.observe_tick(int(link.host_rx[k]), int(link.tick[k]))
        err.append(model.tick_to_host_ns(int(link.tick[k]), quantized=False) - link.host_true[k])
    after = (link.host_true - link.host_true[0]) > WARMUP_S * 1e9
    assert np.mean(np.array(err)[after]) == pytest.approx(-0.5 * MS, abs=0.15 * MS)


def test_timer_driven_stamps_with_a_known_phase() -> None:
    """Stamps taken right after the tick interrupt (phase 0.05 ms): with the phase configured
    the error shrinks to the fit error; the default (phase unknown) is biased late, since it
    places each event mid-tick, but stays within 1 ms."""
    link = tick_link(seed=8, phase_ms=0.05)
    assert np.allclose(link.true_ms - link.tick, 0.05)
    after = (link.host_true - link.host_true[0]) > WARMUP_S * 1e9
    known = ClockModel(ClockModelConfig(tick=ClockFitConfig(stamp_phase=0.05)))
    err = link.run(known)[after]
    assert percentiles_ms(err)[1] < 0.5
    assert known.tick_uncertainty_ns() < 0.3 * MS
    unknown = link.run(ClockModel())[after]
    assert np.mean(unknown) > 0.1 * MS
    assert percentiles_ms(unknown)[1] < 1.0


def test_uncertainty_tracks_the_fit_error() -> None:
    link = tick_link(seed=3, law="exponential")
    model = ClockModel()
    fit_err, sigma = [], []
    for k in range(len(link.tick)):
        model.observe_tick(int(link.host_rx[k]), int(link.tick[k]))
        # Map the true continuous time: what remains is the fit's own error.
        mapped = model.tick_to_host_ns(link.true_ms[k], quantized=False)
        fit_err.append(mapped - link.host_true[k])
        sigma.append(model.tick_fit.uncertainty_ns(link.true_ms[k] * MS))
    fit_err, sigma = np.abs(fit_err), np.array(sigma)
    after = (link.host_true - link.host_true[0]) > WARMUP_S * 1e9
    assert np.mean(fit_err[after] <= 3 * sigma[after]) > 0.9
    assert np.median(sigma[after]) < 0.3 * MS
    # The quantisation term is included in the per-stamp figure.
    assert model.tick_uncertainty_ns() > 1e6 / np.sqrt(12) * 0.99


def test_nothing_before_the_first_sample() -> None:
    model = ClockModel()
    assert model.tick_to_host_ns(5) is None
    assert model.gap9_to_tick_ms(5) is None
    assert model.gap9_to_host_ns(5) is None
    assert model.tick_fit.estimate() is None
    assert model.tick_fit.uncertainty_ns() == float("inf")
    model.observe_tick(10 * MS + 3 * MS, 10)
    assert model.tick_to_host_ns(10) == 10 * MS + 3 * MS + MS // 2


def settled_p99(link: TickLink, err: np.ndarray, event_s: float, settle_s: float) -> float:
    t = (link.host_true - link.host_true[0]) / 1e9
    return percentiles_ms(err[t > event_s + settle_s])[1]


def test_forward_step_restarts_the_fit() -> None:
    link = tick_link(duration_s=90, tick_jumps=((40.0, 500.0),), seed=4)
    model = ClockModel()
    err = link.run(model)
    assert model.tick_fit.epoch == 1
    assert settled_p99(link, err, 40.0, 10.0) < 1.0


def test_device_reset_restarts_the_fit() -> None:
    # Reboot: the tick restarts near zero (the old count was ~86 400 s).
    link = tick_link(duration_s=90, tick_jumps=((40.0, -86_400_000.0),), seed=5)
    model = ClockModel()
    err = link.run(model)
    assert model.tick_fit.epoch == 1
    assert settled_p99(link, err, 40.0, 10.0) < 1.0


def test_small_backward_step_is_found_from_the_floor() -> None:
    # 100 ms back: indistinguishable from extra latency at first, but the floor never returns.
    link = tick_link(duration_s=90, tick_jumps=((40.0, -100.0),), seed=6)
    model = ClockModel()
    err = link.run(model)
    assert model.tick_fit.epoch == 1
    assert settled_p99(link, err, 40.0, 10.0) < 1.0


def test_queue_stall_is_not_a_step() -> None:
    link = tick_link(duration_s=90, stall=(40.0, 43.0), seed=7)
    model = ClockModel()
    err = link.run(model)
    assert model.tick_fit.epoch == 0
    t = (link.host_true - link.host_true[0]) / 1e9
    ok = (t > WARMUP_S) & ((t < 39.0) | (t > 44.0))
    assert percentiles_ms(err[ok])[1] < 1.0


def test_explicit_reset_starts_a_new_epoch() -> None:
    model = ClockModel()
    model.observe_tick(1_000 * MS, 100)
    model.observe_time_sync(100, 5_000)
    model.reset()
    assert model.tick_to_host_ns(100) is None
    assert model.tick_fit.epoch == 1 and model.gap9_fit.epoch == 1


# GAP9 us -> STM32 tick ---------------------------------------------------------------------


@dataclass
class Gap9Link:
    sync_tick: np.ndarray  # TIME_SYNC pairs, in GAP9 arrival order
    sync_gap9_us: np.ndarray
    event_gap9_us: np.ndarray  # image stamps (GAP9 clock, floored to us)
    event_true_ms: np.ndarray  # STM32 continuous time of each image
    event_host_true: np.ndarray  # host time of each image
    event_after_sync: np.ndarray  # index of the last TIME_SYNC known when the image is stamped


def gap9_us_at(stm32_ms: np.ndarray) -> np.ndarray:
    return GAP9_ORIGIN_US + (stm32_ms - STM32_ORIGIN_MS) * 1000.0 * (1 + 30e-6)


def gap9_link(
    *, sync_hz: float = 50.0, duration_s: float = 120.0, law: str = "uniform", seed: int = 0
) -> Gap9Link:
    """STM32 sends TIMESTAMP frames; the GAP9 notes its clock when each arrives (after
    0-20 ms). GAP9 clock drifts +30 ppm against the STM32, the host +50 ppm."""
    rng = np.random.default_rng(seed)
    n = int(duration_s * sync_hz)
    # TIMESTAMP send instants, at no fixed phase to the tick (see docs/time.md on phase).
    stm_ms = STM32_ORIGIN_MS + np.arange(n) * (1000.0 / sync_hz) + rng.uniform(0, 1.0, n)
    arrive_us = gap9_us_at(stm_ms) + latency_ns(law, n, rng) / 1000.0
    order = np.argsort(arrive_us, kind="stable")
    events_ms = np.sort(rng.uniform(stm_ms[0], stm_ms[-1], int(duration_s * 15)))
    arrive_sorted = arrive_us[order]
    ev_gap9 = gap9_us_at(events_ms)
    return Gap9Link(
        sync_tick=np.floor(stm_ms[order]).astype(np.int64),
        sync_gap9_us=np.floor(arrive_sorted).astype(np.int64),
        event_gap9_us=np.floor(ev_gap9).astype(np.int64),
        event_true_ms=events_ms,
        event_host_true=HOST_ORIGIN_NS + (events_ms - STM32_ORIGIN_MS) * MS * (1 + 50e-6),
        event_after_sync=np.searchsorted(arrive_sorted, ev_gap9, side="right"),
    )


def run_gap9(link: Gap9Link, model: ClockModel) -> np.ndarray:
    """Causal error (ns of STM32 time) of mapping each image's GAP9 stamp."""
    fed = 0
    err = np.full(len(link.event_gap9_us), np.nan)
    for i, upto in enumerate(link.event_after_sync):
        while fed < upto:
            model.observe_time_sync(int(link.sync_tick[fed]), int(link.sync_gap9_us[fed]))
            fed += 1
        mapped = model.gap9_to_tick_ms(int(link.event_gap9_us[i]))
        if mapped is not None:
            err[i] = (mapped - link.event_true_ms[i]) * MS
    return err


@pytest.mark.parametrize("law", ["uniform", "exponential", "pareto"])
def test_gap9_to_tick_p99_below_1ms(law: str) -> None:
    link = gap9_link(law=law, seed=11)
    model = ClockModel()
    err = run_gap9(link, model)
    after = (link.event_true_ms - link.event_true_ms[0]) > WARMUP_S * 1000
    p50, p99 = percentiles_ms(err[after])
    assert p99 < 1.0, (p50, p99)
    est = model.gap9_fit.estimate()
    assert est is not None and est.epoch == 0
    assert est.drift_ppm == pytest.approx(30.0, abs=5.0)


def test_gap9_to_host_composes_both_fits() -> None:
    """An image stamped on the GAP9 lands at the right host time through the STM32 tick."""
    link = gap9_link(seed=12)
    model = ClockModel()
    # Host side: the STM32 tick as the host sees it (same clocks: +50 ppm, 0-20 ms latency).
    tl = tick_link(duration_s=130, seed=13)
    for k in range(len(tl.tick)):
        model.observe_tick(int(tl.host_rx[k]), int(tl.tick[k]))
    for k in range(len(link.sync_tick)):
        model.observe_time_sync(int(link.sync_tick[k]), int(link.sync_gap9_us[k]))
    mapped = np.array([model.gap9_to_host_ns(int(g)) for g in link.event_gap9_us], dtype=float)
    err = mapped - link.event_host_true
    # Both fits are used non-causally here (fully fed), so the combined error stays small.
    assert percentiles_ms(err)[1] < 1.0


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(0, 2**62), st.integers(0, 2**40)),
        min_size=1,
        max_size=300,
    ),
    st.booleans(),
)
def test_any_input_is_survived(pairs, locked) -> None:
    """Duplicates, clocks running backwards, giant jumps: never an exception, always a finite
    mapping (or None before the first sample)."""
    cfg = ClockFitConfig(stamp_phase=0.0 if locked else None)
    model = ClockModel(ClockModelConfig(tick=cfg, gap9=cfg))
    for host, tick in pairs:
        model.observe_tick(host, tick)
        model.observe_time_sync(tick, host // 1000)
        mapped = model.tick_to_host_ns(tick)
        assert mapped is not None and np.isfinite(float(mapped))
        assert np.isfinite(model.gap9_to_tick_ms(host // 1000))
    assert model.tick_uncertainty_ns() > 0
    model.status()


def test_clock_fit_inverse_is_consistent() -> None:
    fit = ClockFit()
    rng = np.random.default_rng(0)
    for k in range(3000):
        s = 10_000 * MS + k * 20 * MS
        fit.add(int(s * (1 + 80e-6) + 2e9 + rng.uniform(0, 5e6)), s)
    for s in (10_000 * MS, 40_000 * MS, 70_123 * MS):
        r = fit.to_receiver_ns(s)
        assert fit.to_sender_ns(r) == pytest.approx(s, abs=1.0)


def figures(seeds: int = 8) -> list[str]:
    """The table in docs/time.md: causal errors after the warm-up, over several seeds."""
    rows = ["| mapping | latency law | rate | p50 (ms) | p99 (ms), mean of seeds | worst p99 |"]
    rows.append("|---|---|---|---|---|---|")
    for rate in (15.0, 50.0, 100.0):
        for law in ("uniform", "exponential", "pareto"):
            p50s, p99s = [], []
            for seed in range(seeds):
                link = tick_link(law=law, rate_hz=rate, seed=seed)
                err = link.run(ClockModel())
                after = (link.host_true - link.host_true[0]) > WARMUP_S * 1e9
                p50, p99 = percentiles_ms(err[after])
                p50s.append(p50)
                p99s.append(p99)
            rows.append(
                f"| tick → host | {law} | {rate:.0f} Hz | {np.mean(p50s):.3f} "
                f"| {np.mean(p99s):.3f} | {np.max(p99s):.3f} |"
            )
    for law in ("uniform", "exponential", "pareto"):
        p50s, p99s = [], []
        for seed in range(seeds):
            link = gap9_link(law=law, seed=seed)
            err = run_gap9(link, ClockModel())
            after = (link.event_true_ms - link.event_true_ms[0]) > WARMUP_S * 1000
            p50, p99 = percentiles_ms(err[after])
            p50s.append(p50)
            p99s.append(p99)
        rows.append(
            f"| GAP9 → tick | {law} | 50 Hz | {np.mean(p50s):.3f} "
            f"| {np.mean(p99s):.3f} | {np.max(p99s):.3f} |"
        )
    return rows


if __name__ == "__main__":
    # .venv/bin/python -m tests.clock.test_clock   (prints the docs/time.md table)
    print("\n".join(figures()))
