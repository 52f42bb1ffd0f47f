"""Log samples of the unmodified Nano-SMCL firmware -> measurement rows -> the model.

The plan (:mod:`groundstation.nanosmcl.logplan`) spreads one TOF_MEASUREMENT's worth of data
(6 odometry floats, 88 ranges) over 8 log blocks. Each block has its own firmware timer, all
with the same period P but each with the phase of the moment its START command arrived, so
block b is stamped ``a + d_b + k P`` (a: the first stamp seen, d_b in [0, P): the block's
phase, k: the sampling round), give or take the log task's latency.

:class:`RowAssembler` learns each block's phase from its first sample, puts every sample in
its round ``k = round((t - a - d_b) / P)`` and turns each round into one
:class:`MeasurementRow`, emitted as soon as every block of the round is in, or once a sample
two rounds later shows that the round will not complete. No value is invented:

* a block with no sample in the round but an older one: the row carries that older sample
  (its tick in ``block_ticks``) and is flagged ``STALE``;
* a block never seen at all: its values are None and the row is flagged ``MISSING``;
* a sample for a round already emitted (a late or duplicated packet) is dropped and counted
  (``late_samples``); it never rewrites a row.

Timing caveat (docs/nano-smcl-firmware.md): the app updates its four range arrays one after
the other inside its cycle (front, back, left, right, each after an I2C read) and the log
timers copy them on their own schedule, so a round taken while the app is between two sensor
reads holds ranges of two cycles. Such rows look like any other; only the order of changes
can hint at them. ``new_cycle`` marks rows whose ranges differ from the previous row's (a new
sensor cycle reached the log); the app's cycle is 3..4 rounds long at P = 20 ms.

:class:`CycleSelector` picks one row per sensor cycle (by default only rows that the next
round confirms, which drops the mixed ones) and :class:`RowFeeder` turns those into
TOF_MEASUREMENT frames for the core loop's model stage, so the model sees them exactly as it
sees the bridge's frames.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntFlag

from groundstation.links.radio import LogBlockSpec
from groundstation.messages import Decoded
from groundstation.nanosmcl.logplan import ODOMETRY_VARIABLES, RANGE_VARIABLES, log_plan
from protocol.log import LogData, Timestamp24Unwrapper
from protocol.spi import Odometry, TofMeasurementFrame

log = logging.getLogger(__name__)


class RowFlag(IntFlag):
    NONE = 0
    MISSING = 1  # a block never seen: its values are None
    STALE = 2  # a block's newest sample is from an earlier round


@dataclass(frozen=True, slots=True)
class MeasurementRow:
    """One sampling round of the plan's blocks: the log-side TOF_MEASUREMENT.

    ``tick_ms``: unwrapped STM32 tick of the newest fresh sample in the row; ``odometry``:
    x, y, z, roll, pitch, yaw as ``stateEstimate`` logs them (metres, degrees on a real
    Crazyflie); ``ranges_mm``: 88 values in frame order (front 8x8 row-major, then the middle
    rows of right, back, left); ``block_ticks``: the tick of each plan block's sample used
    (None: never seen).
    """

    index: int
    round: int
    tick_ms: int
    odometry: tuple[float | None, ...]
    ranges_mm: tuple[int | None, ...]
    flags: RowFlag
    missing: tuple[str, ...]
    stale: tuple[str, ...]
    block_ticks: tuple[int | None, ...]
    new_cycle: bool

    @property
    def ok(self) -> bool:
        return self.flags == RowFlag.NONE

    @property
    def spread_ms(self) -> int:
        ticks = [t for t in self.block_ticks if t is not None]
        return max(ticks) - min(ticks) if ticks else 0

    def as_frame(self) -> TofMeasurementFrame:
        """The TOF_MEASUREMENT frame this row stands for (ValueError if flagged MISSING)."""
        if None in self.odometry or None in self.ranges_mm:
            raise ValueError("a row with missing blocks is not a frame")
        return TofMeasurementFrame(
            self.tick_ms & 0xFFFFFFFF,
            Odometry(*(float(v) for v in self.odometry)),  # type: ignore[arg-type]
            tuple(int(v) for v in self.ranges_mm),  # type: ignore[arg-type]
        )


@dataclass(slots=True)
class _Sample:
    round: int
    tick: int
    values: tuple[int | float, ...]


@dataclass
class RowStats:
    samples: int = 0
    rows: int = 0
    complete_rows: int = 0
    stale_rows: int = 0
    missing_rows: int = 0
    new_cycles: int = 0
    late_samples: int = 0
    foreign_samples: int = 0  # log data of blocks that are not the plan's
    phase_relearns: int = 0


_ROW_SLOTS = {name: i for i, name in enumerate(ODOMETRY_VARIABLES + RANGE_VARIABLES)}


class RowAssembler:
    """Core-loop processor: ``LogData`` of the plan's blocks -> ``MeasurementRow``."""

    def __init__(self, plan: Sequence[LogBlockSpec] | None = None, *, slack_rounds: int = 1) -> None:  # fmt: skip
        specs = tuple(log_plan() if plan is None else plan)
        periods = {s.period_ms for s in specs}
        if len(periods) != 1 or min(periods) <= 0:
            raise ValueError("every plan block must have the same positive period")
        unknown = [v for s in specs for v in s.variables if v not in _ROW_SLOTS]
        if unknown:
            raise ValueError(f"variables that are not row fields: {unknown[:4]}")
        self.plan = specs
        self.period_ms = periods.pop()
        self.slack_rounds = int(slack_rounds)
        self._block_of = {frozenset(s.variables): i for i, s in enumerate(specs)}
        self._slots = [tuple(_ROW_SLOTS[v] for v in s.variables) for s in specs]
        self._order = [s.variables for s in specs]
        self.stats = RowStats()
        self._unwrap = Timestamp24Unwrapper()
        self.reset()

    def reset(self) -> None:
        """Forget phases and rounds (a reconnect restarts the firmware's log timers)."""
        self._anchor: int | None = None
        self._phase: dict[int, int] = {}
        self._rounds: dict[int, dict[int, _Sample]] = {}
        self._latest: dict[int, _Sample] = {}
        # each block's last few samples: a stale row takes the newest one before its round
        self._history: dict[int, deque[_Sample]] = {}
        self._emitted_upto: int | None = None  # highest round emitted
        self._last_ranges: tuple[int | None, ...] | None = None
        self._unwrap.reset()

    # processor -------------------------------------------------------------------------
    def on_message(self, msg: Decoded) -> list[Decoded]:
        payload = msg.payload
        if not isinstance(payload, LogData):
            return []
        block = self._block_of.get(frozenset(payload.names))
        if block is None:
            self.stats.foreign_samples += 1
            return []
        tick = msg.tick_ms if msg.tick_ms is not None else self._unwrap.feed(payload.timestamp_ms)
        rows = self.push(block, tick, payload)
        return [Decoded(msg.t_host_ns, msg.link, r, tick_ms=r.tick_ms, via="nanosmcl")
                for r in rows]  # fmt: skip

    def push(self, block: int, tick: int, data: LogData) -> list[MeasurementRow]:
        """One sample of plan block ``block`` stamped ``tick`` (unwrapped ms)."""
        self.stats.samples += 1
        by_name = dict(zip(data.names, data.values, strict=True))
        values = tuple(by_name[v] for v in self._order[block])
        k = self._round_of(block, tick)
        latest = self._latest.get(block)
        done = self._emitted_upto
        if (done is not None and k <= done) or (latest is not None and tick <= latest.tick):
            self.stats.late_samples += 1
            return []
        sample = _Sample(k, tick, values)
        self._latest[block] = sample
        self._history.setdefault(block, deque(maxlen=self.slack_rounds + 3)).append(sample)
        self._rounds.setdefault(k, {})[block] = sample
        out: list[MeasurementRow] = []
        for r in sorted(self._rounds):
            if r < k - self.slack_rounds or len(self._rounds[r]) == len(self.plan):
                out.append(self._emit(r))
            else:
                break
        return out

    def flush(self) -> list[MeasurementRow]:
        """Emit every open round (end of a recording)."""
        return [self._emit(r) for r in sorted(self._rounds)]

    # internals -------------------------------------------------------------------------
    def _round_of(self, block: int, tick: int) -> int:
        p = self.period_ms
        if self._anchor is None:
            self._anchor = tick
        phase = self._phase.get(block)
        if phase is None:
            phase = self._phase[block] = (tick - self._anchor) % p
        offset = tick - self._anchor - phase
        k, residual = divmod(offset + p // 2, p)
        residual -= p // 2
        if abs(residual) > p // 4:
            # The timer's phase moved (a restarted block, a long stall): learn it anew.
            self.stats.phase_relearns += 1
            phase = self._phase[block] = (tick - self._anchor) % p
            k = (tick - self._anchor - phase) // p
        return k

    def _emit(self, r: int) -> MeasurementRow:
        fresh = self._rounds.pop(r)
        self._emitted_upto = r if self._emitted_upto is None else max(self._emitted_upto, r)
        fields: list[int | float | None] = [None] * len(_ROW_SLOTS)
        ticks: list[int | None] = []
        missing: list[str] = []
        stale: list[str] = []
        for b, spec in enumerate(self.plan):
            sample = fresh.get(b)
            if sample is None:
                # The newest older sample, never one from a later round.
                older = next((s for s in reversed(self._history.get(b, ())) if s.round < r), None)
                if older is not None:
                    sample = older
                    stale.append(spec.name)
                else:
                    missing.append(spec.name)
                    ticks.append(None)
                    continue
            ticks.append(sample.tick)
            for slot, v in zip(self._slots[b], sample.values, strict=True):
                fields[slot] = v
        flags = RowFlag.NONE
        if missing:
            flags |= RowFlag.MISSING
        if stale:
            flags |= RowFlag.STALE
        ranges = tuple(fields[len(ODOMETRY_VARIABLES) :])
        # Compared with the last good row: a flagged row's mixed or absent values would make
        # the next good row look new.
        new_cycle = self._last_ranges is None or ranges != self._last_ranges
        if flags == RowFlag.NONE:
            self._last_ranges = ranges
        fresh_ticks = [s.tick for s in fresh.values()]
        row = MeasurementRow(
            index=self.stats.rows,
            round=r,
            tick_ms=max(fresh_ticks),
            odometry=tuple(fields[: len(ODOMETRY_VARIABLES)]),  # type: ignore[arg-type]
            ranges_mm=ranges,  # type: ignore[arg-type]
            flags=flags,
            missing=tuple(missing),
            stale=tuple(stale),
            block_ticks=tuple(ticks),
            new_cycle=new_cycle,
        )
        st = self.stats
        st.rows += 1
        st.complete_rows += flags == RowFlag.NONE
        st.stale_rows += bool(flags & RowFlag.STALE)
        st.missing_rows += bool(flags & RowFlag.MISSING)
        st.new_cycles += new_cycle
        return row


def feed_row(mcl, row: MeasurementRow) -> list:
    """Give one row to :meth:`onboard_model.mcl.OnboardMcl.on_tof` exactly like the
    TOF_MEASUREMENT frame it stands for; returns the model's events."""
    frame = row.as_frame()
    return mcl.on_tof(frame.tick_ms, frame.odometry.as_tuple(), frame.ranges_mm)


class CycleSelector:
    """Picks one row per sensor cycle from the assembler's rows.

    ``confirm=False``: every good row that starts a new cycle (``new_cycle``). ``confirm=True``
    (default): such a row is taken only when the next round repeats its ranges exactly, one
    period later. A round that caught the app between two sensor reads is followed by a
    round with the rest of the cycle, so it is never confirmed: mixed rows are dropped at the
    cost of one period of latency (and of a cycle whose next round already shows the next
    cycle: with P = 30 ms and an 82 ms cycle there is always a repeat in between).
    """

    def __init__(self, *, confirm: bool = True) -> None:
        self.confirm = confirm
        self._candidate: MeasurementRow | None = None
        self._taken: tuple[int | None, ...] | None = None  # ranges of the last row taken
        self.taken = 0
        self.unconfirmed = 0  # new-cycle rows that the next round did not repeat
        self.skipped = 0  # flagged rows and repeats

    def push(self, row: MeasurementRow) -> list[MeasurementRow]:
        if not row.ok:
            self.skipped += 1
            self._drop_candidate()
            return []
        if not self.confirm:
            if row.new_cycle:
                self.taken += 1
                return [row]
            self.skipped += 1
            return []
        cand = self._candidate
        if cand is not None and cand.round == row.round - 1 and cand.ranges_mm == row.ranges_mm:
            self._candidate = None
            self._taken = cand.ranges_mm
            self.taken += 1
            self.skipped += 1  # this repeat itself
            return [cand]
        self._drop_candidate()
        if row.ranges_mm != self._taken:
            self._candidate = row
        else:
            self.skipped += 1
        return []

    def _drop_candidate(self) -> None:
        if self._candidate is not None:
            self.unconfirmed += 1
            self._candidate = None


class RowFeeder:
    """Core-loop processor: one row per sensor cycle -> a TOF_MEASUREMENT frame (for the model
    stage, which must come after this processor in the core loop).

    Rows are chosen by :class:`CycleSelector` (``confirm=True`` by default): a repeated
    round of the same cycle would feed the model the same measurement twice, which the
    firmware's GAP9 never gets, and a mixed round would feed it two half cycles.
    """

    def __init__(self, *, confirm: bool = True) -> None:
        self.selector = CycleSelector(confirm=confirm)
        self.fed = 0

    @property
    def skipped(self) -> int:
        return self.selector.skipped + self.selector.unconfirmed

    def on_message(self, msg: Decoded) -> list[Decoded]:
        row = msg.payload
        if not isinstance(row, MeasurementRow):
            return []
        out = []
        for chosen in self.selector.push(row):
            self.fed += 1
            out.append(Decoded(msg.t_host_ns, msg.link, chosen.as_frame(), None,
                               chosen.tick_ms, "nanosmcl"))  # fmt: skip
        return out
