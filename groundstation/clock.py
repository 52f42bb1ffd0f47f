"""Clock alignment (DESIGN 3): STM32 tick -> host time and GAP9 microseconds -> STM32 tick.

Every clock pair is handled the same way. A *sender* stamps a message with its own clock and
a *receiver* notes its own clock when the message arrives. For the STM32 tick the sender is the
Crazyflie and the receiver is the host (``time.monotonic_ns`` at receive); for TIME_SYNC the
sender is the STM32 (the tick inside a TIMESTAMP frame) and the receiver is the GAP9 (its
microsecond clock when the frame arrived).

Transport delay is never negative, so ``receiver - sender`` over time is a cloud of points
lying *above* the true clock offset line, with a floor at the minimum latency. :class:`ClockFit`
keeps the per-bin minima of that cloud over a sliding window, takes their lower convex hull and
picks the hull edge that minimises the summed distance to all minima (the linear-programming
skew estimator): its slope is the drift, its height the offset. Queueing delay only ever lifts
points, so it cannot pull the line; the line is set by the fastest packets.

The STM32 tick is the floor of the true millisecond count. A message stamped ``tick`` was sent
somewhere in ``[tick, tick + 1)`` ms; the envelope is reached by packets sent right at a tick
boundary, so the fitted line maps the *boundary* and :meth:`ClockModel.tick_to_host_ns` adds
half a tick (the centre of the interval) for quantised stamps (or a configured phase for
timer-driven stamps). Even the lowest samples sit a little above the true floor; the fit
estimates that gap from how the lowest residuals grow with their rank and removes it.

The fit detects device resets and clock steps (a run of samples that the current line cannot
explain but that agree with each other, or a floor that has moved up for a sustained period)
and then restarts from the new samples, counting an ``epoch``.

Everything here is pure computation over the pairs it is fed: no clock is read, so a replayed
session aligns time identically to the live one.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

NS_PER_MS = 1_000_000
NS_PER_US = 1_000


@dataclass(frozen=True, slots=True)
class ClockFitConfig:
    """Tuning of one envelope fit. Times are nanoseconds of the respective clocks."""

    window_ns: int = 120_000_000_000  # sliding window, in sender time
    bin_ns: int = 250_000_000  # keep only the lowest sample per bin of sender time
    min_span_ns: int = 2_000_000_000  # below this span the drift is assumed zero
    max_drift_ppm: float = 1000.0  # a fitted slope beyond this is rejected as noise
    sender_quantum_ns: int = NS_PER_MS  # sender stamps are floor(true time / quantum)
    # Where in its quantum a stamped event lies: None = anywhere (free-running sampling, the
    # default: the event is at stamp + quantum / 2 on average); a fraction in [0, 1) for
    # stamps taken at a fixed phase, e.g. 0.0 for work driven by the tick interrupt itself.
    stamp_phase: float | None = None
    below_tolerance_ns: int = 5_000_000  # arrival this far "before" the line is inconsistent
    above_tolerance_ns: int = 1_000_000_000  # arrival this late is inconsistent (reset?)
    confirm_samples: int = 5  # consecutive inconsistent samples that confirm a step
    confirm_spread_ns: int = 50_000_000  # ... whose offsets agree within this
    floor_shift_ns: int = 30_000_000  # floor this far above the line ...
    floor_hold_ns: int = 2_000_000_000  # ... for this long (sender time) means a step back
    floor_hold_samples: int = 10  # ... over at least this many samples
    reorder_tolerance_ns: int = 1_000_000_000  # sender time may go back this much (reordering)
    floor_samples: int = 80  # at most this many lowest residuals locate the floor (0: off)
    floor_reach: float = 3.0  # ... those within this many sender quanta of the line
    keep_low_ns: int = 3_000_000  # samples this close to the line are kept for the floor fit
    target_fraction: float = 0.5  # where in the window the envelope line is anchored
    refit_ns: int = 500_000_000  # refit at least this often (sender time) once warmed up
    refit_below_ns: int = 50_000  # ... or at once when a sample lands this far below the line


@dataclass(frozen=True, slots=True)
class ClockEstimate:
    """The current line ``receiver = sender + offset + drift * (sender - ref)``."""

    epoch: int  # incremented on every restart (device reset or clock step)
    ref_sender_ns: int  # the sender time the offset refers to
    offset_ns: float  # receiver - sender at ref_sender_ns (minimum-latency floor)
    drift_ppm: float  # receiver clock gains this many ns per ms of sender time, x1000
    uncertainty_ns: float  # 1-sigma estimate of a mapped time near the window (see doc)
    samples: int  # samples accepted in this epoch
    span_ns: int  # sender-time span of the window
    restarts: int  # how many times the fit restarted


class ClockFit:
    """Lower-envelope fit of receiver time against sender time for one clock pair.

    Feed it ``add(receiver_ns, sender_ns)`` in arrival order; map with :meth:`to_receiver_ns`
    and :meth:`to_sender_ns`. Both take and return *continuous* times (floats, ns): the
    quantisation of the sender's stamps is the caller's business (see
    :meth:`ClockModel.tick_to_host_ns`).
    """

    def __init__(self, config: ClockFitConfig | None = None) -> None:
        self.config = config or ClockFitConfig()
        self.epoch = 0
        self.restarts = 0
        self.accepted = 0
        self.rejected = 0
        self._clear()

    # state ------------------------------------------------------------------------------
    def _clear(self) -> None:
        # Integer references keep float64 arithmetic at sub-ns precision whatever the
        # absolute clock values are (monotonic ns since boot can exceed 2**53).
        self._ref_sender: int | None = None
        self._ref_offset: int = 0
        # bins: [bin_index, x (sender - ref, ns), y (offset - ref_offset, ns)] in bin order
        self._bins: deque[list] = deque()
        self._low: deque[tuple[int, int]] = deque()  # (x, y) of samples near the floor
        self._samples_in_window = 0
        self._newest_sender: int | None = None
        self._pending: list[tuple[int, int]] = []
        self._high_run: list[tuple[int, int]] = []  # (receiver, sender) all above floor
        self._line: tuple[float, float, float] | None = None  # (x_centre, y_at_centre, slope)
        self._floor_sigma_ns = math.inf
        self._fit_x = 0  # sender x of the newest bin at the last fit
        self._dirty = True

    def reset(self) -> None:
        """Forget everything (e.g. the caller knows the device rebooted); starts a new epoch."""
        self._clear()
        self.epoch += 1
        self.restarts += 1

    # feeding ----------------------------------------------------------------------------
    def add(self, receiver_ns: int, sender_ns: int) -> bool:
        """Add one pair. Returns False if the sample was held back as inconsistent (a possible
        step being confirmed, or an outlier)."""
        receiver_ns = int(receiver_ns)
        sender_ns = int(sender_ns)
        if self._ref_sender is None:
            self._start(receiver_ns, sender_ns)
            self._insert(receiver_ns, sender_ns)
            return True
        cfg = self.config
        residual = self._residual(receiver_ns, sender_ns)
        went_back = (
            self._newest_sender is not None
            and sender_ns < self._newest_sender - cfg.reorder_tolerance_ns
        )
        # Until the floor is established, early samples may sit well below the first ones
        # (those were just slow), so only a gross jump counts as inconsistent.
        below = cfg.below_tolerance_ns if self._mature() else cfg.above_tolerance_ns
        if went_back or residual < -below or residual > cfg.above_tolerance_ns:
            return self._hold(receiver_ns, sender_ns)
        self._pending.clear()
        self._insert(receiver_ns, sender_ns)
        if self._floor_moved(receiver_ns, sender_ns, residual):
            self._restart(self._high_run)
        return True

    def _mature(self) -> bool:
        bins = self._bins
        return len(bins) >= 10 and bins[-1][1] - bins[0][1] >= self.config.min_span_ns

    def _start(self, receiver_ns: int, sender_ns: int) -> None:
        self._ref_sender = sender_ns
        self._ref_offset = receiver_ns - sender_ns

    def _hold(self, receiver_ns: int, sender_ns: int) -> bool:
        cfg = self.config
        self._pending.append((receiver_ns, sender_ns))
        offsets = [r - s for r, s in self._pending]
        if max(offsets) - min(offsets) > cfg.confirm_spread_ns:
            # Not a coherent new clock: keep only the newest as the start of a possible run.
            self._pending = self._pending[-1:]
            self.rejected += 1
            return False
        if len(self._pending) >= cfg.confirm_samples:
            self._restart(self._pending)
        else:
            self.rejected += 1
        return False

    def _restart(self, pairs: list[tuple[int, int]]) -> None:
        pairs = list(pairs)
        self._clear()
        self.epoch += 1
        self.restarts += 1
        for r, s in pairs:
            if self._ref_sender is None:
                self._start(r, s)
            self._insert(r, s)

    def _insert(self, receiver_ns: int, sender_ns: int) -> None:
        cfg = self.config
        self.accepted += 1
        x = sender_ns - self._ref_sender
        y = (receiver_ns - sender_ns) - self._ref_offset
        index = x // cfg.bin_ns
        bins = self._bins
        if not bins or index > bins[-1][0]:
            bins.append([index, x, y])
            if len(bins) < 50 or x - self._fit_x >= cfg.refit_ns:
                self._dirty = True  # cheap while warming up; periodic afterwards
        else:
            # Late (reordered) sample: find its bin from the newest end, where it almost
            # always is.
            pos = len(bins) - 1
            while pos > 0 and bins[pos][0] > index:
                pos -= 1
            if bins[pos][0] == index:
                if y < bins[pos][2]:
                    bins[pos][1] = x
                    bins[pos][2] = y
                    if len(bins) < 50:
                        self._dirty = True
            elif bins[pos][0] < index:
                bins.insert(pos + 1, [index, x, y])
                self._dirty = True
            else:
                bins.appendleft([index, x, y])
                self._dirty = True
        self._samples_in_window += 1
        if self._line is None or len(bins) < 50:
            self._low.append((x, y))
        else:
            xc, yc, slope = self._line
            if y - (yc + slope * (x - xc)) < cfg.keep_low_ns:
                self._low.append((x, y))
        if self._newest_sender is None or sender_ns > self._newest_sender:
            self._newest_sender = sender_ns
        # Slide the window.
        oldest = (self._newest_sender - self._ref_sender - cfg.window_ns) // cfg.bin_ns
        while bins and bins[0][0] < oldest:
            bins.popleft()  # the periodic refit picks this up
        low = self._low
        while low and low[0][0] // cfg.bin_ns < oldest:
            low.popleft()
        if not self._dirty and self._line is not None:
            xc, yc, slope = self._line
            if y < yc + slope * (x - xc) - cfg.refit_below_ns:
                self._dirty = True  # a clearly new envelope point; small ones wait

    def _floor_moved(self, receiver_ns: int, sender_ns: int, residual: float) -> bool:
        """True once every sample over floor_hold has arrived floor_shift above the line: the
        sender clock stepped back by less than above_tolerance (latency cannot explain a floor
        that rises and stays up)."""
        cfg = self.config
        run = self._high_run
        if residual <= cfg.floor_shift_ns:
            run.clear()
            return False
        run.append((receiver_ns, sender_ns))
        if len(run) < cfg.floor_hold_samples:
            return False
        if max(s for _, s in run) - min(s for _, s in run) < cfg.floor_hold_ns:
            return False
        return True

    # fitting ----------------------------------------------------------------------------
    def _fit(self) -> None:
        if not self._dirty:
            return
        self._dirty = False
        cfg = self.config
        bins = self._bins
        if not bins:
            self._line = None
            return
        self._fit_x = bins[-1][1]
        xs = [b[1] for b in bins]
        ys = [b[2] for b in bins]
        n = len(xs)
        span = xs[-1] - xs[0] if n > 1 else 0
        # The skew LP's optimum touches the hull at the mean x; biasing the touch point
        # towards the newest samples trades slope noise for less extrapolation to "now".
        x_mean = xs[0] + cfg.target_fraction * (xs[-1] - xs[0]) if n > 1 else float(xs[0])
        line: tuple[float, float, float] | None = None
        if span >= cfg.min_span_ns and n >= 3:
            line = _lp_envelope(xs, ys, x_mean)
            if line is not None and abs(line[2]) * 1e6 > cfg.max_drift_ppm:
                line = None
        if line is None:
            # Too little span to see drift: the floor is the lowest offset seen.
            lowest = min(range(n), key=ys.__getitem__)
            line = (float(xs[lowest]), float(ys[lowest]), 0.0)
        # The line rests on the lowest samples, which still sit above the true floor by about
        # the gap between consecutive lowest samples; _floor_below locates the floor from the
        # shape of the lowest residuals' distribution and the line moves down by that much.
        xc, yc, slope = line
        delta, sigma = 0.0, float(cfg.sender_quantum_ns)
        if cfg.floor_samples and len(self._low) >= 8:
            low = np.array(self._low, dtype=np.float64).reshape(-1, 2)
            z = np.sort(low[:, 1] - (yc + slope * (low[:, 0] - xc)))
            delta, sigma = _floor_below(z, cfg)
        self._line = (xc, yc - delta, slope)
        self._floor_sigma_ns = sigma

    def _residual(self, receiver_ns: int, sender_ns: int) -> float:
        self._fit()
        if self._line is None:
            return 0.0
        xc, yc, slope = self._line
        x = sender_ns - self._ref_sender
        y = (receiver_ns - sender_ns) - self._ref_offset
        return y - (yc + slope * (x - xc))

    # mapping ----------------------------------------------------------------------------
    @property
    def ready(self) -> bool:
        return self._ref_sender is not None and bool(self._bins)

    def to_receiver_ns(self, sender_ns: float) -> float | None:
        """Receiver time (ns) at which the sender's clock read ``sender_ns`` (continuous),
        assuming the minimum observed latency; None before the first sample."""
        if not self.ready:
            return None
        self._fit()
        xc, yc, slope = self._line
        x = sender_ns - self._ref_sender
        return sender_ns + self._ref_offset + yc + slope * (x - xc)

    def to_sender_ns(self, receiver_ns: float) -> float | None:
        """Inverse of :meth:`to_receiver_ns`."""
        if not self.ready:
            return None
        self._fit()
        xc, yc, slope = self._line
        # receiver = s + ref_offset + yc + slope * (s - ref_sender - xc); solve for s.
        base = receiver_ns - self._ref_offset - yc + slope * (self._ref_sender + xc)
        return base / (1.0 + slope)

    def uncertainty_ns(self, sender_ns: float | None = None) -> float:
        """1-sigma estimate of the error of :meth:`to_receiver_ns` (excluding the unknown
        constant minimum latency and the stamp quantisation). Grows with distance from the
        window when extrapolating."""
        if not self.ready:
            return math.inf
        self._fit()
        floor = self._floor_sigma_ns
        if sender_ns is None or len(self._bins) < 2:
            return floor
        x = sender_ns - self._ref_sender
        x0, x1 = self._bins[0][1], self._bins[-1][1]
        span = max(x1 - x0, 1)
        # Inside the window the floor term covers the error (measured); beyond it the slope
        # error, about sqrt(2) floor errors over half the span, grows linearly.
        outside = max(x0 - x, x - x1, 0)
        slope_sigma = floor * math.sqrt(2.0) / max(span / 2, 1)
        if span < self.config.min_span_ns:
            slope_sigma = max(slope_sigma, 50e-6)  # drift not yet fitted: assume ~50 ppm
        return math.hypot(floor, slope_sigma * outside)

    def estimate(self) -> ClockEstimate | None:
        if not self.ready:
            return None
        self._fit()
        xc, yc, slope = self._line
        return ClockEstimate(
            epoch=self.epoch,
            ref_sender_ns=self._ref_sender,
            offset_ns=self._ref_offset + yc - slope * xc,
            drift_ppm=slope * 1e6,
            uncertainty_ns=self.uncertainty_ns(),
            samples=self._samples_in_window,
            span_ns=int(self._bins[-1][1] - self._bins[0][1]),
            restarts=self.restarts,
        )


_THETAS = np.linspace(0.0, 1.5, 151)  # candidate floor depths, in sender quanta


def _floor_below(z_ns: np.ndarray, cfg: ClockFitConfig) -> tuple[float, float]:
    """How far (ns) the true floor lies below residual 0, and a 1-sigma uncertainty.

    ``z_ns``: sorted residuals of the samples near the line. Their count below ``z`` follows
    ``A * g(z + theta)``, where ``g`` is the CDF shape of (stamp position within its quantum
    + latency) for a latency density that is flat near its minimum: ``s**2 / 2`` up to one
    quantum (uniform position convolved with flat latency), ``s - 1/2`` beyond. With a
    known stamp phase only the latency is left and ``g(s) = s``. For each candidate depth
    ``theta`` the scale ``A`` is a linear least-squares fit; the depth with the smallest
    residual wins. Using only the lowest ``floor_samples`` (within ``floor_reach`` quanta)
    keeps the flat-density assumption local, whatever the latency law further up.
    """
    q = float(cfg.sender_quantum_ns)
    z = z_ns / q
    z = z[z <= cfg.floor_reach][: cfg.floor_samples]
    if len(z) < 8:
        return 0.0, q
    counts = np.arange(1, len(z) + 1, dtype=np.float64) - 0.5
    s = z[None, :] + _THETAS[:, None]
    if cfg.stamp_phase is None:
        g = np.where(s < 1.0, 0.5 * s * s, s - 0.5)
    else:
        g = s
    a = (g @ counts) / np.maximum(np.einsum("ij,ij->i", g, g), 1e-300)
    resid = counts[None, :] - a[:, None] * g
    sse = np.einsum("ij,ij->i", resid, resid)
    best = int(np.argmin(sse))
    theta = float(_THETAS[best])
    # Resolution of the floor: where the first sample is expected under the fitted law.
    scale = float(a[best])
    if scale <= 0.0:
        return theta * q, q
    first = math.sqrt(2.0 / scale) if cfg.stamp_phase is None else 1.0 / scale
    return theta * q, max(math.hypot(theta, min(first, 1.0)) * q, 1.0)


def _lp_envelope(xs: list[int], ys: list[int], x_mean: float) -> tuple[float, float, float] | None:
    """The line below every point minimising the summed vertical distance to the points.

    That line is the lower-convex-hull edge straddling the mean x (a classic result for the
    skew LP); returns (x_mean, height at x_mean, slope) or None for a degenerate hull.
    """
    hull: list[tuple[int, int]] = []
    for p in zip(xs, ys, strict=True):  # xs are strictly increasing (one point per bin)
        while len(hull) >= 2:
            (ox, oy), (ax, ay) = hull[-2], hull[-1]
            # Drop the middle point unless the turn o -> a -> p is strictly convex (left).
            if (ax - ox) * (p[1] - oy) - (ay - oy) * (p[0] - ox) <= 0:
                hull.pop()
            else:
                break
        hull.append(p)
    if len(hull) < 2:
        return None
    for (ax, ay), (bx, by) in zip(hull, hull[1:], strict=False):
        if ax <= x_mean <= bx:
            slope = (by - ay) / (bx - ax)
            return (x_mean, ay + slope * (x_mean - ax), slope)
    return None


@dataclass(frozen=True, slots=True)
class ClockModelConfig:
    tick: ClockFitConfig = ClockFitConfig()
    gap9: ClockFitConfig = ClockFitConfig(sender_quantum_ns=NS_PER_MS)


class ClockModel:
    """The ground station's three clocks: host monotonic ns, STM32 tick (ms), GAP9 µs.

    - ``observe_tick(t_host_ns, tick_ms)`` for every received message carrying an STM32 tick
      (already unwrapped: log packets carry 24 bits; see ``protocol.log``).
    - ``observe_time_sync(tick_ms, t_gap9_us)`` for every TIME_SYNC pair (and the sync fields
      of image headers): the tick of a TIMESTAMP frame and the GAP9 clock when it arrived.

    Mapping methods return None until the needed fit has a sample.
    """

    def __init__(self, config: ClockModelConfig | None = None) -> None:
        self.config = config or ClockModelConfig()
        self.tick_fit = ClockFit(self.config.tick)  # sender STM32, receiver host
        self.gap9_fit = ClockFit(self.config.gap9)  # sender STM32, receiver GAP9

    def observe_tick(self, t_host_ns: int, tick_ms: int) -> bool:
        return self.tick_fit.add(t_host_ns, int(tick_ms) * NS_PER_MS)

    def observe_time_sync(self, tick_ms: int, t_gap9_us: int) -> bool:
        return self.gap9_fit.add(int(t_gap9_us) * NS_PER_US, int(tick_ms) * NS_PER_MS)

    def tick_to_host_ns(self, tick_ms: float, *, quantized: bool = True) -> int | None:
        """Host monotonic ns of an STM32 time. ``quantized=True`` (an integer tick stamp):
        the centre of the millisecond the stamp stands for; ``False``: ``tick_ms`` is a
        continuous STM32 time (e.g. from :meth:`gap9_to_tick_ms`)."""
        sender = float(tick_ms) * NS_PER_MS
        if quantized:
            cfg = self.config.tick
            phase = 0.5 if cfg.stamp_phase is None else cfg.stamp_phase
            sender += cfg.sender_quantum_ns * phase
        host = self.tick_fit.to_receiver_ns(sender)
        return None if host is None else round(host)

    def host_to_tick_ms(self, t_host_ns: int) -> float | None:
        """Continuous STM32 time (ms) at a host time."""
        s = self.tick_fit.to_sender_ns(t_host_ns)
        return None if s is None else s / NS_PER_MS

    def gap9_to_tick_ms(self, t_gap9_us: int) -> float | None:
        """Continuous STM32 time (ms, not floored) at a GAP9 clock reading."""
        s = self.gap9_fit.to_sender_ns(int(t_gap9_us) * NS_PER_US)
        return None if s is None else s / NS_PER_MS

    def gap9_to_host_ns(self, t_gap9_us: int) -> int | None:
        tick = self.gap9_to_tick_ms(t_gap9_us)
        return None if tick is None else self.tick_to_host_ns(tick, quantized=False)

    def tick_uncertainty_ns(self, tick_ms: float | None = None) -> float:
        """1-sigma error estimate of :meth:`tick_to_host_ns` for an integer tick stamp:
        the fit's uncertainty combined with the uniform quantisation (quantum / sqrt(12)) when
        the stamp phase is unknown."""
        cfg = self.config.tick
        q = cfg.sender_quantum_ns / math.sqrt(12.0) if cfg.stamp_phase is None else 0.0
        at = None if tick_ms is None else float(tick_ms) * NS_PER_MS
        return math.hypot(self.tick_fit.uncertainty_ns(at), q)

    def gap9_uncertainty_ns(self, t_gap9_us: int | None = None) -> float:
        """1-sigma error estimate of :meth:`gap9_to_tick_ms`, in ns of STM32 time."""
        at = None
        if t_gap9_us is not None and self.gap9_fit.ready:
            at = self.gap9_fit.to_sender_ns(int(t_gap9_us) * NS_PER_US)
        return self.gap9_fit.uncertainty_ns(at)

    def reset(self) -> None:
        """The caller knows both device clocks restarted (e.g. a reconnect after a reboot)."""
        self.tick_fit.reset()
        self.gap9_fit.reset()

    def status(self) -> dict:
        """JSON-ready summary for the status channel."""
        out: dict = {}
        for name, fit in (("tick", self.tick_fit), ("gap9", self.gap9_fit)):
            est = fit.estimate()
            out[name] = (
                None
                if est is None
                else {
                    "epoch": est.epoch,
                    "offset_ns": est.offset_ns,
                    "drift_ppm": est.drift_ppm,
                    "uncertainty_ns": est.uncertainty_ns,
                    "samples": est.samples,
                    "span_s": est.span_ns / 1e9,
                    "restarts": est.restarts,
                    "rejected": fit.rejected,
                }
            )
        return out
