"""True time and the devices' clocks.

The simulation runs on one *true* time ``t`` (float seconds since the simulation started).
Each device has its own clock that runs fast or slow by ``drift_ppm`` and starts at an
offset; the functions here map true time to device time and back, so tests of the ground
station's clock alignment can compare its estimates against the truth:

* STM32: ``xTaskGetTickCount()``, integer milliseconds (``tick_ms``), 0 at boot.
* GAP9: a free-running microsecond counter (``time_us``), its own drift and offset.

A *clock step* (fault injection) shifts a device clock by a constant from then on. A reboot
restarts the STM32 tick at 0. Jitter is a per-message delay between the moment a device
stamps a message and the moment it leaves the device (``Clocks.jitter_s``), drawn from the
simulation's seeded RNG; it never changes a device stamp.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


class DeviceClock:
    """A linear clock: ``device_s = offset_s + (t - t0) * (1 + drift_ppm * 1e-6)``."""

    def __init__(self, drift_ppm: float = 0.0, offset_s: float = 0.0) -> None:
        self.drift_ppm = float(drift_ppm)
        self._rate = 1.0 + self.drift_ppm * 1e-6
        self._t0 = 0.0
        self._offset_s = float(offset_s)

    @property
    def rate(self) -> float:
        """Device seconds per true second."""
        return self._rate

    def seconds(self, t: float) -> float:
        """Device time in seconds at true time ``t``."""
        return self._offset_s + (t - self._t0) * self._rate

    def true_time(self, device_s: float) -> float:
        """The true time at which the device clock reads ``device_s`` (inverse of seconds)."""
        return self._t0 + (device_s - self._offset_s) / self._rate

    def tick_ms(self, t: float) -> int:
        """Integer milliseconds at true time ``t`` (floor, like a 1 kHz tick counter)."""
        return math.floor(self.seconds(t) * 1e3 + 1e-9)

    def time_us(self, t: float) -> int:
        """Integer microseconds at true time ``t`` (floor)."""
        return math.floor(self.seconds(t) * 1e6 + 1e-6)

    def true_time_of_tick(self, tick_ms: int) -> float:
        """The true time at which ``tick_ms`` begins."""
        return self.true_time(tick_ms * 1e-3)

    def true_time_of_us(self, time_us: int) -> float:
        return self.true_time(time_us * 1e-6)

    def step(self, t: float, delta_s: float) -> None:
        """Fault: from true time ``t`` on, the clock reads ``delta_s`` more than it would."""
        self.restart(t, self.seconds(t) + delta_s)

    def restart(self, t: float, device_s: float = 0.0) -> None:
        """Make the clock read ``device_s`` at true time ``t`` (a reboot restarts at 0)."""
        self._t0 = float(t)
        self._offset_s = float(device_s)


@dataclass(frozen=True)
class ClockConfig:
    """Drift and offsets of the device clocks and the per-message jitter (all configurable).

    ``jitter_ms`` maps a message kind (``"timestamp"``, ``"tof"``, ``"camera"``,
    ``"results"``) to the maximum of a uniform delay in milliseconds; kinds not listed have
    no jitter. ``jitter_fn(kind, rng) -> seconds`` is a hook that replaces that (e.g. a
    queueing model); use the rng it is given to stay deterministic.
    """

    stm32_drift_ppm: float = 20.0
    stm32_offset_s: float = 0.0
    gap9_drift_ppm: float = -35.0
    gap9_offset_s: float = 1.234567
    jitter_ms: dict[str, float] = field(default_factory=dict)
    # hook: (kind, rng) -> delay in seconds; replaces jitter_ms when given
    jitter_fn: Callable[[str, np.random.Generator], float] | None = None


class Clocks:
    """The STM32 and GAP9 clocks of one simulated drone."""

    def __init__(self, config: ClockConfig | None = None, rng: np.random.Generator | None = None):
        self.config = config or ClockConfig()
        self.stm32 = DeviceClock(self.config.stm32_drift_ppm, self.config.stm32_offset_s)
        self.gap9 = DeviceClock(self.config.gap9_drift_ppm, self.config.gap9_offset_s)
        self._rng = rng if rng is not None else np.random.default_rng(0)

    def stm32_tick_ms(self, t: float) -> int:
        return self.stm32.tick_ms(t)

    def gap9_us(self, t: float) -> int:
        return self.gap9.time_us(t)

    def jitter_s(self, kind: str) -> float:
        """A fresh delay for one message of ``kind`` (0 if the kind has no jitter)."""
        if self.config.jitter_fn is not None:
            delay = float(self.config.jitter_fn(kind, self._rng))
            if delay < 0.0:
                raise ValueError(f"jitter_fn returned a negative delay for {kind!r}")
            return delay
        max_ms = self.config.jitter_ms.get(kind, 0.0)
        if max_ms <= 0.0:
            return 0.0
        return float(self._rng.uniform(0.0, max_ms)) * 1e-3
