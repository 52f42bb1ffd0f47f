"""Faults on demand for the mock drone's links and clocks.

A fault plan is a list of rules, written as text (``--faults SPEC``) or built in code.
Each rule is ``TARGET.KIND=VALUE[@START[+DURATION]]`` and rules are separated by commas::

    crtp.loss=0.05                 drop 5 % of CRTP datagrams, both directions, all the time
    crtp.dup=0.02,crtp.reorder=0.1 duplicate 2 %, hold 10 % back behind the next 1..4 datagrams
    crtp.corrupt=0.01              flip one random bit in 1 % of datagrams
    crtp.latency=2                 every datagram the drone sends arrives 2 ms late, in order
    crtp.loss=0.5@10+5             50 % loss only between t = 10 s and t = 15 s
    crtp.drop=3@10                 the radio link is dead (nothing in, nothing out) for 3 s at t = 10 s
    cpx.loss=0.01                  drop 1 % of CPX packets the "NINA" would send
    cpx.stall=3@10                 the TCP peer stops reading and writing for 3 s at t = 10 s
    cpx.drop=2@20                  the TCP connection is closed at t = 20 s; accepts refused for 2 s
    clock.stm32.step=50@5          the STM32 tick jumps by +50 ms at t = 5 s
    clock.gap9.step=-20@5          the GAP9 clock jumps by -20 ms at t = 5 s

Times are seconds since the mock started. Probabilistic kinds (loss, dup, reorder, corrupt)
take a probability in [0, 1], ``latency`` milliseconds in [0, 10000]; without ``@`` they hold
for the whole run, with ``@START`` they start then and last ``+DURATION`` seconds (forever if
omitted). Latency applies to what the drone sends (the server learns its client from the
packets it receives, so those are never held); it is released by the server's periodic
``flush`` (every 2 ms for CRTP), so it is quantised to that period. Window kinds (drop, stall)
take their duration as value and need ``@START``. The same key may appear several times
(``crtp.drop=1@5,crtp.drop=1@20``). All randomness comes from one seeded generator per
link, so a run with the same seed and the same traffic makes the same decisions.

The decisions are pure functions of (rule set, time, random stream): :class:`LinkFaults`
never reads a clock itself, the caller passes ``now``. Tests change faults at run time with
:meth:`LinkFaults.set_rate`, :meth:`LinkFaults.drop_for` and :meth:`LinkFaults.stall_for`.
"""

from __future__ import annotations

import math
import random
import threading
from dataclasses import dataclass, field
from enum import StrEnum

RATE_KINDS = ("loss", "dup", "reorder", "corrupt")
LATENCY_KINDS = ("latency",)  # milliseconds, held like a rate over its window
MAX_LATENCY_MS = 10_000.0
WINDOW_KINDS = ("drop", "stall")
LINKS = ("crtp", "cpx")
CLOCKS = ("stm32", "gap9")


class FaultSpecError(ValueError):
    """A ``--faults`` specification that cannot be parsed."""


class Direction(StrEnum):
    UP = "up"  # ground -> drone
    DOWN = "down"  # drone -> ground


@dataclass(frozen=True, slots=True)
class FaultRule:
    """One rule: ``target.kind=value@start+duration``.

    ``target`` is ``crtp``, ``cpx``, ``clock.stm32`` or ``clock.gap9``. ``start`` None
    means from the beginning, ``duration`` None means until the end.
    """

    target: str
    kind: str
    value: float
    start: float | None = None
    duration: float | None = None

    def active(self, now: float) -> bool:
        start = 0.0 if self.start is None else self.start
        if now < start:
            return False
        return self.duration is None or now < start + self.duration

    def __str__(self) -> str:
        text = f"{self.target}.{self.kind}={_fmt(self.value)}"
        if self.start is not None:
            text += f"@{_fmt(self.start)}"
            if self.duration is not None and self.kind not in WINDOW_KINDS:
                text += f"+{_fmt(self.duration)}"
        return text


def _fmt(value: float) -> str:
    return f"{value:g}"


def _number(text: str, what: str, rule: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise FaultSpecError(f"{what} {text!r} is not a number in {rule!r}") from None
    if not math.isfinite(value):
        raise FaultSpecError(f"{what} {text!r} is not finite in {rule!r}")
    return value


def parse_rule(text: str) -> FaultRule:
    """Parse one ``target.kind=value[@start[+duration]]`` rule."""
    rule = text.strip()
    key, sep, rest = rule.partition("=")
    if not sep or not rest:
        raise FaultSpecError(f"expected TARGET.KIND=VALUE, got {rule!r}")
    parts = key.strip().split(".")
    if len(parts) == 2 and parts[0] in LINKS:
        target, kind = parts
        if kind not in RATE_KINDS + LATENCY_KINDS + WINDOW_KINDS:
            raise FaultSpecError(
                f"unknown fault {kind!r} for {target} in {rule!r} "
                f"(one of {', '.join(RATE_KINDS + LATENCY_KINDS + WINDOW_KINDS)})"
            )
        if target == "crtp" and kind == "stall":
            raise FaultSpecError(
                f"crtp has no stall (UDP has no peer to stall); use drop: {rule!r}"
            )
    elif len(parts) == 3 and parts[0] == "clock" and parts[1] in CLOCKS and parts[2] == "step":
        target, kind = f"clock.{parts[1]}", "step"
    else:
        raise FaultSpecError(
            f"unknown fault target {key!r} in {rule!r} (crtp.KIND, cpx.KIND, clock.stm32.step, "
            f"clock.gap9.step)"
        )
    value_text, at, when = rest.partition("@")
    value = _number(value_text, "value", rule)
    start: float | None = None
    duration: float | None = None
    if at:
        start_text, plus, duration_text = when.partition("+")
        start = _number(start_text, "start time", rule)
        if start < 0:
            raise FaultSpecError(f"start time must be >= 0 in {rule!r}")
        if plus:
            duration = _number(duration_text, "duration", rule)
            if duration <= 0:
                raise FaultSpecError(f"duration must be > 0 in {rule!r}")
    if kind in RATE_KINDS:
        if not 0.0 <= value <= 1.0:
            raise FaultSpecError(f"{kind} is a probability in [0, 1], got {value} in {rule!r}")
    elif kind in LATENCY_KINDS:
        if not 0.0 <= value <= MAX_LATENCY_MS:
            raise FaultSpecError(
                f"latency is milliseconds in [0, {MAX_LATENCY_MS:g}], got {value} in {rule!r}"
            )
    elif kind in WINDOW_KINDS:
        if start is None:
            raise FaultSpecError(f"{kind} needs a start time (@SECONDS) in {rule!r}")
        if duration is not None:
            raise FaultSpecError(f"{kind} takes its duration as the value, not +D, in {rule!r}")
        if value <= 0:
            raise FaultSpecError(f"{kind} duration must be > 0 in {rule!r}")
        duration = value
    else:  # clock step
        if start is None:
            raise FaultSpecError(f"a clock step needs a time (@SECONDS) in {rule!r}")
        if duration is not None:
            raise FaultSpecError(f"a clock step is instantaneous, no +D, in {rule!r}")
    return FaultRule(target, kind, value, start, duration)


@dataclass(frozen=True, slots=True)
class FaultPlan:
    """A parsed fault specification."""

    rules: tuple[FaultRule, ...] = ()

    @classmethod
    def parse(cls, spec: str | None) -> FaultPlan:
        if spec is None or not spec.strip():
            return cls()
        return cls(tuple(parse_rule(part) for part in spec.split(",") if part.strip()))

    def for_target(self, target: str) -> tuple[FaultRule, ...]:
        return tuple(r for r in self.rules if r.target == target)

    def clock_steps(self) -> list[ClockStep]:
        """Every clock step, in time order."""
        steps = [
            ClockStep(t_s=float(r.start or 0.0), clock=r.target.split(".")[1], delta_ms=r.value)
            for r in self.rules
            if r.kind == "step"
        ]
        return sorted(steps, key=lambda s: s.t_s)

    def __str__(self) -> str:
        return ",".join(str(r) for r in self.rules)


@dataclass(frozen=True, slots=True)
class ClockStep:
    t_s: float  # seconds since start
    clock: str  # "stm32" or "gap9"
    delta_ms: float


@dataclass
class FaultCounters:
    """What the faults did, per link (for the status line and tests)."""

    lost: int = 0
    duplicated: int = 0
    reordered: int = 0
    corrupted: int = 0
    dropped_while_down: int = 0
    delayed: int = 0

    def as_dict(self) -> dict[str, int]:
        return {
            "lost": self.lost,
            "duplicated": self.duplicated,
            "reordered": self.reordered,
            "corrupted": self.corrupted,
            "dropped_while_down": self.dropped_while_down,
            "delayed": self.delayed,
        }


@dataclass
class LinkFaults:
    """The faults of one link (``crtp`` or ``cpx``), applied packet by packet.

    :meth:`apply` takes one packet and returns the packets to deliver now, in order: none
    (lost, link down, or held back for reordering), one, or several (a duplicate, or a
    previously held packet released after this one). Thread-safe: the server's receive
    and send paths share one instance.
    """

    link: str
    rules: list[FaultRule] = field(default_factory=list)
    seed: int = 0
    counters: FaultCounters = field(default_factory=FaultCounters)

    def __post_init__(self) -> None:
        if self.link not in LINKS:
            raise ValueError(f"link must be one of {LINKS}, got {self.link!r}")
        self._rng = random.Random(f"{self.link}:{self.seed}")
        self._lock = threading.Lock()
        # per direction: [packet, packets still to pass it, time held]
        self._held: dict[Direction, list[list]] = {Direction.UP: [], Direction.DOWN: []}
        # per direction, in order: (time due, packet) delayed by a latency rule
        self._delayed: dict[Direction, list[tuple[float, bytes]]] = {
            Direction.UP: [],
            Direction.DOWN: [],
        }

    @classmethod
    def from_plan(cls, plan: FaultPlan, link: str, seed: int = 0) -> LinkFaults:
        return cls(link, list(plan.for_target(link)), seed)

    # run-time control ----------------------------------------------------------------
    def set_rate(self, kind: str, probability: float, now: float | None = None,
                 duration: float | None = None) -> None:  # fmt: skip
        """Replace every ``kind`` rule by one with ``probability`` (0 switches it off)."""
        if kind not in RATE_KINDS:
            raise ValueError(f"kind must be one of {RATE_KINDS}, got {kind!r}")
        if not 0.0 <= probability <= 1.0:
            raise ValueError(f"probability must be in [0, 1], got {probability}")
        with self._lock:
            self.rules = [r for r in self.rules if r.kind != kind]
            if probability > 0:
                self.rules.append(FaultRule(self.link, kind, probability, now, duration))

    def set_latency(self, ms: float, now: float | None = None,
                    duration: float | None = None) -> None:  # fmt: skip
        """Replace every latency rule by one of ``ms`` milliseconds (0 switches it off)."""
        if not 0.0 <= ms <= MAX_LATENCY_MS:
            raise ValueError(f"latency must be in [0, {MAX_LATENCY_MS:g}] ms, got {ms}")
        with self._lock:
            self.rules = [r for r in self.rules if r.kind != "latency"]
            if ms > 0:
                self.rules.append(FaultRule(self.link, "latency", ms, now, duration))

    def drop_for(self, seconds: float, now: float) -> None:
        """Kill the link for ``seconds`` from ``now``."""
        self._add_window("drop", seconds, now)

    def stall_for(self, seconds: float, now: float) -> None:
        """Stall the peer (cpx only) for ``seconds`` from ``now``."""
        if self.link != "cpx":
            raise ValueError("only the cpx link can stall")
        self._add_window("stall", seconds, now)

    def _add_window(self, kind: str, seconds: float, now: float) -> None:
        if seconds <= 0:
            raise ValueError(f"duration must be > 0, got {seconds}")
        with self._lock:
            self.rules.append(FaultRule(self.link, kind, seconds, now, seconds))

    def clear(self) -> None:
        with self._lock:
            self.rules = []
            self._held = {Direction.UP: [], Direction.DOWN: []}
            self._delayed = {Direction.UP: [], Direction.DOWN: []}

    # queries -------------------------------------------------------------------------
    def _rate(self, kind: str, now: float) -> float:
        rate = 0.0
        for rule in self.rules:
            if rule.kind == kind and rule.active(now):
                rate = max(rate, rule.value)
        return rate

    def is_down(self, now: float) -> bool:
        """True while a ``drop`` window is open."""
        with self._lock:
            return any(r.kind == "drop" and r.active(now) for r in self.rules)

    def is_stalled(self, now: float) -> bool:
        """True while a ``stall`` window is open."""
        with self._lock:
            return any(r.kind == "stall" and r.active(now) for r in self.rules)

    def window_starts(self, kind: str) -> list[float]:
        with self._lock:
            return sorted(float(r.start or 0.0) for r in self.rules if r.kind == kind)

    # the packet path -----------------------------------------------------------------
    def apply(self, data: bytes, direction: Direction, now: float) -> list[bytes]:
        """Packets to deliver now in place of ``data``."""
        with self._lock:
            if any(r.kind == "drop" and r.active(now) for r in self.rules):
                self.counters.dropped_while_down += 1
                self._held[direction] = []
                self._delayed[direction] = []
                return []
            rng = self._rng
            out: list[bytes] = []
            loss = self._rate("loss", now)
            if loss and rng.random() < loss:
                self.counters.lost += 1
            else:
                corrupt = self._rate("corrupt", now)
                if corrupt and data and rng.random() < corrupt:
                    bit = rng.randrange(len(data) * 8)
                    mutable = bytearray(data)
                    mutable[bit // 8] ^= 1 << (bit % 8)
                    data = bytes(mutable)
                    self.counters.corrupted += 1
                out.append(data)
                dup = self._rate("dup", now)
                if dup and rng.random() < dup:
                    out.append(data)
                    self.counters.duplicated += 1
            # Held packets go out after 1..4 later ones: that is the reordering.
            released: list[list] = []
            still_held: list[list] = []
            for entry in self._held[direction]:
                entry[1] -= 1
                (released if entry[1] <= 0 else still_held).append(entry)
            reorder = self._rate("reorder", now)
            if out and reorder and rng.random() < reorder:
                still_held.append([out.pop(0), rng.randint(1, 4), now])
                self.counters.reordered += 1
            self._held[direction] = still_held
            out += [entry[0] for entry in released]
            delayed = self._delayed[direction]
            latency = self._rate("latency", now) / 1000.0 if direction is Direction.DOWN else 0.0
            if out and (latency or delayed):
                # behind whatever is still on its way: a latency change never reorders
                due = max(now + latency, delayed[-1][0] if delayed else 0.0)
                delayed += [(due, packet) for packet in out]
                self.counters.delayed += len(out)
                return []
            return out

    def flush(self, direction: Direction, now: float, max_hold_s: float = 0.05) -> list[bytes]:
        """Release packets held back for reordering longer than ``max_hold_s`` (called
        periodically, so a reordered packet is late, not lost, when traffic pauses) and the
        delayed packets that are due."""
        with self._lock:
            out: list[bytes] = []
            held = self._held[direction]
            if held:
                keep = [e for e in held if now - e[2] < max_hold_s]
                self._held[direction] = keep
                out = [e[0] for e in held if now - e[2] >= max_hold_s]
            delayed = self._delayed[direction]
            if delayed and (out or delayed[0][0] <= now):
                if out:  # late reordered packets queue up behind the delayed ones
                    due = max(now + self._rate("latency", now) / 1000.0, delayed[-1][0])
                    delayed += [(due, packet) for packet in out]
                    out = []
                n = 0
                while n < len(delayed) and delayed[n][0] <= now:
                    n += 1
                out = [packet for _, packet in delayed[:n]]
                del delayed[:n]
            return out


@dataclass
class Faults:
    """Every fault of one mock drone: its two links and its clock steps."""

    plan: FaultPlan
    crtp: LinkFaults
    cpx: LinkFaults
    clock_steps: list[ClockStep]

    @classmethod
    def from_spec(cls, spec: str | FaultPlan | None, seed: int = 0) -> Faults:
        plan = spec if isinstance(spec, FaultPlan) else FaultPlan.parse(spec)
        return cls(
            plan,
            LinkFaults.from_plan(plan, "crtp", seed),
            LinkFaults.from_plan(plan, "cpx", seed),
            plan.clock_steps(),
        )
